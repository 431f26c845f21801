"""A trained model-free policy as users keep it: ``policy.safetensors`` (the observation normaliser's
mean and std, the actor MLP's layers) + ``policy.json`` (method, architecture, action bounds,
environment steps, training record), no pickle (rsl-rl's own checkpoints are torch.save files).
``PolicyNet`` is the deterministic actor: MLP((obs - mean) / (std + eps)), the Gaussian's mean."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file
from torch import nn

from ..core.config import ConfigError
from ..core.fileio import atomic_write, write_json
from ..core.schema import MISSING, check_fields, integer, list_of, number
from ..learning.checkpoint import check_weights, misfit_tensor

__all__ = ["PolicyNet", "export_policy", "load_policy", "load_tensors", "to_commands"]

ACTIVATIONS = {"elu": nn.ELU, "relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU}
FORMAT = 1
ARCHITECTURE = {  # policy.json's architecture as load_policy checks it (hidden: a list of such widths)
    "n_obs": integer(1, 2**31 - 1),
    "n_out": integer(1, 2**31 - 1),
    "activation": (lambda v: v in ACTIVATIONS, f"one of {', '.join(ACTIVATIONS)}"),
    "eps": number(0.0),
}


def to_commands(actions: torch.Tensor, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """A policy's actions in [-1, 1] (clipped) mapped linearly onto the action bounds [low, high]."""
    return (high + low) / 2 + (high - low) / 2 * actions.clamp(-1.0, 1.0)


class PolicyNet(nn.Module):
    def __init__(self, n_obs: int, hidden: list[int], n_out: int, activation: str, eps: float):
        super().__init__()
        layers: list[nn.Module] = []
        width = n_obs
        for h in hidden:
            layers += [nn.Linear(width, h), ACTIVATIONS[activation]()]
            width = h
        layers.append(nn.Linear(width, n_out))
        self.mlp = nn.Sequential(*layers)
        self.eps = eps
        self.register_buffer("obs_mean", torch.zeros(n_obs))
        self.register_buffer("obs_std", torch.ones(n_obs))

    @property
    def device_(self) -> torch.device:
        return self.obs_mean.device

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.mlp((obs - self.obs_mean) / (self.obs_std + self.eps))


def export_policy(actor, out: Path, meta: dict, extra: dict[str, torch.Tensor] | None = None) -> None:
    """rsl-rl's MLPModel actor (an MLP with EmpiricalNormalization or none) as safetensors + JSON in
    the directory ``out`` (which must exist); ``meta`` joins the architecture in policy.json. An MLP
    input wider than the normalised observation (RMA's [o, z]) passes the rest through unnormalised;
    ``extra``: further tensors of the method (load_tensors reads them back)."""
    linears = [m for m in actor.mlp if isinstance(m, nn.Linear)]
    acts = {type(m).__name__.lower() for m in actor.mlp if not isinstance(m, nn.Linear)}
    activation = next(name for name, cls in ACTIVATIONS.items() if cls.__name__.lower() in acts)
    tensors = {f"mlp.{2 * i}.{k}": getattr(m, k).detach().cpu().contiguous() for i, m in enumerate(linears)
               for k in ("weight", "bias")}  # fmt: skip
    n_obs = linears[0].in_features
    norm = actor.obs_normalizer
    eps = float(getattr(norm, "eps", 0.0))
    mean = norm.mean.detach().cpu().flatten() if actor.obs_normalization else torch.zeros(0)
    std = norm.std.detach().cpu().flatten() if actor.obs_normalization else torch.zeros(0)
    rest = n_obs - len(mean)
    tensors["obs_mean"] = torch.cat([mean, torch.zeros(rest)])
    tensors["obs_std"] = torch.cat([std, torch.ones(rest) - eps])
    tensors.update({k: v.detach().cpu().contiguous() for k, v in (extra or {}).items()})
    arch = {"n_obs": n_obs, "hidden": [m.out_features for m in linears[:-1]], "n_out": linears[-1].out_features,
            "activation": activation, "eps": eps}  # fmt: skip
    check_weights(tensors, f"{out}: not written", scales=False)
    atomic_write(out / "policy.safetensors", lambda p: save_file(tensors, str(p)))
    write_json(out / "policy.json", {"format": FORMAT, "architecture": arch, **meta})


def load_policy(path: str | None, method: str, device) -> tuple[PolicyNet, dict]:
    """The policy in directory ``path`` (from ``wpcanode train-policy``), checked to be ``method``'s."""
    if not path:
        raise ConfigError(f"--controller {method}: expected --model DIR, a policy from 'wpcanode train-policy'")
    d = Path(path)
    if not (d / "policy.json").is_file() or not (d / "policy.safetensors").is_file():
        raise ConfigError(f"--model {path}: expected a policy directory with policy.json and policy.safetensors")
    try:
        meta = json.loads((d / "policy.json").read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"--model {path}: policy.json is not valid JSON ({err})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("method") != method:
        found = (meta.get("method"), meta.get("format")) if isinstance(meta, dict) else (None, None)
        raise ConfigError(
            f"--model {path}: a {found[0]!r} policy (format {found[1]}); expected a {method!r} policy of format "
            f"{FORMAT}"
        )
    check_fields(meta.get("architecture", MISSING), ARCHITECTURE | {"hidden": list_of(integer(1, 2**31 - 1))},
                 f"--model {path}: policy.json architecture", ConfigError)  # fmt: skip
    a = meta["architecture"]
    layers = (a["n_obs"], a["hidden"], a["n_out"], a["activation"], a["eps"])
    try:  # widths edited to sizes no memory holds are refused here, before anything is built
        wrong = misfit_tensor(lambda: PolicyNet(*layers), d / "policy.safetensors", extra_allowed=True)
    except (SafetensorError, OSError) as err:
        raise ConfigError(f"--model {path}: policy.safetensors is not a safetensors file ({err})") from None
    if wrong:
        raise ConfigError(f"--model {path}: policy.safetensors does not fit policy.json (tensor {wrong})")
    net = PolicyNet(*layers)
    try:
        tensors = load_file(str(d / "policy.safetensors"))
        net.load_state_dict({k: v for k, v in tensors.items() if k.startswith("mlp.") or k in ("obs_mean", "obs_std")})
    except (RuntimeError, OSError, SafetensorError) as exc:
        first = str(exc).splitlines()[0]
        raise ConfigError(f"--model {path}: policy.safetensors does not fit policy.json ({first})") from None
    if not all(torch.isfinite(t).all() for t in net.state_dict().values()):
        raise ConfigError(f"--model {path}: the policy has non-finite weights")
    return net.to(device).eval(), meta


def load_tensors(path: str, prefix: str, device) -> dict[str, torch.Tensor]:
    """The tensors of a policy directory's safetensors whose names start with ``prefix`` (the prefix removed)."""
    tensors = load_file(str(Path(path) / "policy.safetensors"))
    return {k[len(prefix) :]: v.to(device) for k, v in tensors.items() if k.startswith(prefix)}
