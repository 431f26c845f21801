"""The paper's pushing task: the box from similar start poses to the goal (metric: the minimum distance
of its centre to the goal over the episode), and the same with an obstacle on the straight line that
only the planner's barrier knows (metric as well: the closest the footprint came to it; negative: a
hit). References and metrics on the device (kernels/push/tasks.py)."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...core.seeds import world_seeds
from ...kernels.push import tasks as task_kernels
from ...kernels.push.cost import REFERENCE_WIDTH
from .env import states
from .scene import TASKS, PushScene

METRICS = ("min_goal_distance", "final_goal_distance", "obstacle_clearance")


class Task:
    """One task for E worlds (a wpcanode.robot.Task)."""

    failure_limits = ()  # failed: the box left the table or went non-finite

    def __init__(self, scene: PushScene, name: str, num_worlds: int, device):
        if name not in TASKS:
            raise ConfigError(f"--task {name!r}: unknown task; expected one of {', '.join(TASKS)}")
        self.name, self.scene, self.num_worlds = name, scene, num_worlds
        self.device = wp.get_device(device)
        self.starts_per_seed = scene.task.starts_per_seed
        t = scene.task
        row = np.array([*t.goal, *t.obstacle], np.float32)
        self.param = wp.array(np.tile(row, (num_worlds, 1)), dtype=float, device=self.device)
        # the planner's barrier: the obstacle inflated by the box's extent ([centre xyz, radius] rows)
        self.obstacles = (
            np.array([[t.obstacle[0], t.obstacle[1], 0.0, t.obstacle[2] + t.obstacle_clearance]], np.float32)
            if name == "obstacle"
            else None
        )
        self._now = wp.zeros((num_worlds, 1, REFERENCE_WIDTH), dtype=float, device=self.device)
        self.reference = self._now.reshape((num_worlds, REFERENCE_WIDTH))  # the goal
        self.metric_sums = wp.zeros((num_worlds, task_kernels.METRIC_WIDTH), dtype=float, device=self.device)
        wp.launch(
            task_kernels.write_goal, dim=(num_worlds, 1), inputs=[self.param], outputs=[self._now], device=self.device
        )

    def reset(self) -> None:
        self.metric_sums.assign(np.tile(np.array([1.0e30, 1.0e30, 1.0e30, 0.0], np.float32), (self.num_worlds, 1)))

    def write_reference(self, step_count: wp.array) -> None:
        """The goal does not move: written once."""

    def write_horizon_reference(self, step_count: wp.array, out: wp.array, stride: float = 1.0) -> None:
        """out (E, H, 2): the goal at every step of the horizon (whatever the planner's step)."""
        wp.launch(task_kernels.write_goal, dim=out.shape[:2], inputs=[self.param], outputs=[out], device=self.device)

    def accumulate(self, env) -> None:
        m = self.scene.model
        wp.launch(
            task_kernels.accumulate_push_metrics,
            dim=self.num_worlds,
            inputs=[self.param, m.half_size[0], m.half_size[1], env.pose, env.step_count],
            outputs=[self.metric_sums],
            device=self.device,
        )

    def metrics(self) -> dict[str, np.ndarray]:
        s = self.metric_sums.numpy().astype(np.float64)
        pushed = s[:, 3] > 0
        out = {METRICS[0]: np.where(pushed, s[:, 0], np.nan), METRICS[1]: np.where(pushed, s[:, 1], np.nan)}
        if self.name == "obstacle":
            out[METRICS[2]] = np.where(pushed, s[:, 2], np.nan)
        return out

    def episode_starts(self, seeds: int, seed: int = 0) -> np.ndarray:
        """(starts_per_seed * seeds, 4) initial poses: task.start jittered by start_jitter (uniform in a
        disc) and heading_jitter_deg. Episode i draws from (seed, i) alone."""
        t, n = self.scene.task, self.starts_per_seed * seeds
        positions, headings = np.zeros((n, 2)), np.zeros(n)
        for i, s in enumerate(world_seeds(seed, np.arange(n))):
            rng = np.random.default_rng(int(s))
            r, a = t.start_jitter * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
            positions[i] = np.array(t.start[:2]) + r * np.array([math.cos(a), math.sin(a)])
            headings[i] = math.radians(t.start[2] + t.heading_jitter_deg * rng.uniform(-1.0, 1.0))
        return states(positions, headings)

    def describe(self) -> dict:
        t = self.scene.task
        out = {"pushes": t.pushes, "start": list(t.start), "goal_m": list(t.goal)}
        if self.name == "obstacle":
            out["obstacle_m"] = list(t.obstacle)
            out["obstacle_clearance_m"] = t.obstacle_clearance
        return out
