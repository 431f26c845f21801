#!/usr/bin/env python3
"""The adaptive module's step response, any robot: a Phase 2 planner flies a task in a context that
changes (the quadrotor's `steps:0=A,T=B` wind, the rolling robot's patch crossings, pushing's
time_varying weight), and for every change of the privileged e the latent z~ = h(history) is
projected on the step it should make, f_k = <z~_k - g(e_before), g(e_after) - g(e_before)> /
|g(e_after) - g(e_before)|^2 (0 before, 1 once adapted). Per change: the steps until f first reaches
0.9 (time to 90 %), the overshoot max f - 1 until the next change, and in the settled window before it
the noise (std of f there, in units of the step). z~ is the planner's estimate before its latent lead:
h's output, or with --set mppi.latent_estimate=fit the context fitted through f and g (=handover: the one of the
two the planner takes, h's unled). JSON with every episode's numbers and the medians.

--shorten TAU (an experiment, 0 = off): when f's one-step residual with the last z~ leaves its robust
band (each state dimension's |r - median| / (1.4826 MAD) over the last M steps above TAU, two steps in
a row), h is given only the transitions since then, the older rows replaced by the training means as at
the episode's start, until its window has refilled.

    python tools/latent_step_response.py --robot quadrotor --model scenes/quadrotor/models/phase2 --task goal \
        --context "steps:0=-0.8,2.5=0.8" --set mppi.num_samples=128 --set mppi.horizon=30 --json out.json
    python tools/latent_step_response.py --robot sphero --model scenes/sphero/models/phase2 --task circle \
        --context layout1 --json out.json
    python tools/latent_step_response.py --robot push --model scenes/push/models/phase2 --task goal \
        --context time_varying --json out.json
    python tools/latent_step_response.py --plot out.png A.json B.json ...   (the mean f after the changes of each)
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch
import warp as wp

from wpcanode import get_robot
from wpcanode.core.fileio import write_json
from wpcanode.evaluate import make_controller
from wpcanode.render import pyplot, save_png

SETTLED = 0.9  # the fraction of the step that counts as adapted
TRACE = (10, 60)  # steps before / after a change kept as its f trace (the figure)


def changes(e: np.ndarray, threshold: float) -> list[int]:
    """Steps k where e (steps, ne) of one episode moves by more than ``threshold`` from e_{k-1}."""
    jumps = np.linalg.norm(np.diff(e, axis=0), axis=1)
    return [int(k) + 1 for k in np.flatnonzero(jumps > threshold)]


def responses(z: np.ndarray, g: np.ndarray, e: np.ndarray, threshold: float, history: int, dt: float) -> list[dict]:
    """Every change of one episode whose settled window before it is a full history long: its time to
    90 %, overshoot and the noise before it (z~, g(e) (steps, nz), e (steps, ne))."""
    out = []
    marks = changes(e, threshold)
    for i, k in enumerate(marks):
        before = marks[i - 1] if i else 0
        end = marks[i + 1] if i + 1 < len(marks) else len(z)
        if k - before < history or end - k < 2:  # no full history since the last change, or nothing after it
            continue
        g0, g1 = g[k - 1], g[k]
        step = g1 - g0
        size = float(step @ step)
        if size < 1e-12:
            continue
        f = (z - g0) @ step / size
        after = f[k:end]
        reached = np.flatnonzero(after >= SETTLED)
        settled = f[k - history : k]  # the last full history before the change
        out.append(
            {
                "step": k,
                "time_s": k * dt,
                "e_before": e[k - 1].tolist(),
                "e_after": e[k].tolist(),
                "steps_to_90": int(reached[0]) if reached.size else None,
                "seconds_to_90": float(reached[0] * dt) if reached.size else None,
                "overshoot": float(after.max() - 1.0),
                "noise_before": float(settled.std()),
                "offset_before": float(settled.mean()),
                "trace": f[max(k - TRACE[0], 0) : min(k + TRACE[1], end)].tolist(),  # from step k - TRACE[0]
            }
        )
    return out


class Shortened:
    """--shorten: h's history cut to the transitions since a change f's residual reveals."""

    def __init__(self, model, worlds: int, tau: float):
        self.model, self.tau, self.m = model, tau, model.config.history
        self.residuals: list[torch.Tensor] = []
        self.since = torch.full((worlds,), 10**6)
        self.mean_row = torch.cat([model.x_mean, model.u_mean]).float()
        self.triggers = 0

    @torch.no_grad()
    def __call__(self, history, x, z_last):
        h, nx, m = wp.to_torch(history).clone(), self.model.nx, self.m
        if z_last is not None:
            r = (self.model.step(h[:, -1, :nx], h[:, -1, nx:], z_last) - wp.to_torch(x)) / self.model.x_std
            self.residuals.append(r)
            recent = torch.stack(self.residuals[-m:])
            if len(self.residuals) > m // 2:
                base = recent[:-2]
                med = base.median(0).values
                mad = (base - med).abs().median(0).values * 1.4826 + 1e-6
                score = ((recent[-2:] - med).abs() / mad).amax(-1)  # (2, E)
                hit = (score > self.tau).all(0) & (self.since >= 2)
                self.since[hit] = 1  # the two transitions that revealed it are the new context's
                self.triggers += int(hit.sum())
            self.since += 1
        for w in torch.nonzero(self.since < m).flatten().tolist():
            h[w, : m - int(self.since[w])] = self.mean_row
        return wp.from_torch(h.contiguous())


def plot(paths: list[str], out: str) -> None:
    """--plot: f against the time after the change (the mean over every change of a run), one panel per robot,
    one line per JSON (labelled by its latent estimate and context)."""
    runs = [json.loads(open(p).read()) for p in paths]
    robots = list(dict.fromkeys(r["robot"] for r in runs))
    plt = pyplot()
    fig, axes = plt.subplots(1, len(robots), figsize=(5 * len(robots), 3.6), squeeze=False)
    for ax, robot in zip(axes[0], robots):
        for r in (r for r in runs if r["robot"] == robot):
            traces = [c["trace"] for ep in r["per_episode"] for c in ep if c["step"] >= TRACE[0]]
            n = max(map(len, traces))
            f = np.nanmean([t + [np.nan] * (n - len(t)) for t in traces], axis=0)
            t = (np.arange(n) - TRACE[0]) * r["dt_s"]
            ax.plot(
                t, f, label=f"{r.get('latent_estimate', 'module')}, {r['context']} ({r['median_steps_to_90']} steps)"
            )
        ax.axhline(SETTLED, color="0.6", lw=0.8, ls="--")
        ax.axvline(0.0, color="0.6", lw=0.8)
        ax.set(
            title=f"{robot}: z~ after a change", xlabel="time after the change (s)", ylabel="f (0: before, 1: after)"
        )
        ax.legend(fontsize=7)
    fig.tight_layout()
    save_png(fig, out)


def main() -> int:
    if "--plot" in sys.argv:
        p = argparse.ArgumentParser(description="the step responses of earlier runs as a figure")
        p.add_argument("--plot", required=True, help="the PNG to write")
        p.add_argument("runs", nargs="+", help="JSON files of this tool")
        args = p.parse_args()
        plot(args.runs, args.plot)
        print(f"-> {args.plot}")
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="quadrotor")
    p.add_argument("--model", required=True, help="a Phase 2 checkpoint directory")
    p.add_argument("--task", default="goal")
    p.add_argument("--context", required=True, help="a context spec with changes (the robot's --wind/--floor/--com)")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--threshold", type=float, default=None, help="|e_k - e_{k-1}| that counts as a change "
                   "(default: a tenth of e's spread over the run)")  # fmt: skip
    p.add_argument("--shorten", type=float, default=0.0, help="TAU > 0: shorten h's history at a detected change")
    p.add_argument("--set", action="append", default=[], help="scene override")
    p.add_argument("--device", default="cpu")
    p.add_argument("--json", required=True)
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    robot = get_robot(args.robot)
    scene = robot.load_scene(overrides=args.set)
    probe = robot.make_task(scene, args.task, 1, args.device)
    n = probe.starts_per_seed * args.seeds
    env = robot.make_env(scene, n, context=args.context, device=args.device)
    task = robot.make_task(scene, args.task, n, env.device)
    ctrl = make_controller("mppi", env, task, args.model)
    if getattr(ctrl, "phase", None) != 2:
        raise SystemExit(f"--model {args.model}: expected a Phase 2 checkpoint")
    model, adapt, estimate = ctrl.model, ctrl.adaptive.adapt, ctrl.estimate
    model.requires_grad_(False)
    z_seen, g_seen, e_seen = [], [], []
    shorten = Shortened(model, n, args.shorten) if args.shorten > 0 else None

    def recorded():  # z~ as the planner estimates it (before any lead), g(e_k) and e_k beside it
        z = estimate()
        with torch.no_grad():
            e = wp.to_torch(env.privileged).clone()
            z_seen.append(wp.to_torch(z).clone())
            g_seen.append(model.encode(e))
            e_seen.append(e)
        return z

    ctrl.estimate = recorded
    if shorten is not None:
        ctrl.adaptive.adapt = lambda history, x: adapt(shorten(history, x, z_seen[-1] if z_seen else None), x)
    starts = task.episode_starts(args.seeds, 0)
    env.reset(0, initial_state=starts)
    task.reset()
    ctrl.reset()
    t0 = time.perf_counter()
    for _ in range(env.max_steps):
        task.write_reference(env.step_count)
        env.step(ctrl())
        task.accumulate(env)
    wall = time.perf_counter() - t0
    z, g, e = (torch.stack(v).cpu().numpy().transpose(1, 0, 2) for v in (z_seen, g_seen, e_seen))  # (E, steps, .)
    spread = float(np.ptp(e, axis=(0, 1)).max())
    threshold = args.threshold if args.threshold is not None else 0.1 * spread
    history = model.config.history
    episodes = [responses(z[w], g[w], e[w], threshold, history, scene.dt) for w in range(n)]
    found = [r for ep in episodes for r in ep]
    reached = [r["steps_to_90"] for r in found if r["steps_to_90"] is not None]

    def median(key):
        values = [r[key] for r in found if r[key] is not None]
        return float(np.median(values)) if values else None

    metrics = task.metrics()
    first = next(iter(metrics))
    result = {
        "command": " ".join(["python", *sys.argv]),
        "robot": args.robot,
        "model": args.model,
        "task": args.task,
        "context": args.context,
        "overrides": args.set,
        "episodes": n,
        "history": history,
        "dt_s": scene.dt,
        "threshold": threshold,
        "latent_estimate": ctrl.planner.config.latent_estimate,
        "shorten_tau": args.shorten,
        "shorten_triggers": shorten.triggers if shorten is not None else None,
        "changes": len(found),
        "changes_reaching_90": len(reached),
        "median_steps_to_90": median("steps_to_90"),
        "median_seconds_to_90": median("seconds_to_90"),
        "median_overshoot": median("overshoot"),
        "median_noise_before": median("noise_before"),
        f"{first}_mean": float(np.nanmean(metrics[first])),
        "wall_time_s": wall,
        "per_episode": episodes,
    }
    write_json(args.json, result)
    print(
        f"{args.robot} {args.task} {args.context}: {len(found)} changes, {len(reached)} reach 90 % in a median "
        f"{result['median_steps_to_90']} steps ({result['median_seconds_to_90']} s), overshoot "
        f"{result['median_overshoot']}, noise before {result['median_noise_before']} -> {args.json}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
