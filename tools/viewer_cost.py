#!/usr/bin/env python3
"""What the 3-D viewer costs an evaluation: the same condition's episodes/s with the viewer off, on as a
recording with the picked world's sample fan (``--samples``), and on without the fan (bodies, references,
context, latent), each timed ``--repeats`` times (evaluate's own loop time, module loads excluded by an
untimed first run). JSON and one line per run.

    python tools/viewer_cost.py --robot sphero --model scenes/sphero/models/phase2 --device cpu \\
        --json docs/results/viewer_cost_cpu.json
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from wpcanode.core.fileio import write_json
from wpcanode.evaluate import evaluate
from wpcanode.robot import get_robot
from wpcanode.viewer import ViewerConfig


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", action="append", required=True, help="robot (repeatable, one --model each)")
    p.add_argument("--model", action="append", required=True, help="its learned planner's checkpoint")
    p.add_argument("--task", default=None, help="task (default: each robot's first)")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--samples", type=int, default=64, help="the fan's sampled paths when on")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], help="scene overrides, every robot alike")
    p.add_argument("--json", required=True)
    args = p.parse_args()
    if len(args.robot) != len(args.model):
        p.error("expected one --model per --robot")
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, model in zip(args.robot, args.model):
            robot = get_robot(name)
            scene = robot.load_scene(None, args.set)
            task, context = args.task or robot.tasks[0], robot.cli.default_context
            modes = {"off": None, "recording": ViewerConfig(str(Path(tmp) / f"{name}.rrd"), samples=args.samples),
                     "recording_no_fan": ViewerConfig(str(Path(tmp) / f"{name}_nofan.rrd"), samples=0)}  # fmt: skip
            evaluate(scene, task, context, "mppi", args.seeds, device=args.device, model=model)  # module loads
            for mode, view in modes.items():
                walls = []
                for _ in range(args.repeats):
                    t0 = time.perf_counter()
                    result, _ = evaluate(scene, task, context, "mppi", args.seeds, device=args.device, model=model,
                                         view=view)  # fmt: skip
                    walls.append(time.perf_counter() - t0)
                steps = round(scene.task.duration / scene.dt) if hasattr(scene.task, "duration") else None
                run = {"robot": name, "model": model, "task": task, "context": context, "viewer": mode,
                       "episodes": result["episodes"], "control_steps": steps, "wall_s": walls,
                       "loop_s": result["wall_time_s"], "episodes_per_s": result["episodes"] / float(np.median(walls)),
                       "recording_bytes": Path(view.target).stat().st_size if view else 0}  # fmt: skip
                runs.append(run)
                print(f"{name} viewer {mode}: {run['episodes_per_s']:.3f} episodes/s (median of {walls})", flush=True)
    for run in runs:
        off = next(r for r in runs if r["robot"] == run["robot"] and r["viewer"] == "off")
        run["slowdown_vs_off"] = off["episodes_per_s"] / run["episodes_per_s"]
    import warp as wp

    write_json(args.json, {"benchmark": "viewer_cost", "device": args.device,
                           "device_name": wp.get_device(args.device).name, "samples": args.samples,
                           "overrides": args.set, "command": "python " + " ".join(sys.argv), "runs": runs})  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
