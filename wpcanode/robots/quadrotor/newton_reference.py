"""An independent reference for the quadrotor kernel: the same vehicles as Newton free rigid bodies,
driven by the motor speeds of a QuadrotorEnv and stepped in lockstep with it.

Newton integrates the rigid body (semi-implicit Euler, its own quaternion update, no damping);
the per-motor forces are applied as a body wrench in the world frame (kernels/newton_wrench.py).
Use it with a scene whose control step is one physics substep (``simulation.substeps = 1``), so that
the motor speeds the env reports after a step are the ones it applied during that step.
"""

from __future__ import annotations

import newton
import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...kernels.quadrotor import newton_wrench as wrench_kernels
from .env import QuadrotorEnv


class NewtonQuadrotor:
    def __init__(self, env: QuadrotorEnv, substeps: int = 1):
        if env.substeps != 1:
            raise ConfigError(
                f"simulation.substeps = {env.substeps}: the Newton lockstep expects 1 (one physics step per control "
                "step)"
            )
        self.env = env
        self.substeps = substeps
        gravities = {v.gravity for v in env.vehicles}
        if len(gravities) != 1:
            raise ConfigError("vehicles: the Newton reference expects one gravity for all vehicles")
        builder = newton.ModelBuilder(gravity=(0.0, 0.0, -gravities.pop()))
        index = env._vehicle_index
        for i in range(env.num_worlds):
            v = env.vehicles[index[i]]
            builder.add_body(
                mass=v.mass, inertia=wp.mat33(np.diag(v.inertia)), label=f"quadrotor_{i}", lock_inertia=True
            )
        dev = env.device
        self.model = builder.finalize(device=dev)
        self.solver = newton.solvers.SolverSemiImplicit(self.model, angular_damping=0.0)
        self.state_in = self.model.state()
        self.state_out = self.model.state()
        self.control = self.model.control()
        self.motor_position = wp.array(
            np.stack([v.motor_positions() for v in env.vehicles]).astype(np.float32), dtype=wp.vec3, device=dev
        )
        self.motor_drag = wp.array(
            np.stack([v.yaw_signs() * v.torque_to_thrust for v in env.vehicles]).astype(np.float32),
            dtype=float,
            device=dev,
        )
        self.thrust_coefficient = wp.array([v.thrust_coefficient for v in env.vehicles], dtype=float, device=dev)

    def sync_from_env(self) -> None:
        """Copy the env's [p, v, q] and body rates into Newton's state (world-frame angular velocity)."""
        x = self.env.x.numpy()
        w_body = x[:, 10:13]
        q = x[:, 6:10]
        self.state_in.body_q.assign(np.concatenate([x[:, :3], q], axis=1))
        w_world = np.stack([_rotate(qi, wi) for qi, wi in zip(q, w_body)])
        self.state_in.body_qd.assign(np.concatenate([x[:, 3:6], w_world], axis=1))

    def step(self, wind_force: wp.array) -> None:
        """Advance by one env control step under the env's current motor speeds and ``wind_force`` (E, 3)."""
        h = self.env.dt / self.substeps
        for _ in range(self.substeps):
            wp.launch(
                wrench_kernels.motor_body_wrench,
                dim=self.env.num_worlds,
                inputs=[
                    self.motor_position,
                    self.motor_drag,
                    self.thrust_coefficient,
                    self.env.vehicle,
                    self.env.motor_speed,
                    wind_force,
                    self.state_in.body_q,
                ],
                outputs=[self.state_in.body_f],
                device=self.env.device,
            )
            self.solver.step(self.state_in, self.state_out, self.control, None, h)
            self.state_in, self.state_out = self.state_out, self.state_in

    def model_state(self) -> np.ndarray:
        """(E, 10) [p, v, q xyzw] as the engine lays it out."""
        q = self.state_in.body_q.numpy()
        qd = self.state_in.body_qd.numpy()
        return np.concatenate([q[:, :3], qd[:, :3], q[:, 3:7]], axis=1)

    def body_rates(self) -> np.ndarray:
        """(E, 3) body-frame angular velocity."""
        q = self.state_in.body_q.numpy()[:, 3:7]
        w = self.state_in.body_qd.numpy()[:, 3:6]
        return np.stack([_rotate(_conj(qi), wi) for qi, wi in zip(q, w)])


def _conj(q: np.ndarray) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate v by the unit quaternion q = (x, y, z, w)."""
    u, s = q[:3], q[3]
    return 2.0 * np.dot(u, v) * u + (s * s - np.dot(u, u)) * v + 2.0 * s * np.cross(u, v)
