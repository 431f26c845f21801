#!/usr/bin/env python3
"""The fitted context's cost per control step (planning/context_fit.py) against the adaptive module h's, per robot:
``ContextFit.fit`` and ``ContextDynamics.adapt`` timed on histories the shipped Phase 2 model makes itself (random
actions about the data's mean, one context), at the planner's default windows. JSON with the milliseconds.

    python tools/context_fit_cost.py --json out.json [--threads 1] [--worlds quadrotor=32,push=64,sphero=32]
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

from wpcanode import get_robot
from wpcanode.core.fileio import write_json
from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.planning.context_fit import ContextFit
from wpcanode.planning.mppi import MPPIConfig


def shipped(robot: str):
    """The robot's shipped Phase 2 model on the CPU, frozen."""
    r = get_robot(robot)
    model, _ = load_checkpoint(r.scenes_dir() / "models" / "phase2", robot=r, dt=r.load_scene().dt, device="cpu")
    return model.requires_grad_(False)


def model_history(model, e_rows: torch.Tensor, seed: int = 0, noise: float = 0.0):
    """A history (E, M, nx + nu) and the current state made by the model itself: random actions about the data's
    mean, e_rows (E, M, ne) the context of each transition, plus ``noise`` x delta_std on every next state."""
    g = torch.Generator().manual_seed(seed)
    worlds, m = e_rows.shape[:2]
    x = model.renormalise(model.x_mean + 0.3 * model.x_std * torch.randn(worlds, model.nx, generator=g))
    rows = []
    with torch.no_grad():
        for i in range(m):
            u = model.u_mean + 0.5 * model.u_std * torch.randn(worlds, model.nu, generator=g)
            rows.append(torch.cat([x, u], dim=-1))
            x = model.step(x, u, model.encode(e_rows[:, i]))
            x = model.renormalise(x + noise * model.delta_std * torch.randn(x.shape, generator=g))
    return torch.stack(rows, dim=1), x


def timed(fn, repeats: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t) / repeats * 1e3


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--worlds", default="quadrotor=32,push=64,sphero=32")
    p.add_argument("--repeats", type=int, default=20)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    defaults = MPPIConfig()
    rows = {}
    for item in args.worlds.split(","):
        robot, worlds = item.split("=")
        model, worlds = shipped(robot), int(worlds)
        history, x = model_history(model, model.e_mean.repeat(worlds, model.config.history, 1))
        fit = ContextFit(model, worlds, defaults.latent_fit_gamma, "cpu", defaults.latent_fit_order,
                         defaults.latent_fit_window)  # fmt: skip
        fit.seen = model.config.history
        with torch.no_grad():
            rows[robot] = {
                "worlds": worlds,
                "windows": fit.windows,
                "fit_ms": timed(lambda: fit.fit(history, x), args.repeats),
                "module_ms": timed(lambda: model.adapt(history, x), args.repeats),
            }
        print(
            f"{robot:10s} {worlds:4d} worlds: fit {rows[robot]['fit_ms']:.2f} ms, h {rows[robot]['module_ms']:.2f} ms"
        )
    write_json(args.json, {"command": " ".join(["python", *sys.argv]), "threads": args.threads, "robots": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
