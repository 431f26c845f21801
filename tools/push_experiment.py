#!/usr/bin/env python3
"""The paper's pushing experiment (its planar-pushing table), one command: Ours (Phase 2) and the Fixed
NODE in the five centre-of-mass conditions (Training, Moderate, Extreme, Time varying, Disturbance),
16 trials per cell and seed, the compute time per planning step and the training samples, and the
obstacle case; prints the table (cm) with the paper's values beside it, writes JSON per cell, markdown
and the trajectory pictures (wpcanode.robots.push.experiment; ``wpcanode demo --robot push`` runs a
reduced version on the shipped models).

    python tools/push_experiment.py --out runs/push-exp --seeds 4 --with privileged --device cpu
    python tools/push_experiment.py --out runs/push-exp --rma runs/push-rma/rma   # with RMA's row
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import warp as wp

from wpcanode.robot import get_robot
from wpcanode.robots.push.experiment import EXTRA_ROWS, RMA_ROW, ROWS, run_experiment, summary_lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", default=None, help="directory with phase1/ and phase2/ (default: scenes/push/models)")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seeds", type=int, default=1, help="16 trials per seed and cell")
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], help="scene override, e.g. mppi.num_samples=512")
    p.add_argument(
        "--with",
        dest="extra",
        action="append",
        choices=("privileged", "oracle"),
        default=[],
        help="also Ours (Phase 1, privileged weight) / the oracle MPPI (E x K mujoco-warp worlds: a GPU's work)",
    )
    p.add_argument(
        "--rma", default=None, help="an RMA policy directory (wpcanode train-policy --robot push --method rma): its row"
    )
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    robot = get_robot("push")
    scene = robot.load_scene(overrides=args.set)
    models = Path(args.models) if args.models else robot.scenes_dir() / "models"
    rows = ROWS + tuple(row for key, row in zip(("privileged", "oracle"), EXTRA_ROWS) if key in args.extra)
    if args.rma:  # (an absolute path: models / path is the path)
        rows += ((*RMA_ROW[:2], str(Path(args.rma).resolve())),)
    out = Path(args.out)
    run_experiment(robot, scene, models, out, seeds=args.seeds, device=args.device, rows=rows)
    print((out / "experiment.md").read_text())
    print("\n".join(summary_lines(json.loads((out / "experiment.json").read_text())["results"])))


if __name__ == "__main__":
    main()
