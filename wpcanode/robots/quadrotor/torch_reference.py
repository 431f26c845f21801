"""A plain torch implementation of one quadrotor control step, batched over worlds.

The same physics as kernels/quadrotor.py (PI rate loop, mixer, motor lag, rigid body), written
from the equations with torch tensor operations: the tests hold the Warp kernel to it and the
simulation benchmark uses it as the baseline on the same device.
"""

from __future__ import annotations

import numpy as np
import torch

from .scene import VehicleConfig


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product of (..., 4) quaternions in (x, y, z, w) order."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        dim=-1,
    )


def quat_rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    u, s = q[..., :3], q[..., 3:]
    return (
        2.0 * (u * v).sum(-1, keepdim=True) * u
        + (s * s - (u * u).sum(-1, keepdim=True)) * v
        + 2.0 * s * torch.cross(u, v, dim=-1)
    )


class TorchQuadrotor:
    """Batched control step for one vehicle: tensors (E, ...) on ``device``."""

    def __init__(self, vehicle: VehicleConfig, dt: float, substeps: int, device="cpu", dtype=torch.float32):
        kw = {"device": device, "dtype": dtype}
        a = vehicle.actuation_matrix()
        self.actuation = torch.tensor(a, **kw)
        self.mixer = torch.tensor(np.linalg.inv(a), **kw)
        self.inertia = torch.tensor(vehicle.inertia, **kw)
        self.kp = torch.tensor(vehicle.rate_kp, **kw)
        self.ki = torch.tensor(vehicle.rate_ki, **kw)
        self.integral_limit = torch.tensor(vehicle.rate_integral_limit, **kw)
        self.low = torch.tensor(vehicle.action_low, **kw)
        self.high = torch.tensor(vehicle.action_high, **kw)
        self.gravity = torch.tensor([0.0, 0.0, -vehicle.gravity], **kw)
        self.v = vehicle
        self.dt = dt
        self.substeps = substeps
        k = vehicle.thrust_coefficient
        self.f_min, self.f_max = k * vehicle.motor_speed_min**2, k * vehicle.motor_speed_max**2

    def step(self, x, body_rate, motor_speed, integral, command, wind):
        """One control step. x (E, 10), body_rate (E, 3), motor_speed (E, 4), integral (E, 3),
        command (E, 4), wind (E, 3) N world frame. Returns the new (x, body_rate, motor_speed, integral)."""
        v, h, J = self.v, self.dt / self.substeps, self.inertia
        cmd = torch.minimum(torch.maximum(command, self.low), self.high)
        p, vel, q, w = x[:, :3], x[:, 3:6], x[:, 6:10], body_rate
        speed = motor_speed
        decay = float(np.exp(-h / v.motor_time_constant))
        saturated = torch.zeros(x.shape[0], 1, dtype=torch.bool, device=x.device)
        for _ in range(self.substeps):
            # PI body-rate controller with conditional integration and a clamp (anti-windup).
            err = cmd[:, 1:] - w
            integral = torch.where(
                saturated,
                integral,
                torch.minimum(torch.maximum(integral + err * h, -self.integral_limit), self.integral_limit),
            )
            torque_cmd = J * (self.kp * err + self.ki * integral) + torch.cross(w, J * w, dim=-1)
            # Mixer and saturation.
            f = torch.cat([cmd[:, :1], torque_cmd], dim=1) @ self.mixer.T
            saturated = ((f < self.f_min) | (f > self.f_max)).any(dim=1, keepdim=True)
            speed_cmd = torch.sqrt(f.clamp(self.f_min, self.f_max) / v.thrust_coefficient)
            speed = speed_cmd + (speed - speed_cmd) * decay
            wrench = (v.thrust_coefficient * speed * speed) @ self.actuation.T
            # Rigid body.
            w_dot = (wrench[:, 1:] - torch.cross(w, J * w, dim=-1)) / J
            w1 = w + w_dot * h
            w_mean = 0.5 * (w + w1)
            angle = w_mean.norm(dim=1, keepdim=True) * h
            axis = w_mean / w_mean.norm(dim=1, keepdim=True).clamp_min(1e-30)
            dq = torch.cat([axis * torch.sin(0.5 * angle), torch.cos(0.5 * angle)], dim=1)
            q1 = quat_mul(q, dq)
            q1 = q1 / q1.norm(dim=1, keepdim=True)
            thrust_body = torch.zeros_like(p)
            thrust_body[:, 2] = wrench[:, 0]
            force = 0.5 * (quat_rotate(q, thrust_body) + quat_rotate(q1, thrust_body)) + wind
            a = force / v.mass + self.gravity
            p = p + vel * h + 0.5 * a * h * h
            vel = vel + a * h
            q, w = q1, w1
        return torch.cat([p, vel, q], dim=1), w, speed, integral
