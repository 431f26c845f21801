#!/usr/bin/env bash
# The state-block ablation of the model-based rows (issue 14): CaDM, MLP (Phase 1) and Ours (Phase 1)
# trained on one dataset with the paper's model state [p, v, q] ("pvq") and with the measured body
# rates appended ([p, v, q, w], "pvqw": what every shipped model has), each flown in the paper's four
# cells (wpcanode experiment --robot quadrotor, K = 128, H = 20, 8 starts x 4 seeds). Training settings are
# the shipped ones: CaDM as scenes/quadrotor/models/cadm (its config, 20 x 51 batches of 1024), the
# MLP and the NODE as tools/train_demo_model.sh (14 x 120 batches of 1024; the MLP over a fixed
# horizon of 20, the NODE with the curriculum). About 1.5 h on 2 CPU cores (the pvq arm and the pvqw
# CaDM took 73 min in docs/results/state_block_ablation_cpu.md).
#   Usage: tools/lab/state_block_ablation.sh DATA RUN_DIR [ARM...]
#   DATA: a Phase 1 dataset (wpcanode collect), e.g. a tools/train_demo_model.sh RUN/data-train;
#   ARM: pvq, pvqw (default both). Tables: RUN_DIR/exp-ARM/experiment.{md,json}.
set -euo pipefail
data=${1:?usage: tools/lab/state_block_ablation.sh DATA RUN_DIR [ARM...]}
run=${2:?usage: tools/lab/state_block_ablation.sh DATA RUN_DIR [ARM...]}
shift 2
arms=("$@"); [ ${#arms[@]} -gt 0 ] || arms=(pvq pvqw)
for a in "${arms[@]}"; do
  case $a in
    pvq) blocks=() ;;
    pvqw) blocks=(--set "model.blocks=['position','velocity','quaternion','body_rate']") ;;
    *) echo "state_block_ablation: unknown arm '$a': expected pvq or pvqw" >&2; exit 2 ;;
  esac
  out=$run/$a
  demo=(--config quadrotor --set phase1.epochs=14 --set phase1.batch_size=1024 --set phase1.batches_per_epoch=120
        --set phase1.patience=30 "${blocks[@]}" --device cpu --quiet)
  wpcanode train --phase 1 --data "$data" --out "$out/cadm" --config quadrotor-cadm --set phase1.batch_size=1024 \
    --set phase1.batches_per_epoch=51 --set phase1.epochs=20 --set phase1.patience=30 "${blocks[@]}" --device cpu --quiet
  wpcanode train --phase 1 --data "$data" --out "$out/mlp-phase1" "${demo[@]}" --set model.kind=mlp \
    --set "phase1.curriculum=[[0,20]]"
  wpcanode train --phase 1 --data "$data" --out "$out/node-phase1" "${demo[@]}" \
    --set "phase1.curriculum=[[0,1],[3,3],[6,10],[10,20]]"
  wpcanode experiment --robot quadrotor --models "$out" --out "$run/exp-$a" --device cpu --seeds 4 \
    --set mppi.num_samples=128 --rows "Ours (Phase 1),MLP (Phase 1),CaDM"
done
