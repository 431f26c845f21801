"""The rolling robot's true dynamics as MPPI's model (kernels/sphero/oracle.py)."""

from __future__ import annotations

import warp as wp

from ...kernels.sphero import oracle


class OracleDynamics:
    """Rollouts copy each world's true pose and velocity from ``env`` and hold the relative friction
    under it (the x and z passed to ``MPPI.command`` are only checked to be finite)."""

    def __init__(self, env):
        self.env, self.device, self.nx, self.nu = env, env.device, env.x.shape[1], 2

    def rollout_costs(self, planner, x: wp.array, z: wp.array, reference: wp.array) -> None:
        env, (e, k) = self.env, planner.cost.shape
        wp.launch(
            oracle.oracle_rollout,
            dim=e * k,
            device=self.device,
            inputs=[
                env.params,
                *env.floor_inputs(),
                env.world_floor,
                *planner.planner_inputs(),
                env.pose,
                env.velocity,
                env.privileged,
                planner.nominal,
                planner.last_action,
                planner.noise,
                reference,
            ],
            outputs=[planner.cost.reshape((e * k,))],
        )
