"""The quadrotor's true simulator as MPPI's model (kernels/quadrotor/oracle.py)."""

from __future__ import annotations

from ...core.config import ConfigError
from ...kernels.quadrotor import oracle
from ...planning.mppi import KernelRollouts


def oracle_dynamics(env) -> KernelRollouts:
    """Rollouts copy each world's full physical state from ``env`` (the x and z passed to
    ``MPPI.command`` are only checked to be finite); the wind held, or along the horizon where the scene's
    ``winds.oracle_foresight`` is on."""
    if len(env.vehicles) != 1:
        raise ConfigError("--controller mppi-oracle: expected one vehicle for all worlds")
    return KernelRollouts(
        oracle.oracle_rollout,
        env.device,
        env.x.shape[1],
        4,
        [
            env.params,
            env.vehicle,
            env.dt,
            env.substeps,
            env.wind_kind,
            env.wind_param,
            lambda: env.wind_table,
            env.wind_draw,
            env.seed,
            int(env.scene.winds.oracle_foresight),
        ],
        [env.x, env.motor_speed, env.rate_integral, env.privileged, env.step_count],
    )
