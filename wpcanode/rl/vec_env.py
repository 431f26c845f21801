"""rsl-rl's VecEnv over a robot's E Warp worlds (the model-free baselines' training; issue 14).

Any robot behind the robot interface: the adapter owns the env's episode bookkeeping and a method
object (``PolicyMethod``: DATT, RMA) defines the observation groups, the reward and what runs at
reset and after a step. rsl-rl's contract (rsl_rl/env/vec_env.py, 5.x): ``get_observations()``
returns a TensorDict of (E, n) groups; ``step(actions)`` returns (observations, rewards (E,),
dones (E,), extras) with ``extras["time_outs"]`` for the episodes the time limit ended (bootstrapped
by PPO) and ``extras["log"]`` for scalars; the runner never calls reset: finished worlds restart
inside ``step``, and the observations returned are their new episodes' first.

Actions are in [-1, 1] per component (the policy's Gaussian, clipped here) and map linearly onto the
robot's action bounds. A world that leaves the arena ends with the method's ``termination_penalty``
(so that a policy cannot escape its negative per-step rewards by crashing)."""

from __future__ import annotations

from typing import Protocol

import numpy as np
import torch
import warp as wp
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from ..kernels import status as status_kernels
from .policy import to_commands

__all__ = ["PolicyEnv", "PolicyMethod"]


class PolicyMethod(Protocol):
    """What a model-free method defines over an env (and its tasks)."""

    def reset(self, mask: np.ndarray) -> None: ...  # after env.reset(mask): the worlds' new episodes

    def after_step(self) -> None: ...  # after every env.step (e.g. an estimator's update)

    def observations(self) -> dict[str, torch.Tensor]: ...  # groups of (E, n) tensors

    def reward(self) -> torch.Tensor: ...  # (E,) of the step just taken

    def termination_penalty(self, remaining_steps: torch.Tensor) -> torch.Tensor: ...  # (E,) <= 0

    # optional: initial_states(mask) -> (E, nx) start rows for a reset (default: the robot's random starts)


class PolicyEnv(VecEnv):
    """E worlds of ``env`` (a wpcanode.robot.Env with its ``max_steps`` the episode length) as an
    rsl-rl VecEnv for ``method``; ``low``/``high`` the action bounds the policy's [-1, 1] maps onto."""

    def __init__(self, env, method: PolicyMethod, low: np.ndarray, high: np.ndarray, seed: int = 0):
        self.env, self.method = env, method
        self.num_envs = env.num_worlds
        self.num_actions = len(low)
        self.max_episode_length = int(env.max_steps)
        self.device = wp.device_to_torch(env.device)
        self.cfg = {"num_envs": self.num_envs, "max_episode_length": self.max_episode_length}
        self.low = torch.tensor(np.asarray(low), dtype=torch.float32, device=self.device)
        self.high = torch.tensor(np.asarray(high), dtype=torch.float32, device=self.device)
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long, device=self.device)
        self.returns = torch.zeros(self.num_envs, device=self.device)
        self.finished: list[tuple[float, int]] = []  # (return, length) of every finished episode
        self.steps_taken = 0  # environment steps, all worlds
        self._round = seed
        self._action = wp.zeros((self.num_envs, self.num_actions), dtype=float, device=env.device)
        self._reset(np.ones(self.num_envs, dtype=bool))

    def _reset(self, mask: np.ndarray) -> None:
        self._round += 1
        starts = getattr(self.method, "initial_states", None)  # the method's start rows, or the robot's random ones
        self.env.reset(self._round, mask=mask, initial_state=starts(mask) if starts else None)
        self.method.reset(mask)
        m = torch.as_tensor(mask, device=self.device)
        self.episode_length_buf[m] = 0
        self.returns[m] = 0.0

    def get_observations(self) -> TensorDict:
        return TensorDict(self.method.observations(), batch_size=[self.num_envs], device=self.device)

    def step(self, actions: torch.Tensor):
        wp.to_torch(self._action).copy_(to_commands(actions, self.low, self.high))
        self.env.step(self._action)
        self.method.after_step()
        self.steps_taken += self.num_envs
        self.episode_length_buf += 1
        status = wp.to_torch(self.env.status)
        done = (status & int(status_kernels.STATUS_TERMINATED)) != 0
        time_out = (status & int(status_kernels.STATUS_TIME_LIMIT)) != 0
        failed = done & ~time_out
        reward = self.method.reward()
        remaining = (self.max_episode_length - self.episode_length_buf).clamp_min(0)
        reward = torch.where(failed, reward + self.method.termination_penalty(remaining), reward)
        self.returns += reward
        extras = {"time_outs": time_out.clone(), "log": {}}
        mask = done.cpu().numpy()
        if mask.any():
            lengths = self.episode_length_buf[done].cpu().numpy()
            self.finished += list(zip(self.returns[done].cpu().numpy().tolist(), lengths.tolist()))
            extras["log"]["/episode_failed"] = failed[done].float().mean()
            self._reset(mask)
        return self.get_observations(), reward.clone(), done.clone(), extras
