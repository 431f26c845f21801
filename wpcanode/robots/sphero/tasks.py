"""The paper's rolling-robot tasks: goal reaching (the table's centre from random starts; metric: the
minimum distance to the goal) and circle and triangle tracking (both paths from the same start;
metric: the mean distance to the nearest point of the path), references and metrics on the device
(kernels/sphero/tasks.py), at the camera's 60 frames per second."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...core.seeds import world_seeds
from ...kernels.sphero import tasks as task_kernels
from .env import states
from .scene import SpheroScene

TASKS = {
    "goal": int(task_kernels.TASK_GOAL),
    "circle": int(task_kernels.TASK_CIRCLE),
    "triangle": int(task_kernels.TASK_TRIANGLE),
}
METRICS = {"goal": "min_goal_distance", "circle": "mean_path_distance", "triangle": "mean_path_distance"}


class Task:
    """One task for E worlds (a wpcanode.robot.Task)."""

    obstacles = None  # no obstacle in the rolling robot's tasks
    failure_limits = ()  # failed: left the table or went non-finite

    def __init__(self, scene: SpheroScene, name: str, num_worlds: int, device):
        if name not in TASKS:
            raise ConfigError(f"--task {name!r}: unknown task; expected one of {', '.join(TASKS)}")
        self.name, self.kind, self.scene, self.num_worlds = name, TASKS[name], scene, num_worlds
        self.device = wp.get_device(device)
        self.starts_per_seed = scene.task.starts_per_seed
        t = scene.task
        row = (
            [*t.goal, 0.0, 0.0, 0.0] if name == "goal" else [*t.path_centre, t.path_radius, t.path_speed, t.path_phase]
        )
        self.param = wp.array(np.tile(np.array(row, np.float32), (num_worlds, 1)), dtype=float, device=self.device)
        self._now = wp.zeros((num_worlds, 1, task_kernels.REFERENCE_WIDTH), dtype=float, device=self.device)
        self.reference = self._now.reshape(
            (num_worlds, task_kernels.REFERENCE_WIDTH)
        )  # [p_ref, v_ref, heading ref, pure pursuit] now
        self.metric_sums = wp.zeros((num_worlds, task_kernels.METRIC_WIDTH), dtype=float, device=self.device)

    def reset(self) -> None:
        self.metric_sums.assign(np.tile(np.array([1.0e30, 0.0, 0.0, 0.0], np.float32), (self.num_worlds, 1)))

    def write_reference(self, step_count: wp.array) -> None:
        wp.launch(
            task_kernels.write_reference,
            dim=self.num_worlds,
            inputs=[self.kind, self.param, self.scene.dt, step_count],
            outputs=[self._now],
            device=self.device,
        )

    def write_horizon_reference(self, step_count: wp.array, out: wp.array, stride: float = 1.0) -> None:
        """out (E, H, 6): the reference at the times of the planner's predicted states, ``stride`` control steps
        apart."""
        wp.launch(
            task_kernels.write_horizon_reference,
            dim=out.shape[:2],
            inputs=[self.kind, self.param, self.scene.dt, float(stride), step_count],
            outputs=[out],
            device=self.device,
        )

    def accumulate(self, env) -> None:
        """After every control step: the distances of its camera frames."""
        wp.launch(
            task_kernels.accumulate_path_error,
            dim=self.num_worlds,
            inputs=[self.kind, self.param, env.frame_positions, env.step_count],
            outputs=[self.metric_sums],
            device=self.device,
        )

    def metrics(self) -> dict[str, np.ndarray]:
        s = self.metric_sums.numpy().astype(np.float64)
        if self.name == "goal":
            return {METRICS["goal"]: np.where(s[:, 2] > 0, s[:, 0], np.nan)}
        with np.errstate(invalid="ignore", divide="ignore"):
            return {METRICS[self.name]: s[:, 1] / s[:, 2]}

    def episode_starts(self, seeds: int, seed: int = 0) -> np.ndarray:
        """(starts_per_seed * seeds, 6) initial states at rest. Goal reaching: uniform on the annulus of
        task.goal_start_distance about the goal (on the table, collect.margin from the rails), any heading.
        Tracking: the path's start, heading along it, jittered by task.start_jitter / heading_jitter_deg.
        Episode i draws from (seed, i) alone."""
        t, n = self.scene.task, self.starts_per_seed * seeds
        f, margin = self.scene.floor, self.scene.sphero.radius + self.scene.collect.margin
        positions, headings = np.zeros((n, 2)), np.zeros(n)
        for i, s in enumerate(world_seeds(seed, np.arange(n))):
            rng = np.random.default_rng(int(s))
            if self.name == "goal":
                while True:
                    r = math.sqrt(rng.uniform(t.goal_start_distance[0] ** 2, t.goal_start_distance[1] ** 2))
                    a = rng.uniform(-math.pi, math.pi)
                    p = np.array(t.goal) + r * np.array([math.cos(a), math.sin(a)])
                    if abs(p[0]) <= f.length / 2 - margin and abs(p[1]) <= f.width / 2 - margin:
                        break
                positions[i], headings[i] = p, rng.uniform(-math.pi, math.pi)
            else:
                a = t.path_phase
                start = np.array(t.path_centre) + t.path_radius * np.array([math.cos(a), math.sin(a)])
                if self.name == "circle":
                    along = a + math.pi / 2
                else:  # towards the triangle's second vertex
                    b = np.array(t.path_centre) + t.path_radius * np.array(
                        [math.cos(a + 2 * math.pi / 3), math.sin(a + 2 * math.pi / 3)]
                    )
                    along = math.atan2(*(b - start)[::-1])
                r, b = t.start_jitter * math.sqrt(rng.uniform()), rng.uniform(-math.pi, math.pi)
                positions[i] = start + r * np.array([math.cos(b), math.sin(b)])
                headings[i] = along + math.radians(t.heading_jitter_deg) * rng.uniform(-1.0, 1.0)
        return states(positions, headings)

    def describe(self) -> dict:
        t = self.scene.task
        if self.name == "goal":
            return {"duration_s": t.duration, "goal_m": list(t.goal)}
        return {
            "duration_s": t.duration,
            "path": {"centre_m": list(t.path_centre), "radius_m": t.path_radius, "speed_m_s": t.path_speed},
        }
