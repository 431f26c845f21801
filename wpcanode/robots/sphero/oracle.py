"""The rolling robot's true dynamics as MPPI's model (kernels/sphero/oracle.py)."""

from __future__ import annotations

from ...kernels.sphero import oracle as oracle_kernels
from ...planning.mppi import KernelRollouts


def oracle_dynamics(env) -> KernelRollouts:
    """Rollouts copy each world's true pose and velocity from ``env`` and hold the relative friction
    under it (the x and z passed to ``MPPI.command`` are only checked to be finite)."""

    def model() -> oracle_kernels.OracleModel:  # at every launch: the floor's arrays as the env has them now
        m = oracle_kernels.OracleModel()
        m.prm = env.params
        m.floor_base, m.floor_patch, m.floor_patches = env.floor_inputs()
        m.world_floor = env.world_floor
        return m

    worlds = oracle_kernels.OracleWorlds()
    worlds.pose, worlds.velocity, worlds.privileged = env.pose, env.velocity, env.privileged
    return KernelRollouts(oracle_kernels.oracle_rollout, env.device, env.x.shape[1], 2, model, worlds)
