"""The rolling robot's true dynamics as MPPI's model (kernels/sphero/oracle.py)."""

from __future__ import annotations

from ...kernels.sphero import oracle
from ...planning.mppi import KernelRollouts


def oracle_dynamics(env) -> KernelRollouts:
    """Rollouts copy each world's true pose and velocity from ``env`` and hold the relative friction
    under it (the x and z passed to ``MPPI.command`` are only checked to be finite)."""
    return KernelRollouts(
        oracle.oracle_rollout,
        env.device,
        env.x.shape[1],
        2,
        [env.params, *env.floor_inputs(), env.world_floor],
        [env.pose, env.velocity, env.privileged],
    )
