#!/usr/bin/env bash
# How the demo models shipped until 2026-12-20 (scenes/quadrotor/models/{phase1,phase2} at 116f52c) were made, on 2 CPU cores
# (~30 min): on-policy data from the oracle MPPI (512 trajectories x 150 steps, epsilon 0.4, goal and
# circle rounds), a 3 x 128 [p, v, q, w] NODE through Phase 1 (the prediction-table run, which also
# trains the MLP ablation and writes the open-loop table), then a longer Phase 2.
#   Usage: tools/train_demo_model.sh RUN_DIR     (then copy RUN_DIR/node-phase1 and node-phase2-long)
# The models shipped since then come from tools/quadrotor_recipe.py (docs/models.md, "The recipe"); this run's
# data and MLP ablation remain those of tools/train_demo_baselines.sh and the prediction table.
set -euo pipefail
run=${1:?usage: tools/train_demo_model.sh RUN_DIR}
python3 "$(dirname "$0")/prediction_table.py" --out "$run" --config quadrotor --policy mppi-oracle --epsilon 0.4 \
  --train-trajectories 512 --test-trajectories 500 --set "model.blocks=['position','velocity','quaternion','body_rate']" --set phase1.epochs=14 \
  --set phase1.batch_size=1024 --set phase1.batches_per_epoch=120 --set "phase1.curriculum=[[0,1],[3,3],[6,10],[10,20]]" \
  --set phase1.patience=30 --set phase2.epochs=8 --set phase2.batch_size=1024 --set phase2.batches_per_epoch=100 --set phase2.patience=30
wpcanode train --phase 2 --data "$run/data-train" --init "$run/node-phase1" --out "$run/node-phase2-long" --config quadrotor \
  --set "model.blocks=['position','velocity','quaternion','body_rate']" --set phase2.epochs=30 --set phase2.batch_size=1024 --set phase2.batches_per_epoch=200 \
  --set phase2.patience=50 --set phase2.lr=2e-3
