#!/usr/bin/env python3
"""Phase 1 training throughput: transition-steps per second (batch x horizon per optimiser step)
of the autoregressive H-step loss, for a model config and a few (batch, horizon) pairs, on one
device; the dataset is collected on the spot (Warp world on the same device). With --tta-target,
also time-to-accuracy: wall seconds of Phase 1 training (fixed horizon, AdamW, the config's batch)
until the validation loss at that horizon (trajectory-split validation set) reaches the target,
with the (seconds, loss) curve. JSON output.

    python tools/bench_train.py --device cuda:0 --json bench_train_gpu.json --tta-target 1.0
    python tools/bench_train.py --device cpu --config quadrotor-small --pairs 512x1,512x10 --json bench_train_cpu.json
"""

from __future__ import annotations

import argparse
import platform
import tempfile
import time

import torch
import warp as wp

from wpcanode.core.fileio import write_json
from wpcanode.learning.dataset import collect, load_dataset
from wpcanode.learning.models import ContextDynamics, state_error
from wpcanode.learning.train_job import load_train_config, model_layout
from wpcanode.learning.training import sample_windows, split_by_trajectory, trajectories_from
from wpcanode.robot import get_robot


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda:0" if torch.cuda.is_available() else "cpu")
    p.add_argument("--config", default="quadrotor")
    p.add_argument("--pairs", default="8192x1,8192x10,8192x25,32768x25", help="batch x horizon pairs")
    p.add_argument("--trajectories", type=int, default=20000)
    p.add_argument("--steps", type=int, default=20, help="optimiser steps timed per pair")
    p.add_argument("--json", required=True)
    p.add_argument(
        "--tta-target",
        type=float,
        default=None,
        help="time-to-accuracy: validation loss (state_error at --tta-horizon) to reach",
    )
    p.add_argument("--tta-horizon", type=int, default=10)
    p.add_argument("--tta-max-s", type=float, default=900.0, help="give up after this many seconds of training")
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
    model = ContextDynamics(cfg.model, layout, data.dt).to(dev)
    s = traj.steps
    model.fit_normalisation(
        traj.X[:, :s].reshape(-1, model.nx),
        traj.U.reshape(-1, model.nu),
        traj.E.reshape(-1, model.ne),
        traj.X[:, 1:].reshape(-1, model.nx),
    )
    opt = torch.optim.AdamW(list(model.state_net.parameters()) + list(model.encoder.parameters()), lr=1e-3)
    g = torch.Generator().manual_seed(0)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    rows = []
    for pair in args.pairs.split(","):
        batch, horizon = (int(v) for v in pair.split("x"))

        def step(batch=batch, horizon=horizon):
            x0, u, e, target = sample_windows(traj, horizon, batch, g)
            loss = state_error(model, model.rollout(x0, u, model.encode(e)), target).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()

        step()
        sync()
        t0 = time.perf_counter()
        for _ in range(args.steps):
            step()
        sync()
        sec = (time.perf_counter() - t0) / args.steps
        rows.append(
            {
                "batch": batch,
                "horizon": horizon,
                "seconds_per_step": sec,
                "transition_steps_per_s": batch * horizon / sec,
            }
        )
        print(
            f"batch {batch:6d} H {horizon:3d}: {1e3 * sec:8.2f} ms/step, {batch * horizon / sec:.3e} "
            "transition-steps/s",
            flush=True,
        )
    tta = time_to_accuracy(args, cfg, layout, data, traj, dev, sync) if args.tta_target is not None else None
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
        "implementation": "torch eager, AdamW, autoregressive rollout loss (wpcanode.learning.training)",
        "results": rows,
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }
    write_json(args.json, report)
    print(f"wrote {args.json}")


def time_to_accuracy(args, cfg, layout, data, traj, dev, sync) -> dict:
    """Train a fresh model at a fixed horizon until the validation loss reaches the target."""
    torch.manual_seed(cfg.phase1.seed)
    train, val = split_by_trajectory(traj, cfg.phase1.val_fraction, cfg.phase1.seed)
    model = ContextDynamics(cfg.model, layout, data.dt).to(dev)
    s, h = train.steps, args.tta_horizon
    model.fit_normalisation(
        train.X[:, :s].reshape(-1, model.nx),
        train.U.reshape(-1, model.nu),
        train.E.reshape(-1, model.ne),
        train.X[:, 1:].reshape(-1, model.nx),
    )
    opt = torch.optim.AdamW(list(model.state_net.parameters()) + list(model.encoder.parameters()), lr=cfg.phase1.lr)
    g = torch.Generator().manual_seed(0)
    vx0, vu, ve, vt = sample_windows(val, h, 8192, torch.Generator().manual_seed(1))
    curve, reached, steps, t0 = [], None, 0, time.perf_counter()
    while time.perf_counter() - t0 < args.tta_max_s:
        for _ in range(args.tta_every):
            x0, u, e, target = sample_windows(train, h, cfg.phase1.batch_size, g)
            loss = state_error(model, model.rollout(x0, u, model.encode(e)), target).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        steps += args.tta_every
        with torch.no_grad():
            v = float(state_error(model, model.rollout(vx0, vu, model.encode(ve)), vt).mean())
        sync()
        curve.append((round(time.perf_counter() - t0, 3), v))
        if v <= args.tta_target:
            reached = curve[-1][0]
            break
    print(
        f"time to val loss {args.tta_target} at H {h}: {reached if reached is not None else 'not reached'} s "
        f"({steps} steps)",
        flush=True,
    )
    return {
        "target_val_loss": args.tta_target,
        "horizon": h,
        "batch": cfg.phase1.batch_size,
        "seconds_to_target": reached,
        "optimiser_steps": steps,
        "curve_seconds_val_loss": curve,
        "max_seconds": args.tta_max_s,
    }


if __name__ == "__main__":
    main()
