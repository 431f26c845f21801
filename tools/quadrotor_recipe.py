#!/usr/bin/env python3
"""The quadrotor training recipe end to end at one device's scale (issue 13; docs/models.md, "The
recipe"): on-policy data from the oracle MPPI (epsilon-random), Phase 1, Phase 2 data from rollouts
of the Phase 1 model under MPPI (the paper's protocol for pushing), Phase 2 on both datasets; with
--baselines, the MLP ablation (both phases), CaDM and the meta-learning model on the same data with
the same schedule. Every step is one `wpcanode` command; each command line, its wall time and the
machine go to RUN/recipe.json after the step (an interrupted run keeps what it finished; --resume
goes on with it) and to provenance.json beside each checkpoint. Then
`wpcanode experiment --robot quadrotor --models RUN` evaluates it.

    python tools/quadrotor_recipe.py --out runs/gpu --device cuda:0            # GPU-sized defaults
    python tools/quadrotor_recipe.py --out runs/cpu --device cpu --scale 0.02  # minutes on a CPU
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import time
from pathlib import Path

import torch

from wpcanode.cli import main as wpcanode
from wpcanode.core.fileio import resume_path, write_json

BLOCKS = "model.blocks=['position','velocity','quaternion','body_rate']"


def machine(device: str) -> str:
    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(device))
    return f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="new run directory (data-*, node-phase1/, node-phase2/, recipe.json)")
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--scale", type=float, default=1.0, help="data and training sizes times this (0.02: a CPU run)")
    p.add_argument("--trajectories", type=int, default=65536, help="Phase 1 data: oracle MPPI trajectories (x scale)")
    p.add_argument("--steps", type=int, default=150, help="steps per trajectory (> the history M = 50)")
    p.add_argument("--epsilon", type=float, default=0.4, help="Phase 1 data: random-action probability per block")
    p.add_argument("--collect-samples", type=int, default=256, help="K of the oracle MPPI that collects")
    p.add_argument("--p2-trajectories", type=int, default=4096, help="Phase 2 data: Phase 1 MPPI trajectories")
    p.add_argument("--p2-epsilon", type=float, default=0.2)
    p.add_argument("--p2-wind", default="train", help="Phase 2 data's wind (train:N: the training range re-drawn "
                   "every N steps; train-ramp:N: those draws joined linearly)")  # fmt: skip
    p.add_argument("--p2-samples", type=int, default=512, help="K of the Phase 1 model's MPPI that collects")
    p.add_argument("--baselines", default="", help="also train these baselines on the Phase 1 data with Phase 1's "
                   "schedule (comma-separated: mlp (both phases, Phase 2 as Ours's), cadm, meta; configs "
                   "quadrotor-NAME)")  # fmt: skip
    p.add_argument("--phase1", action="append", default=[], help="Phase 1 --set override (after the recipe's)")
    p.add_argument("--phase2", action="append", default=[], help="Phase 2 --set override (after the recipe's)")
    p.add_argument("--resume", action="store_true", help="go on with an interrupted run in --out (same "
                   "arguments): steps recipe.json records as finished are kept, a cut-off collect or train "
                   "resumes")  # fmt: skip
    args = p.parse_args()
    out = Path(args.out)
    earlier = []  # an interrupted run's rows (a cut-off step's too: its wall time is part of the run's)
    if args.resume and (out / "recipe.json").is_file():
        earlier = json.loads((out / "recipe.json").read_text())["steps"]
    elif (out / "recipe.json").is_file() or (out.exists() and any(out.iterdir())):
        raise SystemExit(f"recipe: --out {out} already holds a run: expected a new directory (or --resume)")
    out.mkdir(parents=True, exist_ok=True)
    n = max(int(args.trajectories * args.scale), 64)
    n2 = max(int(args.p2_trajectories * args.scale), 32)
    batches = max(int(300 * args.scale**0.5), 150)  # below 150 per epoch small runs undertrain (docs/models.md)
    batch = 16384 if args.device.startswith("cuda") else 1024
    common = ["--config", "quadrotor", "--set", BLOCKS, "--device", args.device, "--quiet"]
    phase1 = [f"phase1.batch_size={batch}", f"phase1.batches_per_epoch={batches}", "phase1.epochs=20",
              "phase1.curriculum=[[0,1],[3,3],[6,10],[10,20]]", "phase1.patience=30", "phase1.lr=2e-3",
              *args.phase1]  # fmt: skip
    phase2 = [f"phase2.batch_size={batch}", f"phase2.batches_per_epoch={batches}", "phase2.epochs=40",
              "phase2.patience=30", "phase2.lr=2e-3", *args.phase2]  # fmt: skip
    # two rounds of worlds (a task each: goal, circle); half rounded up, or an odd n costs a third round
    steps = [
        ("data-p1", ["collect", "--worlds", str(min((n + 1) // 2, 32768)), "--trajectories", str(n), "--steps",
                     str(args.steps), "--policy", "mppi-oracle", "--epsilon", str(args.epsilon), "--set",
                     f"mppi.num_samples={args.collect_samples}", "--device", args.device, "--quiet"]),
        ("node-phase1", ["train", "--phase", "1", "--data", str(out / "data-p1"), *common,
                         *[a for o in phase1 for a in ("--set", o)]]),
        ("data-p2", ["collect", "--worlds", str(min((n2 + 1) // 2, 4096)), "--trajectories", str(n2), "--steps",
                     str(args.steps), "--policy", "mppi", "--model", str(out / "node-phase1"), "--epsilon",
                     str(args.p2_epsilon), "--wind", args.p2_wind, "--set", f"mppi.num_samples={args.p2_samples}",
                     "--device", args.device, "--quiet"]),
        ("node-phase2", ["train", "--phase", "2", "--data", str(out / "data-p1"), str(out / "data-p2"), "--init",
                         str(out / "node-phase1"), *common, *[a for o in phase2 for a in ("--set", o)]]),
    ]  # fmt: skip
    for name in filter(None, args.baselines.split(",")):  # Phase 1's data, state blocks, batches and epochs;
        schedule = [o for o in phase1 if not o.startswith(("phase1.curriculum", "phase1.lr="))]  # their horizon, lr
        first = "mlp-phase1" if name == "mlp" else name
        base = ["--config", f"quadrotor-{name}", "--set", BLOCKS, "--device", args.device, "--quiet"]
        steps.append((first, ["train", "--phase", "1", "--data", str(out / "data-p1"), *base,
                              *[a for o in schedule for a in ("--set", o)]]))  # fmt: skip
        if name == "mlp":  # the MLP ablation has both phases, Phase 2 as Ours's (both datasets)
            steps.append(("mlp-phase2", ["train", "--phase", "2", "--data", str(out / "data-p1"), str(out / "data-p2"),
                                         "--init", str(out / first), *base,
                                         *[a for o in phase2 for a in ("--set", o)]]))  # fmt: skip
    record = {"machine": machine(args.device), "device": args.device, "torch_version": torch.__version__,
              "steps": earlier}  # fmt: skip
    done = {r["output"] for r in earlier if r["exit"] == 0}
    for name, argv in steps:
        if name in done and (out / name).exists():
            print(f"recipe: {name} kept from the interrupted run", flush=True)
            continue
        argv = [*argv, "--out", str(out / name)]
        if args.resume and resume_path(out / name).exists():  # a collect or train cut off: on from its last shard/epoch
            argv.append("--resume")
        t0 = time.perf_counter()
        status = wpcanode(argv)
        wall = time.perf_counter() - t0
        row = {"output": name, "command": "wpcanode " + shlex.join(argv), "wall_time_s": wall, "exit": status}
        record["steps"].append(row)
        write_json(out / "recipe.json", record)
        if status != 0:
            raise SystemExit(f"recipe: step {name} exited {status}")
        if not name.startswith("data-"):
            write_json(out / name / "provenance.json", {**row, "machine": record["machine"]})
        print(f"recipe: {name} in {wall:.0f} s", flush=True)


if __name__ == "__main__":
    main()
