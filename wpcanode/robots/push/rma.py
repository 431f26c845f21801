"""RMA (the paper's model-free baseline on pushing, its planar-pushing table) for the pushing robot:
``PushRMAMethod`` is what ``wpcanode train-policy --robot push --method rma`` trains with (the
generic VecEnv and RMA, wpcanode.rl), ``PushRMAController`` flies the exported policy in
``wpcanode eval --robot push --controller rma``.

- Observation (the policy group): the goal in the box's frame (the paper's RMA embeds the desired
  positions; here the one goal), the box's heading (cos, sin) and its distance to the goal.
- Privileged e: the weight's offset along the box (cm) the next push applies.
- History for phi: per push, the box's displacement in its frame before the push, its heading change
  and the push (u_len, u_angle, u_loc): the centre of mass shows as the turn a push causes; M = 8
  pushes with the template scaled down as for Ours (scenes/push/train/push.toml).
- Reward (the paper): r = -d + 5.0 delta_d + 2.0 exp(-50 d), d the box centre's distance to the goal
  (m) after the push, delta_d = d before - d after.
- Episodes start as the task's do, widened (3 cm, +-10 deg) so the policy sees its own spread."""

from __future__ import annotations

import math

import numpy as np
import torch
import warp as wp

from ...rl.controller import RMAPolicyController
from .env import states

__all__ = ["PushRMAController", "PushRMAMethod"]

START_RADIUS, START_HEADING_DEG = 0.03, 10.0


def heading_change(before: torch.Tensor, after: torch.Tensor) -> torch.Tensor:
    """(E,) the heading change (rad) between two (E, 2) [cos, sin] rows."""
    c0, s0 = before.unbind(-1)
    c1, s1 = after.unbind(-1)
    return torch.atan2(s1 * c0 - c1 * s0, c1 * c0 + s1 * s0)


def to_box_frame(cs: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """(E, 2) world vectors in the frame of boxes with headings (E, 2) [cos, sin]."""
    c, s = cs.unbind(-1)
    return torch.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], dim=1)


class PushRMAMethod:
    """RMA's observation, privileged e, history and the paper's reward over a pushing env (a
    wpcanode.rl.PolicyMethod) for the goal of ``scene.task``."""

    actor = {"class_name": "wpcanode.rl.rma:RMAActor", "groups": ["policy", "privileged"]}
    adaptation = {"history": 8, "channels": 32, "kernels": [3, 3, 2], "stride": 1, "hidden": [32], "steps": 40}

    def __init__(self, env, scene, seed: int = 0):
        self.env, self.scene = env, scene
        dev = wp.device_to_torch(env.device)
        e = env.num_worlds
        self.goal = torch.tensor(scene.task.goal, dtype=torch.float32, device=dev)
        self.rows = torch.zeros(e, self.adaptation["history"], 6, device=dev)
        self.x_prev = torch.zeros(e, 4, device=dev)
        self.d_prev = torch.zeros(e, device=dev)
        self.rng = np.random.default_rng(seed)

    def initial_states(self, mask: np.ndarray) -> np.ndarray:
        """(E, 4) start rows for the worlds a reset restarts: the task's start, widened."""
        t, n = self.scene.task, mask.size
        r = START_RADIUS * np.sqrt(self.rng.uniform(size=n))
        a = self.rng.uniform(-math.pi, math.pi, n)
        positions = np.asarray(t.start[:2]) + r[:, None] * np.stack([np.cos(a), np.sin(a)], 1)
        headings = np.radians(t.start[2] + START_HEADING_DEG * self.rng.uniform(-1.0, 1.0, n))
        return states(positions, headings)

    def _distance(self, x: torch.Tensor) -> torch.Tensor:
        return (self.goal - x[:, :2]).norm(dim=1)

    def reset(self, mask: np.ndarray) -> None:
        m = torch.as_tensor(mask, device=self.rows.device)
        x = wp.to_torch(self.env.x)
        self.rows[m] = 0.0
        self.x_prev[m] = x[m]
        self.d_prev[m] = self._distance(x)[m]

    def after_step(self) -> None:
        x = wp.to_torch(self.env.x)
        u = wp.to_torch(self.env.last_command).view(-1, 3)
        dp = to_box_frame(self.x_prev[:, 2:4], x[:, :2] - self.x_prev[:, :2])
        row = torch.cat([dp, heading_change(self.x_prev[:, 2:4], x[:, 2:4])[:, None], u], dim=1)
        self.rows = torch.cat([self.rows[:, 1:], row[:, None]], dim=1)
        self.x_prev.copy_(x)

    def history(self) -> torch.Tensor:
        """(E, M, 6) rows [displacement in the box frame (2), heading change, u (3)], oldest first."""
        return self.rows

    def observations(self) -> dict[str, torch.Tensor]:
        x = wp.to_torch(self.env.x)
        to_goal = self.goal - x[:, :2]
        policy = torch.cat([to_box_frame(x[:, 2:4], to_goal), x[:, 2:4], to_goal.norm(dim=1, keepdim=True)], 1)
        return {"policy": policy, "privileged": 100.0 * wp.to_torch(self.env.privileged)}

    def reward(self) -> torch.Tensor:
        d = self._distance(wp.to_torch(self.env.x))
        r = -d + 5.0 * (self.d_prev - d) + 2.0 * torch.exp(-50.0 * d)
        self.d_prev = d
        return r

    def termination_penalty(self, remaining_steps: torch.Tensor) -> torch.Tensor:
        """A box off the table or tipped over costs a 2 m distance for the rest of the episode."""
        return -2.0 * remaining_steps.float()


class PushRMAController(RMAPolicyController):
    """An exported RMA policy pushing the box (``--robot push --controller rma --model DIR``)."""

    def make_method(self, env, task):
        return PushRMAMethod(env, task.scene)
