#!/usr/bin/env python3
"""The picture of one MPPI call: a learned planner's sampled predicted paths coloured by cost, its chosen plan and
the horizon's reference, for one world at one control step of a condition (the fan the 3-D viewer draws live,
wpcanode.viewer). PNG and a JSON of what it shows.

    python tools/mppi_fan.py --robot quadrotor --task circle --context fan --model scenes/quadrotor/models/phase2 \\
        --step 60 --samples 256 --png docs/mppi_fan.png --json docs/results/mppi_fan.json
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from wpcanode.core.fileio import write_json
from wpcanode.evaluate import make_controller
from wpcanode.render import plot_sample_fan
from wpcanode.robot import get_robot


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--robot", default="quadrotor")
    p.add_argument("--task", default=None)
    p.add_argument("--context", default=None)
    p.add_argument("--model", required=True, help="a learned planner's checkpoint (--controller mppi)")
    p.add_argument("--step", type=int, default=60, help="the control step drawn")
    p.add_argument("--world", type=int, default=0, help="the episode drawn (of the task's starts)")
    p.add_argument("--samples", type=int, default=256, help="sampled paths drawn")
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[])
    p.add_argument("--png", required=True)
    p.add_argument("--json", required=True)
    args = p.parse_args()
    robot = get_robot(args.robot)
    scene = robot.load_scene(None, args.set)
    task_name, context = args.task or robot.tasks[0], args.context or robot.cli.default_context
    probe = robot.make_task(scene, task_name, 1, args.device)
    n = probe.starts_per_seed
    env = robot.make_env(scene, n, context=context, device=args.device)
    task = robot.make_task(scene, task_name, n, env.device)
    ctrl = make_controller("mppi", env, task, args.model)
    env.reset(0, initial_state=task.episode_starts(1, 0))
    ctrl.reset()
    task.reset()
    for _ in range(args.step):
        task.write_reference(env.step_count)
        env.step(ctrl())
    task.write_reference(env.step_count)
    w = args.world
    warm = ctrl.planner.nominal.numpy()[w].copy()
    ctrl()
    paths, costs, plan = ctrl.sample_fan(w, warm, args.samples)
    a, b = ctrl.model.layout.block("position")
    lift = robot.view.lift
    reference = lift(scene, ctrl.planner.reference.numpy()[w, :, : b - a])
    title = (f"{args.robot} {task_name}, {robot.cli.context_flag} {context}: step {args.step} of world {w}, "
             f"{len(costs)} of K = {ctrl.planner.cost.shape[1]} samples, H = {plan.shape[0] - 1}")  # fmt: skip
    plot_sample_fan(args.png, lift(scene, paths[..., a:b]), costs, lift(scene, plan[:, a:b]), reference, scene.dt,
                    title, robot, scene, context)  # fmt: skip
    write_json(args.json, {"command": "python " + " ".join(sys.argv), "robot": args.robot, "task": task_name,
                           "context": context, "model": args.model, "step": args.step, "world": w,
                           "samples_drawn": len(costs), "num_samples": ctrl.planner.cost.shape[1],
                           "horizon": plan.shape[0] - 1, "cost_min": float(np.min(costs)),
                           "cost_median": float(np.median(costs)), "cost_max": float(np.max(costs)),
                           "plan_final_distance_to_reference_m": float(np.linalg.norm(lift(scene, plan[-1:, a:b])[0]
                                                                                      - reference[-1])),
                           "png": args.png})  # fmt: skip
    print(f"wrote {args.png}: {len(costs)} sampled paths, costs {np.min(costs):.3g} .. {np.max(costs):.3g}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
