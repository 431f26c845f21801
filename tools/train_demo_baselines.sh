#!/usr/bin/env bash
# The paper's nine-row quadrotor table from one run (issue 14), on 2 CPU cores: after
# tools/train_demo_model.sh RUN_DIR (the demo's data, Ours Phase 1 / Phase 2 and the MLP ablation),
# CaDM and the meta-learning model on the same training data with the same Phase 1 schedule, the
# DATT and RMA policies at the paper's 25 M environment steps, then wpcanode experiment --robot quadrotor on
# all of them (8 vertex starts x 4 seeds per cell, K = 128, H = 20 for every MPPI row).
#   Usage: tools/train_demo_baselines.sh RUN_DIR     (RUN_DIR/table/experiment.md is the table)
# Each step's command and wall time go to RUN_DIR/baselines.log; a step whose output exists is skipped.
set -euo pipefail
run=${1:?usage: tools/train_demo_baselines.sh RUN_DIR}
log="$run/baselines.log"
step() {  # step OUTPUT COMMAND...: run it unless OUTPUT exists, logging the command and its wall time
  local out=$1; shift
  [ -e "$out" ] && return 0
  local t0=$SECONDS
  "$@"
  echo "$(( SECONDS - t0 )) s: $*" >> "$log"
}
# Ours (Phase 1)'s state blocks and schedule, read from its checkpoint (without its curriculum and lr)
mapfile -t same < <(python3 -c '
import json, sys
c = json.load(open(sys.argv[1]))["train_config"]
print("--set"); print("model.blocks=" + json.dumps(c["model"]["blocks"]))
for k in ("epochs", "batch_size", "batches_per_epoch", "patience"):
    print("--set"); print("phase1." + k + "=" + str(c["phase1"][k]))' "$run/node-phase1/model.json")
for m in cadm meta; do
  step "$run/$m" wpcanode train --phase 1 --data "$run/data-train" --config "quadrotor-$m" --quiet "${same[@]}" --out "$run/$m"
done
policy=(--worlds 4096 --env-steps 25e6 --device cpu)  # the 25 M-step runs of docs/baselines.md
step "$run/datt" wpcanode train-policy --method datt "${policy[@]}" --out "$run/datt"
step "$run/rma" wpcanode train-policy --method rma "${policy[@]}" --adaptation-iterations 10 --out "$run/rma"
mkdir -p "$run/table-runs"  # the experiment's layout: node-phase2 is the demo's longer Phase 2
for d in node-phase1 mlp-phase1 mlp-phase2 cadm meta datt rma; do ln -sfn "../$d" "$run/table-runs/$d"; done
ln -sfn ../node-phase2-long "$run/table-runs/node-phase2"
step "$run/table" wpcanode experiment --robot quadrotor --all --models "$run/table-runs" --out "$run/table" --seeds 4 \
  --set mppi.num_samples=128 --device cpu
