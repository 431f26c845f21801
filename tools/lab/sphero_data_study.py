#!/usr/bin/env python3
"""How much, and which, data the rolling robot's model needs: the paper's volume (about 2,000
random-action transitions per texture, cloth and paper, no boundary crossing), ten times that, and
ten times that with the relative friction drawn from 0.2 to 1.0 per trajectory (the shipped recipe,
tools/train_sphero_model.sh). Each variant is collected, trained through Phase 1 and Phase 2 (scenes/
sphero/train/sphero.toml) and run through the experiment (Ours vs Fixed NODE, both layouts, three
tasks, 16 episodes per cell and seed); prints one table and writes JSON + markdown.

    python tools/lab/sphero_data_study.py --out runs/sphero-data --set mppi.num_samples=128
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import warp as wp

from wpcanode.collect import collect
from wpcanode.core.fileio import write_json
from wpcanode.learning.train_job import run_training
from wpcanode.robot import get_robot
from wpcanode.robots.sphero.experiment import LAYOUTS, TASKS, run_experiment

VARIANTS = [
    ("paper: 2,000 per texture", "train", 80),
    ("10x, two textures", "train", 800),
    ("10x, friction 0.2-1.0 (shipped)", "mu:0.2-1.0", 800),
]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="new run directory")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--set", action="append", default=[], help="scene override for the experiment, e.g. mppi.num_samples=128"
    )
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    robot = get_robot("sphero")
    scene = robot.load_scene(overrides=args.set)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=False)
    study = {}
    for i, (name, floor, trajectories) in enumerate(VARIANTS):
        run = out / f"variant{i}"
        t0 = time.perf_counter()
        m = collect(
            robot.load_scene(),
            run / "data",
            worlds=trajectories,
            trajectories=trajectories,
            steps=50,
            context=floor,
            seed=1,
            device=args.device,
            progress=False,
        )
        run_training(1, str(run / "data"), str(run / "phase1"), "sphero", echo=lambda *_: None)
        run_training(
            2, str(run / "data"), str(run / "phase2"), "sphero", init=str(run / "phase1"), echo=lambda *_: None
        )
        train_s = time.perf_counter() - t0
        results = run_experiment(
            robot, scene, run, run / "experiment", seeds=args.seeds, device=args.device, log=lambda *_: None
        )
        study[name] = {
            "floor": floor,
            "transitions": m["transitions"],
            "collect_and_train_s": train_s,
            "results": results,
        }
        print(f"{name}: {m['transitions']} transitions, {train_s:.0f} s to collect and train", flush=True)
        write_json(out / "study.json", {"overrides": args.set, "seeds": args.seeds, "variants": study})
    lines = [
        "| data | method | " + " | ".join(f"{t}, layout {j + 1}" for t in TASKS for j in range(len(LAYOUTS))) + " |",
        "| --- | --- |" + " --- |" * (len(TASKS) * len(LAYOUTS)),
    ]
    for name, v in study.items():
        for method, cells in v["results"].items():
            row = [
                f"{cells[f'{layout}/{task}']['mean_cm']:.2f} ± {cells[f'{layout}/{task}']['std_cm']:.2f}"
                for task in TASKS
                for layout in LAYOUTS
            ]
            lines.append(f"| {name} ({v['transitions']}) | {method} | " + " | ".join(row) + " |")
    (out / "study.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
