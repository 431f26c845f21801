#!/usr/bin/env python3
"""The paper's rolling-robot experiment (its mobile-robot table), one command: Ours (Phase 2) and the
Fixed NODE on goal reaching, circle and triangle tracking over both friction layouts, 16 episodes per
cell and seed; prints the table (cm) with the paper's values beside it, writes JSON, markdown and the
trajectory pictures (wpcanode.robots.sphero.experiment; ``wpcanode demo --robot sphero`` runs the same
on the shipped models).

    python tools/sphero_experiment.py --models scenes/sphero/models --out runs/sphero-exp --device cpu \
        --set mppi.num_samples=256
"""

from __future__ import annotations

import argparse
from pathlib import Path

import warp as wp

from wpcanode.robot import get_robot
from wpcanode.robots.sphero.experiment import EXTRA_ROWS, ROWS, run_experiment, summary_lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--models", default=None, help="directory with phase1/ and phase2/ (default: the shipped scenes/sphero/models)"
    )
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seeds", type=int, default=1, help="16 episodes per seed and cell")
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], help="scene override, e.g. mppi.num_samples=512")
    p.add_argument("--all", action="store_true", help="also Ours (Phase 1, privileged friction) and the oracle MPPI")
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    robot = get_robot("sphero")
    scene = robot.load_scene(overrides=args.set)
    models = Path(args.models) if args.models else robot.scenes_dir() / "models"
    rows = ROWS + EXTRA_ROWS if args.all else ROWS
    results = run_experiment(robot, scene, models, Path(args.out), seeds=args.seeds, device=args.device, rows=rows)
    print((Path(args.out) / "experiment.md").read_text())
    print("\n".join(summary_lines(results)))


if __name__ == "__main__":
    main()
