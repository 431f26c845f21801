"""Exported model-free policies in the loop (``wpcanode eval --controller datt|rma --model DIR``), for
any robot: a robot's controller class names its policy method (``make_method``: the same observation
code as training, wpcanode.rl.vec_env.PolicyMethod) and flies the policy's mean action mapped onto
the action bounds it was trained with. RMA's controller runs the policy on [observation,
z~ = phi(history)] with the adaptation module phi (its architecture: ``ADAPTATION``, a method's
``adaptation`` overrides). Eager (torch ops on zero-copy views), not part of a captured graph; no
rsl-rl needed."""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from ..core.controller import Controller
from ..learning.models import AdaptiveModule
from .policy import load_policy, load_tensors, to_commands

__all__ = ["ADAPTATION", "PolicyController", "RMAPolicyController", "adaptation_cfg", "adaptation_module"]

# phi's shape: the RMA/DATT template (REFERENCE.md sec. 1: k = 8, 5, 5, stride 2, 64 channels, MLP
# 32-32) over M = 50 steps, fitted on ``steps`` steps of rollouts per iteration; mu: MLP 64-64 -> 8.
ADAPTATION = {
    "history": 50,
    "channels": 64,
    "kernels": [8, 5, 5],
    "stride": 2,
    "hidden": [32, 32],
    "latent_dim": 8,
    "encoder_hidden": [64, 64],
    "steps": 50,
}


def adaptation_cfg(method) -> dict:
    """ADAPTATION with a policy method's own ``adaptation`` settings over it (e.g. a shorter history)."""
    return ADAPTATION | dict(getattr(method, "adaptation", {}))


def adaptation_module(channels_in: int, cfg: dict = ADAPTATION) -> AdaptiveModule:
    """phi for ``channels_in`` history channels; ``cfg`` as ADAPTATION (a checkpoint's, which may
    predate the kernels/stride keys: the template's then)."""
    cfg = ADAPTATION | cfg
    return AdaptiveModule(
        channels_in,
        cfg["history"],
        cfg["latent_dim"],
        cfg["channels"],
        tuple(cfg["hidden"]),
        tuple(cfg["kernels"]),
        cfg["stride"],
    )


class PolicyController(Controller):
    """An exported policy of method ``name`` flying ``env`` on ``task``; subclasses define
    ``make_method(env, task)``, the robot's policy method for this one task."""

    name = ""
    capturable = False

    def __init__(self, env, task, checkpoint: str | None):
        self.policy, self.meta = load_policy(checkpoint, method=self.name, device=wp.device_to_torch(env.device))
        self.env, self.task = env, task
        self.method = self.make_method(env, task)
        self.low = torch.tensor(self.meta["action_low"], device=self.policy.device_)
        self.high = torch.tensor(self.meta["action_high"], device=self.policy.device_)
        self.action = wp.zeros((env.num_worlds, len(self.meta["action_low"])), dtype=float, device=env.device)
        self.started = False

    def make_method(self, env, task):
        raise NotImplementedError

    def reset(self) -> None:
        self.method.reset(np.ones(self.env.num_worlds, dtype=bool))
        self.started = False

    def witness(self, action: wp.array) -> None:
        """A pre-roll step another controller flew: the method's estimators and history follow it."""
        if self.started:
            self.method.after_step()
        self.started = True

    def __call__(self) -> wp.array:
        if self.started:  # the step just flown
            self.method.after_step()
        self.started = True
        with torch.no_grad():
            a = self.policy(self.inputs())
            wp.to_torch(self.action).copy_(to_commands(a, self.low, self.high))
        return self.action

    def inputs(self) -> torch.Tensor:
        return self.method.observations()["policy"]


class RMAPolicyController(PolicyController):
    """An exported RMA policy: the actor on [observation, z~ = phi(history)] (wpcanode.rl.rma)."""

    name = "rma"

    def __init__(self, env, task, checkpoint: str | None):
        super().__init__(env, task, checkpoint)
        dev = self.policy.device_
        rma = self.meta["rma"]
        self.phi = adaptation_module(rma["channels_in"], rma["adaptation"]).to(dev).eval()
        self.phi.load_state_dict(load_tensors(checkpoint, "adaptation.", dev))
        norm = load_tensors(checkpoint, "history_", dev)
        self.h_mean, self.h_std = norm["mean"], norm["std"]

    def inputs(self) -> torch.Tensor:
        z = self.phi((self.method.history() - self.h_mean) / self.h_std)
        return torch.cat([self.method.observations()["policy"], z], dim=1)
