#!/usr/bin/env python3
"""Phase 1 training throughput: transition-steps per second (batch x horizon per optimiser step)
of the autoregressive H-step loss, for a model config and a few (batch, horizon) pairs, on one
device, with the trainer's step (wpcanode.learning.training.OptimiserStep) eager and, on CUDA,
captured in a CUDA graph; the dataset is collected on the spot (Warp world on the same device).
With --tta-s, also time-to-accuracy: each step kind trains a fresh model at a fixed horizon for
that many seconds (same seed and batches), with its (seconds, validation loss) curve and the
seconds it needs to reach the loss the eager run ends at. JSON output.

    python tools/bench_train.py --device cuda:0 --json bench_train_gpu.json --tta-s 200
    python tools/bench_train.py --device cpu --config quadrotor-small --pairs 512x1,512x10 --json bench_train_cpu.json
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import tempfile
import time

import torch
import warp as wp

from wpcanode.collect import collect
from wpcanode.core.fileio import write_json
from wpcanode.learning.dataset import load_dataset
from wpcanode.learning.models import state_error
from wpcanode.learning.train_job import load_train_config, model_layout
from wpcanode.learning.training import (
    OptimiserStep,
    draw_windows,
    fitted_model,
    phase1_loss,
    sample_windows,
    split_by_trajectory,
    trajectories_from,
)
from wpcanode.robot import get_robot


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    p.add_argument("--config", default="quadrotor")
    p.add_argument("--pairs", default="8192x1,8192x10,8192x25,32768x25", help="batch x horizon pairs")
    p.add_argument("--trajectories", type=int, default=20000)
    p.add_argument("--steps", type=int, default=20, help="optimiser steps timed per pair")
    p.add_argument("--json", required=True)
    p.add_argument("--tta-s", type=float, default=0.0,
                   help="time-to-accuracy: seconds of training per step kind (0: none)")  # fmt: skip
    p.add_argument("--tta-horizon", type=int, default=10)
    p.add_argument("--tta-every", type=int, default=50, help="optimiser steps between validations")
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    dev = torch.device(args.device)
    warp_dev = "cpu" if dev.type == "cpu" else f"cuda:{dev.index or 0}"
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        robot = get_robot("quadrotor")
        collect(
            robot.load_scene(),
            f"{tmp}/d",
            worlds=min(args.trajectories, 65536),
            trajectories=args.trajectories,
            device=warp_dev,
            progress=False,
        )
        collect_s = time.perf_counter() - t0
        data = load_dataset(f"{tmp}/d")
    cfg = load_train_config(robot, args.config)
    layout = model_layout(robot, cfg.model)
    traj = trajectories_from(data, layout.columns_in(robot.layout)).to(dev)
    model = fitted_model(cfg.model, layout, data.dt, traj)
    params = list(model.state_net.parameters()) + list(model.encoder.parameters())
    kinds = ["eager", "graph"] if dev.type == "cuda" else ["eager"]
    g = torch.Generator().manual_seed(0)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    rows = []
    for pair in args.pairs.split(","):
        batch, horizon = (int(v) for v in pair.split("x"))
        for kind in kinds:
            step = optimiser_step(model, traj, params, cfg.phase1, kind)
            for _ in range(OptimiserStep.WARM + 1):  # warm-up (and, for the graph, the capture)
                step(horizon, draw_windows(traj, horizon, batch, g), cfg.phase1.lr)
            sync()
            t0 = time.perf_counter()
            for _ in range(args.steps):
                step(horizon, draw_windows(traj, horizon, batch, g), cfg.phase1.lr)
            sync()
            sec = (time.perf_counter() - t0) / args.steps
            rows.append({"step": kind, "batch": batch, "horizon": horizon, "seconds_per_step": sec,
                         "transition_steps_per_s": batch * horizon / sec})  # fmt: skip
            print(f"{kind:5s} batch {batch:6d} H {horizon:3d}: {1e3 * sec:8.2f} ms/step, "
                  f"{batch * horizon / sec:.3e} transition-steps/s", flush=True)  # fmt: skip
    tta = time_to_accuracy(args, cfg, layout, data, traj, dev, sync, kinds) if args.tta_s else None
    report = {
        "benchmark": "train-phase1-throughput",
        "time_to_accuracy": tta,
        "device": str(dev),
        "device_name": torch.cuda.get_device_name(dev)
        if dev.type == "cuda"
        else platform.processor() or platform.machine(),
        "config": args.config,
        "model": {
            "hidden": list(cfg.model.hidden),
            "activation": cfg.model.activation,
            "integrator": cfg.model.integrator,
            "kind": cfg.model.kind,
        },
        "transitions": len(data),
        "collect_seconds": collect_s,
        "implementation": "AdamW with gradient clipping on the autoregressive rollout loss: "
        "wpcanode.learning.training.OptimiserStep, eager and captured in a CUDA graph (phase1.step)",
        "results": rows,
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }
    write_json(args.json, report)
    print(f"wrote {args.json}")


def optimiser_step(model, traj, params, phase_cfg, kind: str) -> OptimiserStep:
    """The trainer's step (wpcanode.learning.training) of the Phase 1 loss on ``traj``."""

    def loss(horizon, t, s):
        return phase1_loss(model, traj, horizon, (t, s), True)

    return OptimiserStep(loss, params, dataclasses.replace(phase_cfg, step=kind), kind == "graph")


def time_to_accuracy(args, cfg, layout, data, traj, dev, sync, kinds) -> dict:
    """Each step kind trains a fresh model (same seed, same batches) at a fixed horizon for
    ``--tta-s`` seconds, validating every ``--tta-every`` steps; then the seconds each kind needs to
    reach the validation loss the eager run ends at, and each one's (seconds, loss) curve."""
    train, val = split_by_trajectory(traj, cfg.phase1.val_fraction, cfg.phase1.seed)
    h = args.tta_horizon
    vx0, vu, ve, vt = sample_windows(val, h, 8192, torch.Generator().manual_seed(1))
    runs = {}
    for kind in kinds:
        torch.manual_seed(cfg.phase1.seed)
        model = fitted_model(cfg.model, layout, data.dt, train)
        params = list(model.state_net.parameters()) + list(model.encoder.parameters())
        step = optimiser_step(model, train, params, cfg.phase1, kind)
        g = torch.Generator().manual_seed(0)
        curve, steps, t0 = [], 0, time.perf_counter()
        while time.perf_counter() - t0 < args.tta_s:
            model.train()
            for _ in range(args.tta_every):
                step(h, draw_windows(train, h, cfg.phase1.batch_size, g), cfg.phase1.lr)
            steps += args.tta_every
            with torch.no_grad():
                model.eval()
                v = float(state_error(model, model.rollout(vx0, vu, model.encode(ve)), vt).mean())
            sync()
            curve.append((round(time.perf_counter() - t0, 3), v))
        runs[kind] = {"optimiser_steps": steps, "curve_seconds_val_loss": curve}
        print(f"{kind}: {steps} steps in {curve[-1][0]:.0f} s, validation loss {curve[-1][1]:.4f}", flush=True)
    target = runs["eager"]["curve_seconds_val_loss"][-1][1]
    for kind, run in runs.items():
        run["seconds_to_target"] = next((t for t, v in run["curve_seconds_val_loss"] if v <= target), None)
        print(f"{kind}: validation loss {target:.4f} (the eager run's last) after {run['seconds_to_target']} s")
    return {"horizon": h, "batch": cfg.phase1.batch_size, "seconds_per_kind": args.tta_s,
            "target_val_loss": target, "target": "the validation loss the eager run ends at", "runs": runs}  # fmt: skip


if __name__ == "__main__":
    main()
