"""The quadrotor's true simulator as MPPI's model (kernels/quadrotor/oracle.py)."""

from __future__ import annotations

import warp as wp

from ...core.config import ConfigError
from ...kernels.quadrotor import oracle


class OracleDynamics:
    """Rollouts copy each world's full physical state from ``env`` (the x and z passed to
    ``MPPI.command`` are only checked to be finite)."""

    def __init__(self, env):
        if len(env.vehicles) != 1:
            raise ConfigError("--controller mppi-oracle: expected one vehicle for all worlds")
        self.env, self.device, self.nx, self.nu = env, env.device, env.x.shape[1], 4

    def rollout_costs(self, planner, x: wp.array, z: wp.array, reference: wp.array) -> None:
        env, (e, k) = self.env, planner.cost.shape
        wp.launch(
            oracle.oracle_rollout,
            dim=e * k,
            device=self.device,
            inputs=[
                env.params,
                env.vehicle,
                env.dt,
                env.substeps,
                *planner.planner_inputs(),
                env.x,
                env.motor_speed,
                env.rate_integral,
                env.privileged,
                planner.nominal,
                planner.last_action,
                planner.noise,
                reference,
            ],
            outputs=[planner.cost.reshape((e * k,))],
        )
