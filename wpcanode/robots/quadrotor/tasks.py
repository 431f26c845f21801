"""The paper's quadrotor tasks: goal reaching + hovering and circle tracking from the 8 vertices of
a box, with the reference generated and the tracking error accumulated on the device."""

from __future__ import annotations

import itertools

import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...kernels.quadrotor import tasks as task_kernels
from .env import rest_states
from .scene import QuadrotorScene

TASKS = {"goal": int(task_kernels.TASK_GOAL), "circle": int(task_kernels.TASK_CIRCLE)}


def task_kind(name: str) -> int:
    if name not in TASKS:
        raise ConfigError(f"--task {name!r}: unknown task; expected one of {', '.join(TASKS)}")
    return TASKS[name]


def vertex_starts(scene: QuadrotorScene) -> np.ndarray:
    """(8, 3) start positions: the vertices of the box of half-size box_half_size about the centre."""
    h = scene.task.box_half_size
    c = np.array(scene.task.centre)
    return np.array([c + h * np.array(s) for s in itertools.product((-1.0, 1.0), repeat=3)])


class Task:
    """Reference and tracking-error accumulator of one task for E worlds (a wpcanode.robot.Task):
    episodes start at rest at the 8 vertices of the box (per seed), and the headline metric is the
    RMSE of the position error over the final window ("rmse"; "rmse_whole": the whole episode); an
    episode whose final-window RMSE is above task.failure_rmse (the paper's 0.2 m) failed. With the
    scene's obstacles (spheres, test time only) the planners' barrier sees them inflated by the
    vehicle's radius, and "obstacle_clearance" (m, the smallest over the episode) below 0 is a
    collision, which fails the episode too."""

    starts_per_seed = 8

    def __init__(self, scene: QuadrotorScene, name: str, num_worlds: int, device):
        self.name = name
        self.kind = task_kind(name)
        self.scene = scene
        self.num_worlds = num_worlds
        self.device = wp.get_device(device)
        t = scene.task
        self.param = wp.array(self._param_rows(t.centre), dtype=float, device=self.device)
        self.reference = wp.zeros((num_worlds, task_kernels.REFERENCE_WIDTH), dtype=float, device=self.device)
        self.error_sums = wp.zeros((num_worlds, 4), dtype=float, device=self.device)
        self.final_window_start = scene.episode_steps - scene.final_window_steps
        self.failure_limits = [("rmse", ">", t.failure_rmse)]
        self.obstacles = None  # the planners' barrier: (O, 4) spheres inflated by the vehicle's radius
        if t.obstacles:
            spheres = np.array(t.obstacles, np.float32)
            self.obstacles = spheres + np.array([0, 0, 0, t.vehicle_radius], np.float32)
            self._spheres = wp.array(spheres, dtype=float, device=self.device)
            self.clearance = wp.zeros(num_worlds, dtype=float, device=self.device)
            self.failure_limits.append(("obstacle_clearance", "<", 0.0))

    def reset(self) -> None:
        self.error_sums.zero_()
        if self.obstacles is not None:
            self.clearance.fill_(1e9)

    def _param_rows(self, centre) -> np.ndarray:
        """(E, 6) task parameters [centre, circle radius, period, phase]; centre (3,) or (E, 3)."""
        t = self.scene.task
        rows = np.tile(
            np.array([0.0, 0.0, 0.0, t.circle_radius, t.circle_period, t.circle_phase], np.float32),
            (self.num_worlds, 1),
        )
        rows[:, :3] = centre
        return rows

    def set_centre(self, centre) -> None:
        """Move every world's goal / circle centre to ``centre`` (3,) or (E, 3), m."""
        self.param.assign(self._param_rows(centre))

    def write_reference(self, step_count: wp.array) -> None:
        """reference (E, 12) = [p, v, a, jerk] at each world's current time."""
        wp.launch(
            task_kernels.write_reference,
            dim=self.num_worlds,
            inputs=[self.kind, self.param, self.scene.simulation.dt, step_count],
            outputs=[self.reference],
            device=self.device,
        )

    def write_horizon_reference(self, step_count: wp.array, out: wp.array, stride: float = 1.0) -> None:
        """out (E, H, 10) = [p, v, q] of the reference at the planner's H predicted states, ``stride`` control steps
        apart."""
        wp.launch(
            task_kernels.write_horizon_reference,
            dim=out.shape[:2],
            inputs=[self.kind, self.param, self.scene.simulation.dt, float(stride), step_count],
            outputs=[out],
            device=self.device,
        )

    def accumulate(self, env) -> None:
        """After every control step: the squared position error of every live world."""
        wp.launch(
            task_kernels.accumulate_tracking_error,
            dim=self.num_worlds,
            inputs=[self.kind, self.param, self.scene.simulation.dt, self.final_window_start, env.x, env.step_count],
            outputs=[self.error_sums],
            device=self.device,
        )
        if self.obstacles is not None:
            wp.launch(
                task_kernels.accumulate_clearance,
                dim=self.num_worlds,
                inputs=[self._spheres, self.scene.task.vehicle_radius, env.x],
                outputs=[self.clearance],
                device=self.device,
            )

    def rmse(self) -> tuple[np.ndarray, np.ndarray]:
        """(final-window RMSE, whole-episode RMSE) per world in m (host copy)."""
        s = self.error_sums.numpy().astype(np.float64)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.sqrt(s[:, 2] / s[:, 3]), np.sqrt(s[:, 0] / s[:, 1])

    def metrics(self) -> dict[str, np.ndarray]:
        final, whole = self.rmse()
        out = {"rmse": final, "rmse_whole": whole}
        if self.obstacles is not None:
            out["obstacle_clearance"] = self.clearance.numpy().astype(np.float64)
        return out

    def episode_starts(self, seeds: int, seed: int = 0) -> np.ndarray:
        """(8 * seeds, 13) initial states: at rest at every vertex, repeated for each seed."""
        return rest_states(8 * seeds, np.tile(vertex_starts(self.scene), (seeds, 1)))

    def describe(self) -> dict:
        t = self.scene.task
        return {
            "duration_s": t.duration,
            "final_window_s": t.final_window,
            "starts_m": vertex_starts(self.scene).tolist(),
            "obstacles_m": [list(o) for o in t.obstacles],
        }
