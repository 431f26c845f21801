"""The quadrotor's reference controller: the classical cascaded PID (kernels/quadrotor/cascaded_pid.py)."""

from __future__ import annotations

import math

import warp as wp

from ...core.controller import Controller
from ...kernels.quadrotor import cascaded_pid as pid_kernels


class CascadedPID(Controller):
    """The cascaded position -> attitude -> body-rate controller with the scene's [pid] gains; emits
    the world's [T, wx, wy, wz] command for E worlds on the device."""

    name = "pid"
    capturable = True

    def __init__(self, env, task, checkpoint: str | None = None):
        self.env, self.task = env, task
        g = env.scene.pid
        self.gains = pid_kernels.CascadedPIDGains()
        self.gains.position_kp = wp.vec3(*g.position_kp)
        self.gains.velocity_kp = wp.vec3(*g.velocity_kp)
        self.gains.velocity_ki = wp.vec3(*g.velocity_ki)
        self.gains.velocity_integral_limit = wp.vec3(*g.velocity_integral_limit)
        self.gains.speed_max = g.speed_max
        self.gains.attitude_kp = wp.vec3(*g.attitude_kp)
        self.gains.tilt_max = math.radians(g.tilt_max_deg)
        self.gains.yaw = 0.0
        self.gains.mass_scale = 1.0
        self.integral = wp.zeros(env.num_worlds, dtype=wp.vec3, device=env.device)
        self.command = wp.zeros((env.num_worlds, 4), dtype=float, device=env.device)

    def reset(self) -> None:
        self.integral.zero_()

    def __call__(self) -> wp.array:
        """Command (E, 4) for the env's current state and the task's current reference (E, 12) =
        [p, v, a, jerk], which the caller writes (Task.write_reference) before each call."""
        env, reference = self.env, self.task.reference
        wp.launch(
            pid_kernels.cascaded_pid_command,
            dim=env.num_worlds,
            inputs=[env.params, env.vehicle, self.gains, env.dt, env.x, reference, env.status],
            outputs=[self.integral, self.command],
            device=env.device,
        )
        return self.command
