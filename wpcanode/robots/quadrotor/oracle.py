"""The quadrotor's true simulator as MPPI's model (kernels/quadrotor/oracle.py)."""

from __future__ import annotations

from ...core.config import ConfigError
from ...kernels.quadrotor import oracle as oracle_kernels
from ...planning.mppi import KernelRollouts


def oracle_dynamics(env) -> KernelRollouts:
    """Rollouts copy each world's full physical state from ``env`` (the x and z passed to
    ``MPPI.command`` are only checked to be finite); the wind held, or along the horizon where the scene's
    ``winds.oracle_foresight`` is on."""
    if len(env.vehicles) != 1:
        raise ConfigError("--controller mppi-oracle: expected one vehicle for all worlds")

    def model() -> oracle_kernels.OracleModel:  # at every launch: the wind table as the env has it now
        m = oracle_kernels.OracleModel()
        m.params, m.vehicle, m.dt, m.substeps = env.params, env.vehicle, env.dt, env.substeps
        m.wind_kind, m.wind_param, m.wind_table, m.wind_draw = (
            env.wind_kind,
            env.wind_param,
            env.wind_table,
            env.wind_draw,
        )
        m.seed, m.foresight = env.seed, int(env.scene.winds.oracle_foresight)
        return m

    worlds = oracle_kernels.OracleWorlds()
    worlds.x, worlds.motor_speed, worlds.rate_integral = env.x, env.motor_speed, env.rate_integral
    worlds.privileged, worlds.step_count = env.privileged, env.step_count
    return KernelRollouts(oracle_kernels.oracle_rollout, env.device, env.x.shape[1], 4, model, worlds)
