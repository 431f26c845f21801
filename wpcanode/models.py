"""Context-aware dynamics models (paper section IV), for any robot whose layout the scene gives.

- State Net f(x, u, z) -> x_dot, an MLP; integrated over one control step with u held
  (``kind = "node"``), or the discrete-time ablation x_next = x + MLP(x, u, z) (``kind = "mlp"``).
- Environment encoder g(e) -> z (Phase 1, privileged information).
- Adaptive module h({(x_i, u_i)}_{i=k-M}^{k-1}) -> z~, a 1-D CNN with every state and action
  component its own channel (the RMA/DATT template), trained in Phase 2 to regress g(e).

Inputs and outputs are normalised with statistics fitted on the training set and stored with the
model (buffers, so they travel in the checkpoint). A quaternion block in the state is renormalised
after every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from .config import check, positive
from .integrators import INTEGRATORS

ACTIVATIONS = {"tanh": nn.Tanh, "silu": nn.SiLU, "relu": nn.ReLU, "elu": nn.ELU}


@dataclass(frozen=True)
class Layout:
    """Names of the state, action and privileged components; index ranges [start, stop) of the
    unit quaternion and of the position in the state (None when the robot has none)."""

    state: tuple[str, ...]
    action: tuple[str, ...]
    privileged: tuple[str, ...]
    quaternion: tuple[int, int] | None = None
    position: tuple[int, int] | None = None

    def to_dict(self) -> dict:
        return {"state": list(self.state), "action": list(self.action), "privileged": list(self.privileged),
                "quaternion": list(self.quaternion) if self.quaternion else None,
                "position": list(self.position) if self.position else None}

    @staticmethod
    def from_dict(d: dict) -> "Layout":
        return Layout(tuple(d["state"]), tuple(d["action"]), tuple(d["privileged"]),
                      tuple(d["quaternion"]) if d.get("quaternion") else None, tuple(d["position"]) if d.get("position") else None)


@dataclass(frozen=True)
class ModelConfig:
    kind: str = "node"  # node | mlp
    integrator: str = "euler"  # euler | midpoint | rk4 (node only)
    hidden: tuple[int, ...] = field(default=(128, 128, 128), metadata=check(positive))
    activation: str = "tanh"
    latent_dim: int = field(default=8, metadata=check(positive))
    encoder_hidden: tuple[int, ...] = field(default=(64, 64), metadata=check(positive))
    use_position: bool = False  # feed the absolute position to the State Net
    # Append the measured body rates to the model state ([p, v, q, w]): past the paper's [p, v, q],
    # whose one-step attitude error is bounded by the rate loop's hidden state (docs/models.md).
    body_rates: bool = False
    history: int = field(default=50, metadata=check(positive, "M, steps of (x, u) history"))
    adaptive_channels: int = field(default=64, metadata=check(positive))
    adaptive_hidden: tuple[int, ...] = field(default=(32, 32), metadata=check(positive))

    def __post_init__(self):
        if self.kind not in ("node", "mlp"):
            raise ValueError(f"kind = {self.kind!r}: expected 'node' or 'mlp'")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator = {self.integrator!r}: expected one of {', '.join(INTEGRATORS)}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation = {self.activation!r}: expected one of {', '.join(ACTIVATIONS)}")
        if self.history < 24:
            raise ValueError(f"history = {self.history}: expected at least 24 steps for the adaptive module's three convolutions")


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), ACTIVATIONS[activation]()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class AdaptiveModule(nn.Module):
    """h: (B, M, C) history -> (B, nz). Conv1d(C->c, 8, stride 2), Conv1d(c->c, 5), Conv1d(c->c, 5),
    ReLU after each, flatten, MLP."""

    def __init__(self, channels_in: int, history: int, latent_dim: int, channels: int, hidden: tuple[int, ...]):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv1d(channels_in, channels, 8, stride=2), nn.ReLU(),
            nn.Conv1d(channels, channels, 5), nn.ReLU(),
            nn.Conv1d(channels, channels, 5), nn.ReLU(),
        )
        length = ((history - 8) // 2 + 1) - 4 - 4
        self.head = mlp(channels * length, hidden, latent_dim, "relu")

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(history.transpose(1, 2)).flatten(1))


class ContextDynamics(nn.Module):
    """The context-aware dynamics model: state_net, encoder, adaptive module and normalisers."""

    def __init__(self, config: ModelConfig, layout: Layout, dt: float):
        super().__init__()
        self.config, self.layout, self.dt = config, layout, float(dt)
        nx, nu, ne = len(layout.state), len(layout.action), len(layout.privileged)
        self.nx, self.nu, self.ne, self.nz = nx, nu, ne, config.latent_dim
        keep = torch.ones(nx, dtype=torch.bool)
        if layout.position and not config.use_position:
            keep[layout.position[0]:layout.position[1]] = False
        self.register_buffer("state_input_mask", keep)
        self.state_net = mlp(int(keep.sum()) + nu + self.nz, config.hidden, nx, config.activation)
        self.encoder = mlp(ne, config.encoder_hidden, self.nz, config.activation)
        self.adaptive = AdaptiveModule(nx + nu, config.history, self.nz, config.adaptive_channels, config.adaptive_hidden)
        for name, n in (("x", nx), ("u", nu), ("e", ne), ("out", nx), ("delta", nx)):
            self.register_buffer(f"{name}_mean", torch.zeros(n))
            self.register_buffer(f"{name}_std", torch.ones(n))

    # -- normalisation ---------------------------------------------------------------------------
    def fit_normalisation(self, x: torch.Tensor, u: torch.Tensor, e: torch.Tensor, x_next: torch.Tensor) -> None:
        """Fit the input/output statistics on training transitions (N, .)."""

        def stats(a: torch.Tensor):
            a = a.double()
            std = a.std(0)
            return a.mean(0).float(), torch.where(std < 1e-6, torch.ones_like(std), std).float()

        delta = x_next - x
        target = delta / self.dt if self.config.kind == "node" else delta
        for name, a in (("x", x), ("u", u), ("e", e), ("out", target), ("delta", delta)):
            mean, std = stats(a)
            getattr(self, f"{name}_mean").copy_(mean)
            getattr(self, f"{name}_std").copy_(std)

    # -- the model -------------------------------------------------------------------------------
    def encode(self, e: torch.Tensor) -> torch.Tensor:
        """g: privileged e (..., ne) -> z (..., nz)."""
        return self.encoder((e - self.e_mean) / self.e_std)

    def adapt(self, history: torch.Tensor) -> torch.Tensor:
        """h: history (B, M, nx + nu) of (x, u) rows, oldest first -> z~ (B, nz)."""
        mean = torch.cat([self.x_mean, self.u_mean])
        std = torch.cat([self.x_std, self.u_std])
        return self.adaptive((history - mean) / std)

    def state_input_index(self) -> torch.Tensor:
        """The state components the State Net sees, as indices (index_select needs no host sync, so
        the model stays capturable in a CUDA graph; boolean-mask indexing does not)."""
        idx = getattr(self, "_state_index", None)
        if idx is None or idx.device != self.state_input_mask.device:
            idx = self._state_index = torch.nonzero(self.state_input_mask).flatten()
        return idx

    def network(self, x: torch.Tensor, u: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The State Net in physical units: x_dot (node) or x_next - x (mlp)."""
        xn = ((x - self.x_mean) / self.x_std).index_select(-1, self.state_input_index())
        un = (u - self.u_mean) / self.u_std
        return self.out_mean + self.out_std * self.state_net(torch.cat([xn, un, z], dim=-1))

    def step(self, x: torch.Tensor, u: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """x_{k+1} from x_k (B, nx), u_k (B, nu) held over dt, z (B, nz)."""
        if self.config.kind == "node":
            x1 = INTEGRATORS[self.config.integrator](lambda s: self.network(s, u, z), x, self.dt)
        else:
            x1 = x + self.network(x, u, z)
        return self.renormalise(x1)

    def renormalise(self, x: torch.Tensor) -> torch.Tensor:
        if not self.layout.quaternion:
            return x
        a, b = self.layout.quaternion
        q = x[..., a:b]
        return torch.cat([x[..., :a], q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12), x[..., b:]], dim=-1)

    def rollout(self, x0: torch.Tensor, u: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """Autoregressive prediction: x0 (B, nx), u (B, H, nu), z (B, H, nz) or (B, nz) -> (B, H, nx)."""
        if z.dim() == 2:
            z = z.unsqueeze(1).expand(-1, u.shape[1], -1)
        out, x = [], x0
        for k in range(u.shape[1]):
            x = self.step(x, u[:, k], z[:, k])
            out.append(x)
        return torch.stack(out, dim=1)


def state_error(model: ContextDynamics, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-sample loss (..., ): squared error per state component in units of the training set's
    one-step change (so a one-step prediction that only knows the mean change scores about 1), with
    the attitude term 1 - (q . q_hat)^2 (~ |q - q_hat|^2, and it respects q ~ -q) in place of the
    quaternion components; averaged over the state's components."""
    mask = torch.ones(model.nx, dtype=torch.bool, device=pred.device)
    total = torch.zeros(pred.shape[:-1], device=pred.device, dtype=pred.dtype)
    if model.layout.quaternion:
        a, b = model.layout.quaternion
        mask[a:b] = False
        attitude = 1.0 - (pred[..., a:b] * target[..., a:b]).sum(-1) ** 2
        total = total + attitude / (model.delta_std[a:b] ** 2).mean()
    d = (pred - target)[..., mask] / model.delta_std[mask]
    return (total + (d * d).sum(-1)) / model.nx
