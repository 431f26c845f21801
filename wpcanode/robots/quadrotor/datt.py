"""DATT (Huang et al. 2023; the paper's model-free baseline, shared/REFERENCE.md sec. 3) for the
quadrotor: a PPO policy (rsl-rl) on thrust and body rates that observes, in the body frame, the
position error to the reference now and at 10 future points 0.06 s apart, the velocity, the
attitude quaternion and the L1 adaptive wind estimate (kernels/quadrotor/l1.py); reward
-(|p - p_ref| + 0.5 |yaw error| + 0.1 min(|v|, 1)) per step. The critic also sees the true wind
(the privileged group). Training tasks: goal reaching and circle tracking, one per world drawn at
every reset, from the scene's random initial states; at test time the task evaluated.

``DATTMethod`` is what ``wpcanode train-policy --method datt`` trains with (the generic VecEnv,
wpcanode.rl.vec_env); ``DATTController`` flies an exported policy (wpcanode.rl.controller) in
``wpcanode eval --controller datt``, with the same observation code as training.

RMA (wpcanode.rl.rma) on the same tasks: ``RMAMethod`` observes what DATT does without the wind
estimate (its extrinsics z take that place: mu(wind) in phase 1, phi(history) after), with the
privileged wind as e and a history of (velocity, quaternion, body rates, command) rows for phi;
``RMAController`` (``--controller rma``) flies on z~ = phi(history)."""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from ...rl.controller import PolicyController, RMAPolicyController, adaptation_cfg
from .l1 import L1WindEstimator

__all__ = ["DATTController", "DATTMethod", "RMAController", "RMAMethod"]

FUTURE, SPACING = 10, 3  # future reference points, control steps apart (0.06 s at 50 Hz)


def rotate_to_body(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """v (E, ..., 3) world-frame vectors in the body frame of unit quaternions q (E, 4) xyzw."""
    u = -q[:, :3]  # the conjugate rotates world -> body
    w = q[:, 3:4]
    while u.dim() < v.dim():
        u, w = u[:, None], w[:, None]
    return v + 2.0 * torch.cross(u, torch.cross(u, v, dim=-1) + w * v, dim=-1)


def yaw(q: torch.Tensor) -> torch.Tensor:
    x, y, z, w = q.unbind(-1)
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class DATTMethod:
    """DATT's observation and reward over a quadrotor env and its tasks (a wpcanode.rl.PolicyMethod):
    ``tasks`` a list of Task objects over all E worlds, each world following the one ``choice`` (E,)
    says, redrawn at every reset when ``redraw``."""

    policy_width = 3 + 3 + 4 + 3 + 3 * FUTURE
    wind_estimate = True  # the L1 estimate in the observation

    def __init__(self, env, tasks: list, redraw: bool = True, seed: int = 0):
        self.env, self.tasks, self.redraw = env, tasks, redraw
        self.l1 = L1WindEstimator(env)  # (RMA: its mass only)
        dev = wp.device_to_torch(env.device)
        e = env.num_worlds
        self.choice = torch.zeros(e, dtype=torch.long, device=dev)
        self.horizon = [wp.zeros((e, FUTURE * SPACING, 10), dtype=float, device=env.device) for _ in tasks]
        self.rng = np.random.default_rng(seed)
        self.mass = torch.tensor(self.l1.mass, dtype=torch.float32, device=dev)

    def reset(self, mask: np.ndarray) -> None:
        if self.wind_estimate:
            self.l1.reset(wp.array(mask.astype(np.int32), dtype=wp.int32, device=self.env.device))
        if self.redraw and len(self.tasks) > 1:
            m = torch.as_tensor(mask, device=self.choice.device)
            draw = torch.as_tensor(self.rng.integers(0, len(self.tasks), mask.size), device=self.choice.device)
            self.choice = torch.where(m, draw, self.choice)

    def after_step(self) -> None:
        if self.wind_estimate:
            self.l1.update()

    def _references(self, future: bool = True) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The chosen task's reference position now (E, 3) and, with ``future``, at the future points
        (E, FUTURE, 3)."""
        now, ahead = [], []
        for task, horizon in zip(self.tasks, self.horizon):
            task.write_reference(self.env.step_count)
            now.append(wp.to_torch(task.reference)[:, :3])
            if future:
                task.write_horizon_reference(self.env.step_count, horizon)
                ahead.append(wp.to_torch(horizon)[:, SPACING - 1 :: SPACING, :3])
        index = self.choice[:, None]
        now_t = torch.stack(now, 1).gather(1, index[:, :, None].expand(-1, 1, 3))[:, 0]
        if not future:
            return now_t, None
        ahead_t = torch.stack(ahead, 1).gather(1, index[:, :, None, None].expand(-1, 1, FUTURE, 3))[:, 0]
        return now_t, ahead_t

    def observations(self) -> dict[str, torch.Tensor]:
        x = wp.to_torch(self.env.x)
        p, v, q = x[:, :3], x[:, 3:6], x[:, 6:10]
        ref, future = self._references()
        wind = [rotate_to_body(q, wp.to_torch(self.l1.d_hat).view(-1, 3))] if self.wind_estimate else []
        policy = torch.cat(
            [
                rotate_to_body(q, p - ref),
                rotate_to_body(q, v),
                q,
                *wind,
                rotate_to_body(q, p[:, None] - future).flatten(1),
            ],
            dim=1,
        )
        true_wind = wp.to_torch(self.env.privileged) / self.mass[:, None]  # the wind force as an acceleration
        return {"policy": policy, "privileged": rotate_to_body(q, true_wind)}

    def reward(self) -> torch.Tensor:
        x = wp.to_torch(self.env.x)
        ref, _ = self._references(future=False)
        err = (x[:, :3] - ref).norm(dim=1)
        yaw_err = yaw(x[:, 6:10]).abs()  # the references fly level, heading 0
        return -(err + 0.5 * yaw_err + 0.1 * x[:, 3:6].norm(dim=1).clamp(max=1.0))

    def termination_penalty(self, remaining_steps: torch.Tensor) -> torch.Tensor:
        """Leaving the arena costs the worst per-step reward of a 2 m error for the rest of the episode."""
        return -2.6 * remaining_steps.float()


class RMAMethod(DATTMethod):
    """RMA's observation, privileged e and history over a quadrotor env and its tasks (as DATTMethod)."""

    policy_width = DATTMethod.policy_width - 3
    wind_estimate = False
    actor = {"class_name": "wpcanode.rl.rma:RMAActor", "groups": ["policy", "privileged"]}

    def __init__(self, env, tasks: list, redraw: bool = True, seed: int = 0):
        super().__init__(env, tasks, redraw, seed)
        self.rows = torch.zeros(env.num_worlds, adaptation_cfg(self)["history"], 14, device=self.choice.device)

    def reset(self, mask: np.ndarray) -> None:
        super().reset(mask)
        self.rows[torch.as_tensor(mask, device=self.rows.device)] = 0.0

    def after_step(self) -> None:
        x = wp.to_torch(self.env.x)
        row = torch.cat([x[:, 3:13], wp.to_torch(self.env.last_command).view(-1, 4)], dim=1)
        self.rows = torch.cat([self.rows[:, 1:], row[:, None]], dim=1)

    def history(self) -> torch.Tensor:
        """(E, M, 14) rows [v, q, body rates, command] of the last M steps, oldest first (zeros before the first)."""
        return self.rows


class DATTController(PolicyController):
    """An exported DATT policy in the loop (``--controller datt --model DIR``): the DATT observation
    of the evaluated task (wpcanode.rl.controller)."""

    name = "datt"

    def make_method(self, env, task):
        return DATTMethod(env, [task], redraw=False)


class RMAController(RMAPolicyController):
    """An exported RMA policy in the loop (``--controller rma --model DIR``): the policy on
    [observation, z~ = phi(history)] (wpcanode.rl.controller)."""

    def make_method(self, env, task):
        return RMAMethod(env, [task], redraw=False)
