"""A plain torch implementation of the rolling robot's control step (no camera), batched over worlds:
the same physics as kernels/sphero/world.py written from its equations, the tests' reference and the
simulation benchmark's baseline."""

from __future__ import annotations

import torch

from .floors import Floor
from .scene import SpheroScene


class TorchSphero:
    """E robots on one floor: step(p (E, 2), v (E, 2), heading (E,), command (E, 2)) -> (p, v, heading)."""

    def __init__(self, scene: SpheroScene, floor: Floor, device="cpu", dtype=torch.float32):
        r, f, s = scene.sphero, scene.floor, scene.simulation
        self.r, self.s = r, s
        self.mu_g = f.mu * 9.81
        self.hx, self.hy, self.restitution = f.length / 2 - r.radius, f.width / 2 - r.radius, f.restitution
        self.base = floor.base
        self.patches = torch.tensor([list(p) for p in floor.patches], device=device, dtype=dtype).reshape(-1, 5)
        low, high = scene.action_bounds()
        self.low, self.high = (
            torch.tensor(low, device=device, dtype=dtype),
            torch.tensor(high, device=device, dtype=dtype),
        )

    def friction(self, p: torch.Tensor) -> torch.Tensor:
        mu = torch.full(p.shape[:1], self.base, device=p.device, dtype=p.dtype)
        for x0, y0, x1, y1, m in self.patches:
            inside = (p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)
            mu = torch.where(inside, m, mu)
        return mu

    def step(self, p, v, heading, command):
        r, s = self.r, self.s
        cmd = torch.minimum(torch.maximum(command, self.low), self.high)
        target = heading + cmd[:, 1]
        h = s.frame_dt / s.substeps
        for _ in range(s.frames * s.substeps):
            grip = self.friction(p) * self.mu_g
            err = torch.atan2(torch.sin(target - heading), torch.cos(target - heading))
            turn_max = torch.minimum(torch.full_like(grip, r.turn_rate_max), r.turn_per_grip * grip)
            heading = heading + torch.maximum(torch.minimum(r.heading_gain * err, turn_max), -turn_max) * h
            direction = torch.stack([torch.cos(heading), torch.sin(heading)], dim=1)
            a = r.speed_gain * (cmd[:, :1] * direction - v)
            limit = torch.minimum(torch.full_like(grip, r.accel_max), grip)
            n = a.norm(dim=1)
            a = torch.where((n > 1e-9)[:, None], a * (limit * torch.tanh(n / limit) / n.clamp_min(1e-30))[:, None], a)
            v = v + (a - r.drag * v) * h
            p = p + v * h
            over = p.abs() > torch.tensor([self.hx, self.hy], device=p.device, dtype=p.dtype)
            p = torch.stack([p[:, 0].clamp(-self.hx, self.hx), p[:, 1].clamp(-self.hy, self.hy)], dim=1)
            v = torch.where(over, -self.restitution * v, v)
            heading = torch.atan2(torch.sin(heading), torch.cos(heading))
        return p, v, heading
