#!/usr/bin/env python3
"""Where a quadrotor controller's final-second error comes from: for goal reaching, the mean offset
from the goal (x, y, z) and its spread over the final second; for circle tracking, the flown path's
radius and phase about the circle's centre against the reference's (a smaller circle, a lag or a
lead) and the height error. 8 vertex starts x seeds per wind, the scene's episode; JSON per
controller and wind. Controllers are CONTROLLER[:CHECKPOINT] as `wpcanode eval` takes them.

    python tools/lab/tracking_errors.py datt:scenes/quadrotor/models/datt pid --json out.json --device cpu
"""

from __future__ import annotations

import argparse

import numpy as np
import warp as wp

from wpcanode.core.fileio import write_json
from wpcanode.evaluate import evaluate
from wpcanode.robots.quadrotor.scene import load_scene

WINDS = ("sinusoid", "fan")


def goal_offsets(scene, states: np.ndarray, reference: np.ndarray) -> dict:
    """The scene's final window (1 s): the mean position error (x, y, z) over it and episodes, and its std over time."""
    last = scene.final_window_steps
    d = states[-last:, :, :3] - reference[-last:, :, :3]
    return {"mean_offset_xyz_m": d.mean((0, 1)).tolist(), "std_over_time_xyz_m": d.std(0).mean(0).tolist()}


def circle_shape(scene, states: np.ndarray, reference: np.ndarray) -> dict:
    """The final window, about the circle's centre (the reference's mean over its last two periods): the
    flown and reference radii, the phase by which the vehicle trails the reference (rad and s; negative:
    ahead) and the mean height error."""
    last = scene.final_window_steps
    periods = int(round(2 * scene.task.circle_period / scene.dt))
    centre = reference[-periods:, :, :3].mean(0, keepdims=True)
    p, q = states[-last:, :, :3] - centre, reference[-last:, :, :3] - centre
    lag = np.angle(np.exp(1j * (np.arctan2(q[..., 1], q[..., 0]) - np.arctan2(p[..., 1], p[..., 0]))))
    return {
        "reference_radius_m": float(np.linalg.norm(q[..., :2], axis=-1).mean()),
        "flown_radius_m": float(np.linalg.norm(p[..., :2], axis=-1).mean()),
        "phase_lag_rad": float(lag.mean()),
        "phase_lag_s": float(lag.mean() * scene.task.circle_period / (2 * np.pi)),
        "height_error_m": float(np.abs(p[..., 2] - q[..., 2]).mean()),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("controllers", nargs="+", help="CONTROLLER[:CHECKPOINT], e.g. datt:scenes/quadrotor/models/datt")
    p.add_argument("--json", required=True, help="output JSON")
    p.add_argument("--set", action="append", default=[], help="scene override, e.g. mppi.num_samples=128")
    p.add_argument("--seeds", type=int, default=1, help="episodes per start vertex")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    scene = load_scene(overrides=args.set)
    wp.config.log_level = wp.LOG_WARNING
    results: dict[str, dict] = {}
    for spec in args.controllers:
        controller, _, model = spec.partition(":")
        for wind in WINDS:
            for task, shape in (("goal", goal_offsets), ("circle", circle_shape)):
                r, ro = evaluate(scene, task, wind, controller, seeds=args.seeds, device=args.device, record=True,
                                 model=model or None)  # fmt: skip
                row = {"rmse_mean_m": r["rmse_mean_m"], "failed_episodes": r["failed_episodes"],
                       **shape(scene, ro.states, ro.reference)}  # fmt: skip
                results[f"{spec}/{wind}/{task}"] = row
                print(spec, wind, task, {k: np.round(v, 3).tolist() for k, v in row.items()}, flush=True)
    write_json(args.json, {"seeds": args.seeds, "device": args.device, "overrides": args.set, "results": results})


if __name__ == "__main__":
    main()
