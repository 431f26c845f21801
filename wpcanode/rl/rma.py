"""RMA (Kumar et al. 2021; the paper's model-free baseline, shared/REFERENCE.md sec. 3) for any robot
whose policy method (wpcanode.rl.vec_env.PolicyMethod) also keeps a state-action history:

- phase 1: PPO (rsl-rl) on a policy pi(o, z) whose extrinsics z = mu(e) come from an env-factor
  encoder over the privileged group, trained end to end by PPO (``RMAActor``, an rsl-rl MLPModel);
- phase 2: an adaptation module phi, the 1-D CNN template (wpcanode.learning.models.AdaptiveModule),
  regressing z from the last M (state, action) rows on the policy's own rollouts with phi's estimate
  in the loop (``train_adaptation``; RMA's on-policy regression), mu frozen.

At test time the policy runs on z~ = phi(history) only. The exported policy (wpcanode.rl.policy,
``extra`` tensors) holds the actor over [o, z], its normaliser, mu, phi and the history normaliser."""

from __future__ import annotations

import torch
from rsl_rl.models import MLPModel
from rsl_rl.modules import MLP
from tensordict import TensorDict

from .controller import ADAPTATION, adaptation_module

__all__ = ["RMAActor", "train_adaptation"]


class RMAActor(MLPModel):
    """rsl-rl's MLPModel whose MLP input is [normalised first observation group, mu(second group)]:
    the policy observation and the env-factor encoding of the privileged group (obs_groups of the
    actor: [policy, privileged]). ``act_with(obs, z)`` runs the MLP on a given z (phase 2, test)."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hidden_dims=(256, 256, 256),
        activation: str = "elu",
        obs_normalization: bool = False,
        distribution_cfg: dict | None = None,
        latent_dim: int = ADAPTATION["latent_dim"],
        encoder_hidden=tuple(ADAPTATION["encoder_hidden"]),
    ) -> None:
        groups = obs_groups[obs_set]
        if len(groups) != 2:
            raise ValueError(f"RMAActor: obs_groups[{obs_set!r}] = {groups}; expected [policy group, privileged group]")
        self.latent_dim = latent_dim  # read by _get_latent_dim inside MLPModel.__init__
        policy_only = {obs_set: groups[:1]}
        super().__init__(
            obs, policy_only, obs_set, output_dim, hidden_dims, activation, obs_normalization, distribution_cfg
        )
        self.privileged_group = groups[1]
        self.encoder = MLP(obs[groups[1]].shape[-1], latent_dim, list(encoder_hidden), activation)

    def _get_latent_dim(self) -> int:
        return self.obs_dim + self.latent_dim

    def extrinsics(self, obs: TensorDict) -> torch.Tensor:
        return self.encoder(obs[self.privileged_group])

    def get_latent(self, obs: TensorDict, masks=None, hidden_state=None) -> torch.Tensor:
        return torch.cat([self.obs_normalizer(obs[self.obs_groups[0]]), self.extrinsics(obs)], dim=-1)

    def act_with(self, obs: TensorDict, z: torch.Tensor) -> torch.Tensor:
        """The deterministic action (the Gaussian's mean) with extrinsics ``z``."""
        out = self.mlp(torch.cat([self.obs_normalizer(obs[self.obs_groups[0]]), z], dim=-1))
        return self.distribution.deterministic_output(out) if self.distribution is not None else out


def train_adaptation(venv, actor: RMAActor, iterations: int, cfg: dict = ADAPTATION, lr: float = 1e-3,
                     echo=print) -> tuple:  # fmt: skip
    """RMA phase 2 on ``venv`` (a PolicyEnv whose method has ``history()``: (E, M, C) rows, oldest
    first): phi of ``cfg`` (wpcanode.rl.controller.adaptation_cfg); each iteration flies cfg["steps"]
    steps with z~ = phi(history) in the loop, then fits phi to
    mu(e) on them (MSE, Adam, 4 epochs of 8 minibatches). Returns (phi, history mean (C,), history
    std (C,), curve: per iteration the MSE before fitting, on that iteration's fresh rollouts)."""
    method = venv.method
    actor.eval()
    with torch.no_grad():
        rows = method.history()
        mean = torch.zeros(rows.shape[-1], device=rows.device)
        std = torch.ones(rows.shape[-1], device=rows.device)
    phi = adaptation_module(rows.shape[-1], cfg).to(rows.device)
    opt = torch.optim.Adam(phi.parameters(), lr=lr)
    curve = []
    gen = torch.Generator(device=rows.device).manual_seed(0)
    for it in range(iterations):
        hist, target = [], []
        obs = venv.get_observations()
        with torch.no_grad():
            for _ in range(cfg["steps"]):
                h = method.history()
                z_hat = phi((h - mean) / std)
                hist.append(h.clone())
                target.append(actor.extrinsics(obs))
                obs, *_ = venv.step(actor.act_with(obs, z_hat))
            h_all, z_all = torch.cat(hist), torch.cat(target)
            if it == 0:  # the history normaliser from the first rollouts (then fixed)
                flat = h_all.reshape(-1, h_all.shape[-1])
                mean, std = flat.mean(0), flat.std(0).clamp_min(1e-3)
            before = torch.mean((phi((h_all - mean) / std) - z_all) ** 2).item()
        for _ in range(4):
            for idx in torch.randperm(len(h_all), generator=gen, device=rows.device).chunk(8):
                loss = torch.mean((phi((h_all[idx] - mean) / std) - z_all[idx]) ** 2)
                opt.zero_grad()
                loss.backward()
                opt.step()
        curve.append({"iteration": it, "adaptation_mse": before, "env_steps": venv.steps_taken})
        echo(f"rma adaptation iteration {it + 1}/{iterations}: MSE(z~, z) {before:.4g}")
    return phi.eval(), mean, std, curve
