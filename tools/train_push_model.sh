#!/usr/bin/env bash
# How the shipped pushing model (scenes/push/models/{phase1,phase2}) is made, the paper's protocol, on
# 2 CPU cores: Phase 1 on 348 000 random pushes from random start poses (116 000 per training placement
# of the weight, 0 / +1.8 / +3.6 cm, drawn per trajectory: 17 400 trajectories x 20 pushes); 7 000 pushes
# of MPPI through the Phase 1 model (350 trajectories x 20 pushes, epsilon 0.1 random: the paper's Phase 2
# data); Phase 2 on both (355 000 transitions in all, the paper's count; on the 7 000 alone the adaptive
# module overfits: docs/push.md), both phases with scenes/push/train/push.toml. Wall times: docs/push.md.
#   Usage: tools/train_push_model.sh RUN_DIR     (then copy RUN_DIR/phase1 and RUN_DIR/phase2)
set -euo pipefail
run=${1:?usage: tools/train_push_model.sh RUN_DIR}
export OMP_NUM_THREADS=1  # one thread per process: the two processes share the cores
torchrun --nproc_per_node 2 -m wpcanode.cli collect --robot push --worlds 870 --trajectories 17400 --steps 20 --seed 1 \
  --out "$run/data" --device cpu --quiet
unset OMP_NUM_THREADS
wpcanode train --phase 1 --data "$run/data" --out "$run/phase1" --config push --quiet
wpcanode collect --robot push --policy mppi --model "$run/phase1" --epsilon 0.1 --worlds 350 --trajectories 350 \
  --steps 20 --seed 2 --out "$run/p2data" --device cpu --quiet
wpcanode train --phase 2 --data "$run/data" "$run/p2data" --init "$run/phase1" --out "$run/phase2" --config push --quiet
