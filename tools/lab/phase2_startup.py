#!/usr/bin/env python3
"""Phase 2 in the loop, episode by episode: where does the adaptive module lose against Phase 1?
Runs a Phase 2 checkpoint's MPPI planner (wpcanode.planning.controllers.LearnedMPPI) over the experiment's
8 vertex starts per condition, with the latent z~ = h(history) from the first step, or with the
privileged z = g(e_k) for the first --privileged-steps steps (the history fills meanwhile) and z~
after (--delay D: the privileged z of D steps earlier, g(e_{k-D}), to measure what a latent's lag costs;
--fit-context N: instead of h, z = g(e^) with e^ along the training wind's direction fitted to the last N
transitions through the learned f and g). The planner's lead (the scene's mppi.latent_lead) acts on z~ alone: a run
that puts another latent in (--privileged-steps > 0, --fit-context) turns it off, as those were measured;
--set mppi.latent_lead=0 gives z~ unled;
logs the latent error |z~ - g(e_k)|^2 per episode, the latent's lag (the d in [0, M) for which
z~_k, before any lead, is nearest g(e_{k-d}) after the first M steps) and the final-1-s RMSE per episode. JSON out.

    python tools/lab/phase2_startup.py --model scenes/quadrotor/models/phase2 --privileged-steps 0,60 --json out.json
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


def fit_context(
    model, a: torch.Tensor, history: torch.Tensor, x: torch.Tensor, n: int, direction: torch.Tensor
) -> torch.Tensor:
    """a^ (E,): the training wind's magnitude along its direction (e = a d, the training range's one degree of
    freedom) for which f(., ., g(a^ d)) best predicts the velocity changes of the last n transitions of the
    history (rows (x_i, u_i), then the current x), from a (the last estimate): L-BFGS on the normalised error."""
    nx, (v0, v1) = model.nx, model.layout.block("velocity")
    xs, us = history[:, -n:, :nx].reshape(-1, nx), history[:, -n:, nx:].reshape(-1, model.nu)
    target = torch.cat([history[:, -n + 1 :, :nx], x[:, None]], dim=1).reshape(-1, nx)[:, v0:v1]
    a = a.clone().requires_grad_(True)
    opt = torch.optim.LBFGS([a], lr=1.0, max_iter=12, line_search_fn="strong_wolfe")

    def loss():
        opt.zero_grad()
        z = model.encode(a[:, None] * direction).repeat_interleave(n, dim=0)
        err = ((model.step(xs, us, z)[:, v0:v1] - target) / model.x_std[v0:v1]).square().sum()
        err.backward()
        return err

    opt.step(loss)
    return a.detach()


def episode_set(
    scene, model: str, wind: str, task_name: str, privileged_steps: int, delay: int, fit: int, device: str
) -> dict:
    env = QuadrotorEnv(scene, 8, wind=wind, device=device)
    task = Task(scene, task_name, 8, env.device)
    ctrl = LearnedMPPI(env, task, model)
    if ctrl.phase != 2:
        raise SystemExit(f"--model {model}: expected a Phase 2 checkpoint")
    if privileged_steps or fit:  # the lead follows z~'s trend; another latent put in is planned with as it is
        ctrl.lead = None
    adapt, step = ctrl.adaptive.adapt, [0]
    z_seen, z_true_seen = [], []
    ctrl.model.requires_grad_(False)
    dev = ctrl.model.e_mean.device
    d = torch.tensor(scene.winds.train.direction, dtype=torch.float32, device=dev)
    d = d / d.norm()
    a_hat = torch.full((env.num_worlds,), float(ctrl.model.e_mean @ d), device=dev)  # from the training mean

    def latent(history, x):  # z~ (or g(e^)), or g(e_{k-delay}) while step < privileged_steps; its error either way
        z = adapt(history, x)
        if fit and step[0] > fit:  # a full window of recorded transitions
            a_hat.copy_(fit_context(ctrl.model, a_hat, wp.to_torch(history), wp.to_torch(x), fit, d))
        with torch.no_grad():
            if fit:
                wp.to_torch(z).copy_(ctrl.model.encode(a_hat[:, None] * d))
            z_seen.append(wp.to_torch(z).clone())  # kept on the device, copied to the host once after the episode
            z_true_seen.append(ctrl.model.encode(wp.to_torch(env.privileged)))
            if step[0] < privileged_steps:  # g(e) of `delay` steps earlier (of the first step before that)
                wp.to_torch(z).copy_(z_true_seen[max(0, step[0] - delay)])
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
    zs, zt = (torch.stack(v).cpu().numpy() for v in (z_seen, z_true_seen))  # (steps, 8, nz)
    m = ctrl.model.config.history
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


def step_counts(text: str, flag: str) -> list[int]:
    """A comma-separated list of step counts >= 0, or a one-line error naming the flag."""
    counts = [int(v) if v.strip().isdigit() else -1 for v in text.split(",")]
    if min(counts) < 0:
        raise SystemExit(f"{flag} {text!r}: expected comma-separated step counts >= 0")
    return counts


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True, help="Phase 2 checkpoint directory")
    p.add_argument("--privileged-steps", default="0,60", help="comma-separated: steps with g(e_k) before z~ takes over")
    p.add_argument(
        "--delay", default="0", help="comma-separated: steps by which the privileged z lags (z = g(e_{k-D}))"
    )
    p.add_argument(
        "--fit-context",
        type=int,
        default=0,
        help="N > 0: z = g(e^), e^ fitted so that f predicts the last N velocity changes (instead of h); 0: h",
    )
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
    if args.fit_context < 0:
        raise SystemExit(f"--fit-context {args.fit_context}: expected a number of transitions >= 0 (0: h)")
    scene = load_scene(overrides=args.set)
    out = {
        "model": args.model,
        "overrides": args.set,
        "fit_context": args.fit_context,
        "results": {},
    }
    runs = [
        (n, d)
        for n in step_counts(args.privileged_steps, "--privileged-steps")
        for d in step_counts(args.delay, "--delay")
    ]
    for n, d in runs:
        for wind, task in cells:
            r = episode_set(scene, args.model, wind, task, n, d, args.fit_context, args.device)
            out["results"][f"privileged_{n}{f'_delay_{d}' if d else ''}/{wind}/{task}"] = r
            label = f"privileged {n:3d} steps" + (f" delay {d}" if d else "")
            print(
                f"{label}  {wind:8s} {task:6s}  mean {r['rmse_mean_m']:.4f} m  z~ lag "
                f"{r['latent_lag_steps']} steps  per episode " + " ".join(f"{v:.3f}" for v in r["rmse_final_m"]),
                flush=True,
            )
            write_json(args.json, out)


if __name__ == "__main__":
    main()
