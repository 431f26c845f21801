"""Controllers that emit the world's [T, wx, wy, wz] command for E worlds on the device."""

from __future__ import annotations

import math

import warp as wp

from .config import ConfigError
from .kernels import cascaded_pid as pk
from .quadrotor import QuadrotorEnv
from .tasks import Task


class OracleMPPI:
    """MPPI planning through the true simulator (wpcanode.mppi.OracleDynamics) with the scene's [mppi]
    settings and the task's reference over the horizon."""

    name = "mppi-oracle"

    def __init__(self, env: QuadrotorEnv, task: Task):
        from .mppi import MPPI, MPPIConfig, OracleDynamics

        c, v = env.scene.mppi, env.scene.vehicle
        if len(env.vehicles) != 1:
            raise ConfigError("--controller mppi-oracle: expected one vehicle for all worlds")
        cfg = MPPIConfig(num_samples=c.num_samples, horizon=c.horizon, lambda_=c.lambda_,
                         noise_sigma=(c.thrust_sigma_ratio * v.hover_thrust, *c.rate_sigma), noise_correlation=c.noise_correlation,
                         w_position=c.w_position, w_attitude=c.w_attitude, w_velocity=c.w_velocity, w_action=c.w_action,
                         w_action_rate=c.w_action_rate, seed=c.seed)
        self.env, self.task = env, task
        self.planner = MPPI(OracleDynamics(env), cfg, env.num_worlds, v.action_low, v.action_high, [v.hover_thrust, 0.0, 0.0, 0.0])
        self.reference = wp.zeros((env.num_worlds, c.horizon, 10), dtype=float, device=env.device)

    def reset(self) -> None:
        pass

    def __call__(self) -> wp.array:
        self.task.write_horizon_reference(self.env.step_count, self.reference)
        return self.planner.command(self.env.x, self.env.x, self.reference)


class CascadedPID:
    """The classical cascaded position -> attitude -> body-rate controller (kernels/cascaded_pid.py),
    with the scene's [pid] gains."""

    name = "pid"

    def __init__(self, env: QuadrotorEnv, task: Task):
        self.env, self.task = env, task
        g = env.scene.pid
        self.gains = pk.CascadedPIDGains()
        self.gains.position_kp = wp.vec3(*g.position_kp)
        self.gains.velocity_kp = wp.vec3(*g.velocity_kp)
        self.gains.velocity_ki = wp.vec3(*g.velocity_ki)
        self.gains.velocity_integral_limit = wp.vec3(*g.velocity_integral_limit)
        self.gains.speed_max = g.speed_max
        self.gains.attitude_kp = wp.vec3(*g.attitude_kp)
        self.gains.tilt_max = math.radians(g.tilt_max_deg)
        self.gains.yaw = 0.0
        self.integral = wp.zeros(env.num_worlds, dtype=wp.vec3, device=env.device)
        self.command = wp.zeros((env.num_worlds, 4), dtype=float, device=env.device)

    def reset(self) -> None:
        self.integral.zero_()

    def __call__(self) -> wp.array:
        """Command (E, 4) for the env's current state and the task's current reference (E, 12) =
        [p, v, a, jerk], which the caller writes (Task.write_reference) before each call."""
        env, reference = self.env, self.task.reference
        wp.launch(
            pk.cascaded_pid_command,
            dim=env.num_worlds,
            inputs=[env.params, env.vehicle, self.gains, env.dt, env.x, reference, env.status],
            outputs=[self.integral, self.command],
            device=env.device,
        )
        return self.command
