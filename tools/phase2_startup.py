#!/usr/bin/env python3
"""Phase 2 in the loop, episode by episode: where does the adaptive module lose against Phase 1?
Runs a Phase 2 checkpoint's MPPI planner (wpcanode.planning.controllers.LearnedMPPI) over the experiment's
8 vertex starts per condition, with the latent z~ = h(history) from the first step, or with the
privileged z = g(e_k) for the first --privileged-steps steps (the history fills meanwhile) and z~
after; logs the latent error |z~ - g(e_k)|^2 per episode, the latent's lag (the d in [0, M) for which
z~_k is nearest g(e_{k-d}) after the first M steps) and the final-1-s RMSE per episode. JSON out.

    python tools/phase2_startup.py --model scenes/quadrotor/models/phase2 --privileged-steps 0,60 --json out.json
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
import warp as wp
from wpcanode.kernels.status import FAILED

from wpcanode.core.fileio import write_json
from wpcanode.planning.controllers import LearnedMPPI
from wpcanode.robots.quadrotor.env import QuadrotorEnv
from wpcanode.robots.quadrotor.scene import load_scene
from wpcanode.robots.quadrotor.tasks import Task

CONDITIONS = [("sinusoid", "goal"), ("sinusoid", "circle"), ("fan", "goal"), ("fan", "circle")]


def episode_set(scene, model: str, wind: str, task_name: str, privileged_steps: int, device: str) -> dict:
    env = QuadrotorEnv(scene, 8, wind=wind, device=device)
    task = Task(scene, task_name, 8, env.device)
    ctrl = LearnedMPPI(env, task, model)
    if ctrl.phase != 2:
        raise SystemExit(f"--model {model}: expected a Phase 2 checkpoint")
    adapt, step = ctrl.adaptive.adapt, [0]
    z_seen, z_true_seen = [], []

    def latent(history, x):  # z~, or g(e_k) while step < privileged_steps; the error of z~ either way
        z = adapt(history, x)
        with torch.no_grad():
            z_true = ctrl.model.encode(wp.to_torch(env.privileged))
            z_seen.append(wp.to_torch(z).cpu().numpy().copy())
            z_true_seen.append(z_true.cpu().numpy())
            if step[0] < privileged_steps:
                wp.to_torch(z).copy_(z_true)
        step[0] += 1
        return z

    ctrl.adaptive.adapt = latent
    x0 = task.episode_starts(1)
    env.reset(0, initial_state=x0)
    task.reset()
    ctrl.reset()
    for _ in range(env.max_steps):
        task.write_reference(env.step_count)
        env.step(ctrl())
        task.accumulate(env)
    final, _ = task.rmse()
    zs, zt, m = np.array(z_seen), np.array(z_true_seen), ctrl.model.config.history  # (steps, 8, nz)
    err = ((zs - zt) ** 2).mean(2)  # (steps, 8)
    # the latent's lag: the d that brings z~_k nearest g(e_{k-d}) after the first M steps
    lag_mse = [float(((zs[m + d :] - zt[m : len(zt) - d]) ** 2).mean()) for d in range(m)]
    failed = (env.status.numpy() & FAILED) != 0
    return {
        "rmse_final_m": final.tolist(),
        "failed": failed.tolist(),
        "rmse_mean_m": float(np.nanmean(final)),
        "latent_mse_first_50": err[:50].mean(0).tolist(),
        "latent_mse_after_50": err[50:].mean(0).tolist(),
        "latent_lag_steps": int(np.argmin(lag_mse)),
        "latent_mse_at_lag": min(lag_mse),
        "starts": x0[:, :3].tolist(),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True, help="Phase 2 checkpoint directory")
    p.add_argument("--privileged-steps", default="0,60", help="comma-separated: steps with g(e_k) before z~ takes over")
    p.add_argument(
        "--conditions",
        default=",".join(f"{w}/{t}" for w, t in CONDITIONS),
        help="comma-separated WIND/TASK cells (default: the experiment's four)",
    )
    p.add_argument("--set", action="append", default=["mppi.num_samples=128"], help="scene override")
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", required=True)
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    cells = [tuple(c.strip().split("/")) for c in args.conditions.split(",")]
    for c in cells:
        if len(c) != 2 or c[0] not in ("sinusoid", "fan") or c[1] not in ("goal", "circle"):
            raise SystemExit(
                f"--conditions {args.conditions!r}: expected WIND/TASK cells, WIND sinusoid or fan, TASK goal or circle"
            )
    scene = load_scene(overrides=args.set)
    out = {"model": args.model, "overrides": args.set, "results": {}}
    for n in (int(v) for v in args.privileged_steps.split(",")):
        for wind, task in cells:
            r = episode_set(scene, args.model, wind, task, n, args.device)
            out["results"][f"privileged_{n}/{wind}/{task}"] = r
            print(
                f"privileged {n:3d} steps  {wind:8s} {task:6s}  mean {r['rmse_mean_m']:.4f} m  z~ lag "
                f"{r['latent_lag_steps']} steps  per episode " + " ".join(f"{v:.3f}" for v in r["rmse_final_m"]),
                flush=True,
            )
            write_json(args.json, out)


if __name__ == "__main__":
    main()
