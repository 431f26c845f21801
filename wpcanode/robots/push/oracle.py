"""The pushing robot's true dynamics as MPPI's model: E K mujoco-warp worlds (kernels/push/oracle.py)
that replay world e's next H pushes (each held for the planner's stride) for each of the K samples. Exact, and as
costly as K H pushes per control step: a GPU's work (on the CPU device a step at K = 16, H = 2 takes seconds)."""

from __future__ import annotations

import warp as wp

from ...core.config import ConfigError
from ...kernels.push import oracle as oracle_kernels


class PushOracle:
    """MPPI dynamics (``rollout_costs``) through a second PushEnv of E K worlds, made on first use."""

    capturable = True

    def __init__(self, env):
        self.env, self.device = env, env.device
        self.nx, self.nu = env.x.shape[1], 3
        self.sim = None

    def rollout_costs(self, planner, x: wp.array, z: wp.array, reference: wp.array) -> None:
        from .env import PushEnv

        env = self.env
        e, k = planner.cost.shape
        horizon = planner.nominal.shape[1]
        if self.sim is None or self.sim.num_worlds != e * k:
            self.sim = PushEnv(env.scene, e * k, "centred", device=self.device, max_steps=2**30)
            self.sim.reset(0)
        sim, n, cost = self.sim, e * k, planner.cost.reshape((e * k,))
        m, d = sim.model, sim.data
        wp.launch(
            oracle_kernels.clone_worlds,
            dim=n,
            device=self.device,
            inputs=[sim.params, k, env.data.qpos, env.privileged, env.weight_across],
            outputs=[
                d.qpos,
                d.qvel,
                sim.weight_start,
                sim.weight_now,
                sim.weight_across,
                sim.step_count,
                sim.status,
                cost,
                m.body_ipos,
                m.body_inertia,
                m.body_iquat,
                m.body_invweight0,
            ],
        )
        u_low, u_high, u_ref, weights, obstacles, ramp, _ = planner.planner_inputs()
        if ramp:
            raise ConfigError("mppi.plan_hold = linear: the pushing oracle holds each push; expected zero")
        for h in range(horizon):
            wp.launch(
                oracle_kernels.sample_actions,
                dim=n,
                device=self.device,
                inputs=[k, h, u_low, u_high, planner.nominal, planner.noise],
                outputs=[sim.action],
            )
            for _ in range(int(round(planner.stride))):  # the action held for the planner's step (mppi.plan_dt)
                sim.step(sim.action)
            wp.launch(
                oracle_kernels.add_costs,
                dim=n,
                device=self.device,
                inputs=[
                    k,
                    h,
                    horizon,
                    u_low,
                    u_high,
                    u_ref,
                    weights,
                    obstacles,
                    sim.pose,
                    sim.action,
                    planner.nominal,
                    planner.noise,
                    planner.last_action,
                    reference,
                ],
                outputs=[cost],
            )
