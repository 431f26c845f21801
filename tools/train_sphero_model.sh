#!/usr/bin/env bash
# How the shipped rolling-robot model (scenes/sphero/models/{phase1,phase2}) is made, on 2 CPU cores in
# about a minute: random actions from random starts on uniform floors (no patch boundary in the data),
# the relative friction drawn per trajectory from 0.2 to 1.0 (the paper's two textures are its ends),
# 800 trajectories x 50 steps (40 000 transitions; the paper: ~2 000 per texture, docs/sphero.md has
# the comparison), then Phase 1 and Phase 2 with scenes/sphero/train/sphero.toml.
#   Usage: tools/train_sphero_model.sh RUN_DIR     (then copy RUN_DIR/phase1 and RUN_DIR/phase2)
set -euo pipefail
run=${1:?usage: tools/train_sphero_model.sh RUN_DIR}
wpcanode collect --robot sphero --floor mu:0.2-1.0 --worlds 800 --trajectories 800 --steps 50 --seed 1 --out "$run/data" --device cpu --quiet
wpcanode train --phase 1 --data "$run/data" --out "$run/phase1" --config sphero --quiet
wpcanode train --phase 2 --data "$run/data" --init "$run/phase1" --out "$run/phase2" --config sphero --quiet
