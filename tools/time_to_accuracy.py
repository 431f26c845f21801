#!/usr/bin/env python3
"""Phase 1 time to accuracy on a recipe run (issue 13, item 5): the recipe's Phase 1 (tools/quadrotor_recipe.py;
on CUDA its optimiser step is captured in a CUDA graph, `phase1.step = auto`) against the same command, data,
seed and schedule with the eager step (`--set phase1.step=eager`, trained here into RUN/node-phase1-eager unless
it is there). From each run's metrics.jsonl: the (cumulative training seconds, horizon, validation loss) curve,
the best validation loss at the curriculum's final horizon, and the seconds each run needs to reach the target
(the eager run's best, or --target). The paper states no validation error to aim at (docs/models.md), so the
target is the recipe's own accuracy at the paper's data scale. JSON output.

    python tools/time_to_accuracy.py --run runs/gpu --json tta.json   # on the recipe's machine
"""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

import torch

from wpcanode.cli import main as wpcanode
from wpcanode.core.fileio import write_json


def curve(ckpt: Path) -> list[dict]:
    """(seconds, horizon, val_loss) after each epoch; seconds count the epochs' training and validation."""
    rows, t = [], 0.0
    for line in (ckpt / "metrics.jsonl").read_text().splitlines():
        r = json.loads(line)
        t += r["epoch_time_s"]
        rows.append({"seconds": t, "epoch": r["epoch"], "horizon": r["horizon"], "val_loss": r["val_loss"]})
    if not rows:
        raise SystemExit(f"time_to_accuracy: {ckpt}/metrics.jsonl has no epoch rows: expected a finished train run")
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="a recipe run directory (recipe.json, data-p1/, node-phase1/)")
    p.add_argument("--target", type=float, default=None, help="validation loss to reach (default: eager's best)")
    p.add_argument("--json", required=True)
    args = p.parse_args()
    run = Path(args.run)
    recipe = json.loads((run / "recipe.json").read_text())
    row = next((r for r in recipe["steps"] if r["output"] == "node-phase1" and r["exit"] == 0), None)
    if row is None:
        raise SystemExit(f"time_to_accuracy: {run}/recipe.json has no finished node-phase1 step: expected a recipe run")
    eager = run / "node-phase1-eager"
    argv = shlex.split(row["command"])[1:]  # the recipe's Phase 1 command, "wpcanode" dropped
    out_at = argv.index("--out")
    argv[out_at + 1] = str(eager)
    argv += ["--set", "phase1.step=eager"]
    device = argv[argv.index("--device") + 1]
    if not (eager / "metrics.jsonl").is_file():
        status = wpcanode(argv)
        if status != 0:
            raise SystemExit(f"time_to_accuracy: the eager Phase 1 exited {status}")
    runs = {"captured": {"checkpoint": str(run / "node-phase1"), "command": row["command"],
                         "step": "phase1.step = auto: a CUDA graph on one CUDA device, else eager"},
            "eager": {"checkpoint": str(eager), "command": "wpcanode " + shlex.join(argv),
                      "step": "eager"}}  # fmt: skip
    for r in runs.values():
        ckpt = Path(r["checkpoint"])
        r["curve"] = curve(ckpt)
        summary = json.loads((ckpt / "model.json").read_text()).get("summary", {})
        final = max(c["horizon"] for c in r["curve"])
        r["final_horizon"] = final
        r["best_val_loss"] = min(c["val_loss"] for c in r["curve"] if c["horizon"] == final)
        r["train_wall_time_s"] = summary.get("train_wall_time_s")
    target = args.target if args.target is not None else runs["eager"]["best_val_loss"]
    for name, r in runs.items():
        hit = next((c for c in r["curve"] if c["horizon"] == r["final_horizon"] and c["val_loss"] <= target), None)
        r["seconds_to_target"] = hit["seconds"] if hit else None
        print(f"{name}: best validation loss {r['best_val_loss']:.4f} at H = {r['final_horizon']}; target "
              f"{target:.4f} after {r['seconds_to_target']} s; whole run {r['train_wall_time_s']:.0f} s")  # fmt: skip
    dev = torch.device(device)
    captured, eager_s = runs["captured"]["seconds_to_target"], runs["eager"]["seconds_to_target"]
    write_json(args.json, {
        "benchmark": "phase1_time_to_accuracy",
        "device": device,
        "device_name": torch.cuda.get_device_name(dev) if dev.type == "cuda" else recipe.get("machine"),
        "recipe_machine": recipe.get("machine"),
        "target_val_loss": target,
        "target": "--target" if args.target is not None else "eager's best validation loss at the final horizon",
        "seconds": "cumulative epoch time (training batches and the epoch's validation), from metrics.jsonl",
        "speedup_to_target": eager_s / captured if captured and eager_s else None,
        "runs": runs,
    })  # fmt: skip


if __name__ == "__main__":
    main()
