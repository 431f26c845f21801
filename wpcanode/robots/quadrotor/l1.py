"""DATT's L1 adaptive wind estimate for E quadrotor worlds (kernels/quadrotor/l1.py): the model-free
DATT baseline observes it in place of the true wind."""

from __future__ import annotations

import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...kernels.quadrotor import l1 as lk

__all__ = ["L1WindEstimator"]


class L1WindEstimator:
    """``reset(mask)`` after the env's reset, ``update()`` after every env.step (the command the env
    applied, clamped, is its ``last_command``);
    ``d_hat`` (E, 3) wp.vec3 is the disturbance acceleration estimate (m/s^2), ``force()`` the
    wind force estimate (N, host copy). Launches only, no host sync, so it can be captured."""

    def __init__(self, env, gain: float = -0.01, alpha: float = 0.99):
        if not gain < 0.0 or not 0.0 <= alpha < 1.0:
            raise ConfigError(f"L1 estimator: gain {gain}, alpha {alpha}; expected gain < 0 and alpha in [0, 1)")
        self.env, self.gain, self.alpha = env, float(gain), float(alpha)
        e, dev = env.num_worlds, env.device
        self.v_hat = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.d_t = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.d_hat = wp.zeros(e, dtype=wp.vec3, device=dev)
        self._all = wp.ones(e, dtype=wp.int32, device=dev)
        self.mass = np.array([v.mass for v in env.vehicles], np.float32)[env._vehicle_index]  # (E,) kg

    def reset(self, mask: wp.array | None = None) -> None:
        wp.launch(
            lk.l1_reset,
            dim=self.env.num_worlds,
            inputs=[self._all if mask is None else mask, self.env.x],
            outputs=[self.v_hat, self.d_t, self.d_hat],
            device=self.env.device,
        )

    def update(self) -> None:
        env = self.env
        wp.launch(
            lk.l1_update,
            dim=env.num_worlds,
            inputs=[env.params, env.vehicle, self.gain, self.alpha, env.dt, env.x, env.last_command],
            outputs=[self.v_hat, self.d_t, self.d_hat],
            device=env.device,
        )

    def force(self) -> np.ndarray:
        """(E, 3) the estimated wind force, N: the disturbance acceleration times each world's mass."""
        return self.d_hat.numpy() * self.mass[:, None]
