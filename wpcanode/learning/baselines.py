"""The model-based baselines' end-to-end training (paper Table "baselines"; issue 14): CaDM
(Lee et al. 2020) and the variational meta-learning model. Both are ContextDynamics with
``model.context = cadm | meta`` (the transition encoder, wpcanode.learning.models) and learn z from
the last transitions together with the State Net in one phase, without privileged e, over the
shared epoch loop of wpcanode.learning.training (cosine LR, clipping, early stopping, resume, the
CUDA-graph step). They plan as a Phase 2 model does: z from the (x, u) history."""

from __future__ import annotations

import torch

from ..core.distributed import Ranks
from .models import ContextDynamics, state_error
from .training import PhaseConfig, Trajectories, history_windows, train_windows, windows

__all__ = ["context_loss", "train_context"]


def context_loss(model: ContextDynamics, history, x0, u, target, training: bool) -> torch.Tensor:
    """The end-to-end baselines' loss of a batch (model.end_to_end): the H-step forward prediction
    error from x0 with z from the transition encoder; in training, CaDM adds backward_weight x the
    backward model's H-step prediction from the window's last state back to x0, and the meta model
    samples z from its posterior and adds kl_weight x KL(posterior || N(0, I)). Out of training: the
    forward error with the mean z (what planning uses)."""
    cfg = model.config
    z, logvar = model.posterior(history, x0)
    extra = torch.zeros((), device=x0.device)
    if training and logvar is not None:
        kl = 0.5 * (z * z + logvar.exp() - 1.0 - logvar).sum(-1).mean()
        z = z + torch.randn_like(z) * (0.5 * logvar).exp()
        extra = cfg.kl_weight * kl
    loss = state_error(model, model.rollout(x0, u, z), target).mean()
    if training and cfg.context == "cadm":
        states = torch.cat([x0[:, None], target], dim=1)  # x_k .. x_{k+H}
        x, back = states[:, -1], []
        for j in reversed(range(u.shape[1])):
            x = model.backward_step(x, u[:, j], z)
            back.append(x)
        extra = cfg.backward_weight * state_error(model, torch.stack(back, 1), states[:, :-1].flip(1)).mean()
    return loss + extra


def window_loss(m: ContextDynamics, traj: Trajectories, horizon: int, index, training: bool) -> torch.Tensor:
    """context_loss of the windows index = (t, k) of ``traj`` with their histories."""
    t, k = index
    x0, u, _, target = windows(traj, horizon, t, k)
    return context_loss(m, history_windows(m, traj, t, k), x0, u, target, training)


def train_context(
    model: ContextDynamics,
    train: Trajectories,
    val: Trajectories,
    cfg: PhaseConfig,
    log=print,
    progress: bool = False,
    ranks: Ranks | None = None,
    resume=None,
) -> dict:
    """CaDM or the meta-learning model (model.end_to_end): the State Net, the transition encoder (and
    CaDM's backward model) end to end on context_loss over the config's horizon curriculum, no
    privileged e; validation: the forward error with the encoder's z."""
    trained = ("state_net", "adaptive", "backward_net")
    params = [p for name, p in model.named_parameters() if name.split(".")[0] in trained]
    return train_windows(model, train, val, cfg, params, window_loss, log, progress, ranks, resume)
