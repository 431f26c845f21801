"""Context-aware dynamics models (paper section IV), for any robot: the state layout's blocks
(wpcanode.robot.Layout) say what is position, what is a unit quaternion or heading.

- State Net f(x, u, z) -> x_dot, an MLP; integrated over one control step with u held
  (``kind = "node"``), or the discrete-time ablation x_next = x + MLP(x, u, z) (``kind = "mlp"``).
  Time-conditioned (``strides`` other than [1], beyond the paper): f(x, u, z, tau) with tau = log2 of the step in
  control steps, trained on windows at each of the strides, so one integrator step of any of them is accurate
  (the planner's mppi.plan_dt; docs/models.md, "The time-conditioned NODE").
- Environment encoder g(e) -> z (Phase 1, privileged information).
- Adaptive module h({(x_i, u_i)}_{i=k-M}^{k-1}) -> z~, a 1-D CNN with every state and action
  component its own channel (the RMA/DATT template), trained in Phase 2 to regress g(e).
- The baselines that learn z from history end to end, in one phase and without e (``context``):
  CaDM (Lee et al. 2020) and the variational meta-learning model: a transition encoder, an MLP over
  the last M transitions (x_{i+1} - x_i, u_i), i = k-M .. k-1 (x_k the current state), giving z
  (CaDM) or a Gaussian posterior's mean and log-variance (meta); CaDM also trains a backward model
  b(x_{i+1}, u_i, z) -> x_i (its backward loss). They plan exactly as a Phase 2 model: z from the history.

Inputs and outputs are normalised with statistics fitted on the training set and stored with the
model (buffers, so they travel in the checkpoint). The state's unit blocks (quaternion, heading) are
renormalised after every step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from ..core.config import ConfigError, check, non_negative, positive
from ..robot import Layout
from .integrators import INTEGRATORS

ACTIVATIONS = {"tanh": nn.Tanh, "silu": nn.SiLU, "relu": nn.ReLU, "elu": nn.ELU}
CONTEXTS = ("two-phase", "cadm", "meta")


@dataclass(frozen=True)
class ModelConfig:
    kind: str = "node"  # node | mlp
    integrator: str = "euler"  # euler | midpoint | rk4 (node only)
    hidden: tuple[int, ...] = field(default=(128, 128, 128), metadata=check(positive))
    activation: str = "tanh"
    latent_dim: int = field(default=8, metadata=check(positive))
    encoder_hidden: tuple[int, ...] = field(default=(64, 64), metadata=check(positive))
    use_position: bool = False  # feed the absolute position to the State Net
    # The state blocks the model sees (wpcanode.robot.Layout kinds); empty: the robot's default (the
    # paper's state). E.g. the quadrotor's [p, v, q] plus its measured body rates (docs/models.md).
    blocks: tuple[str, ...] = ()
    history: int = field(default=50, metadata=check(positive, "M, steps of (x, u) history"))
    adaptive_channels: int = field(default=64, metadata=check(positive))
    adaptive_hidden: tuple[int, ...] = field(default=(32, 32), metadata=check(positive))
    # The adaptive module's three 1-D convolutions: kernel sizes, and the first one's stride (RMA/DATT: 8, 5, 5 and 2).
    adaptive_kernels: tuple[int, int, int] = field(default=(8, 5, 5), metadata=check(positive))
    adaptive_stride: int = field(default=2, metadata=check(positive))
    # Feed the absolute position to the adaptive module (False: its position channels are zeroed, so z~
    # depends on the motion alone, as the State Net's f does by default). h's keys are Phase 2's to choose.
    adaptive_position: bool = True
    # How z is learned: "two-phase" (the paper: g(e) in Phase 1, the adaptive module in Phase 2), or
    # end to end from the last ``history`` transitions by a transition encoder in one phase: "cadm"
    # (forward + backward_weight x backward prediction loss) or "meta" (a Gaussian posterior over z:
    # forward loss of a sampled z + kl_weight x KL to N(0, I); the mean plans).
    context: str = "two-phase"
    context_hidden: tuple[int, ...] = field(default=(256, 128, 64), metadata=check(positive))
    backward_weight: float = field(default=0.5, metadata=check(non_negative))
    kl_weight: float = field(default=0.01, metadata=check(non_negative))
    # The model steps Phase 1 trains on, in control steps, one drawn per window (its actions averaged over each step:
    # the zero-order hold a planner with a longer step applies). Other than [1]: the State Net takes the step as an
    # input, tau = log2(step / dt) (the time-conditioned NODE; the two-phase node kind only).
    strides: tuple[int, ...] = field(default=(1,), metadata=check(positive, "control steps per model step"))

    @property
    def time_conditioned(self) -> bool:
        """The State Net takes the step's length as an input (``strides`` other than [1])."""
        return tuple(self.strides) != (1,)

    def __post_init__(self):
        if self.kind not in ("node", "mlp"):
            raise ValueError(f"kind = {self.kind!r}: expected 'node' or 'mlp'")
        if self.context not in CONTEXTS:
            raise ValueError(f"context = {self.context!r}: expected one of {', '.join(CONTEXTS)}")
        if not self.strides or len(set(self.strides)) != len(self.strides):
            raise ValueError(
                f"strides = {list(self.strides)}: expected distinct control-step counts, e.g. [1, 2, 4, 8]"
            )
        if self.time_conditioned and (self.kind != "node" or self.context != "two-phase"):
            raise ValueError(
                f"strides = {list(self.strides)}: a time-conditioned model is a two-phase node (kind = {self.kind!r}, "
                f"context = {self.context!r}); expected strides = [1] for this model"
            )
        if self.context != "two-phase":
            return  # the transition encoder takes any history length
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator = {self.integrator!r}: expected one of {', '.join(INTEGRATORS)}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"activation = {self.activation!r}: expected one of {', '.join(ACTIVATIONS)}")
        if adaptive_length(self.history, self.adaptive_kernels, self.adaptive_stride) < 1:
            k, st = self.adaptive_kernels, self.adaptive_stride
            need = k[0] + st * (k[1] + k[2] - 2)
            raise ValueError(
                f"history = {self.history}: expected at least {need} steps for the adaptive module's three "
                "convolutions "
                f"(kernels {list(k)}, stride {st})"
            )


def adaptive_length(history: int, kernels: tuple[int, int, int], stride: int) -> int:
    """The time length after the adaptive module's three convolutions (< 1: the history is too short)."""
    return ((history - kernels[0]) // stride + 1) - (kernels[1] - 1) - (kernels[2] - 1)


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in hidden:
        layers += [nn.Linear(n_in, width), ACTIVATIONS[activation]()]
        n_in = width
    layers.append(nn.Linear(n_in, n_out))
    return nn.Sequential(*layers)


class AdaptiveModule(nn.Module):
    """h: (B, M, C) history -> (B, nz). Conv1d(C->c, k0, stride s), Conv1d(c->c, k1), Conv1d(c->c, k2),
    ReLU after each, flatten, MLP (the RMA/DATT template: k = 8, 5, 5, s = 2)."""

    def __init__(
        self,
        channels_in: int,
        history: int,
        latent_dim: int,
        channels: int,
        hidden: tuple[int, ...],
        kernels: tuple[int, int, int] = (8, 5, 5),
        stride: int = 2,
    ):
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv1d(channels_in, channels, kernels[0], stride=stride),
            nn.ReLU(),
            nn.Conv1d(channels, channels, kernels[1]),
            nn.ReLU(),
            nn.Conv1d(channels, channels, kernels[2]),
            nn.ReLU(),
        )
        self.head = mlp(channels * adaptive_length(history, kernels, stride), hidden, latent_dim, "relu")

    def forward(self, history: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(history.transpose(1, 2)).flatten(1))


class ContextDynamics(nn.Module):
    """The context-aware dynamics model: state_net, encoder, adaptive module and normalisers."""

    def __init__(self, config: ModelConfig, layout: Layout, dt: float):
        super().__init__()
        self.config, self.layout, self.dt = config, layout, float(dt)
        nx, nu, ne = len(layout.state), len(layout.action), len(layout.privileged)
        self.nx, self.nu, self.ne, self.nz = nx, nu, ne, config.latent_dim
        position = layout.block("position")
        dropped = range(*position) if position and not config.use_position else range(0)
        kept = [i for i in range(nx) if i not in dropped]  # (host lists: the model also builds on torch's meta device)
        self.register_buffer("state_input_mask", torch.tensor([i in kept for i in range(nx)], dtype=torch.bool))
        # derived index buffers (not saved): they follow the model's device, index_select needs no host sync
        self.register_buffer("_state_index", torch.tensor(kept, dtype=torch.long), persistent=False)
        q = layout.block("quaternion")
        error = [i for i in range(nx) if not (q and q[0] <= i < q[1])]
        self.register_buffer("_error_index", torch.tensor(error, dtype=torch.long), persistent=False)
        n_in = len(kept) + nu + self.nz + int(config.time_conditioned)
        self.state_net = mlp(n_in, config.hidden, nx, config.activation)
        if config.context == "two-phase":
            self.encoder = mlp(ne, config.encoder_hidden, self.nz, config.activation)
            self.adaptive = AdaptiveModule(
                nx + nu,
                config.history,
                self.nz,
                config.adaptive_channels,
                config.adaptive_hidden,
                config.adaptive_kernels,
                config.adaptive_stride,
            )
            seen = torch.ones(nx + nu)
            if position and not config.adaptive_position:
                seen[position[0] : position[1]] = 0.0
            self.register_buffer("adaptive_input_mask", seen, persistent=False)  # derived from the config
        else:  # the transition encoder: z (cadm) or the posterior's mean and log-variance (meta)
            self.encoder = None
            out = self.nz * (2 if config.context == "meta" else 1)
            self.adaptive = mlp(config.history * (nx + nu), config.context_hidden, out, "relu")
            if config.context == "cadm":
                self.backward_net = mlp(n_in, config.hidden, nx, config.activation)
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

    @property
    def end_to_end(self) -> bool:
        """z comes from a transition encoder trained with the dynamics (cadm, meta), not g(e)."""
        return self.config.context != "two-phase"

    def adapt(self, history: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        """h: history (B, M, nx + nu) of (x, u) rows, oldest first, and the current state x (B, nx)
        -> z~ (B, nz) (the meta model's posterior mean)."""
        if not self.end_to_end:  # the paper's adaptive module sees the (x, u) rows only
            mean = torch.cat([self.x_mean, self.u_mean])
            std = torch.cat([self.x_std, self.u_std])
            rows = (history - mean) / std
            return self.adaptive(rows if self.config.adaptive_position else rows * self.adaptive_input_mask)
        return self.posterior(history, x)[0]

    def posterior(self, history: torch.Tensor, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The transition encoder on (x_{i+1} - x_i, u_i) rows, normalised: (z, None) for cadm, the
        Gaussian posterior's (mean, log-variance) for meta."""
        xs = history[..., : self.nx]
        delta = torch.cat([xs[:, 1:], x[:, None]], dim=1) - xs
        rows = torch.cat(
            [(delta - self.delta_mean) / self.delta_std, (history[..., self.nx :] - self.u_mean) / self.u_std], dim=-1
        )
        out = self.adaptive(rows.flatten(1))
        return (out[:, : self.nz], out[:, self.nz :]) if self.config.context == "meta" else (out, None)

    def backward_step(self, x_next: torch.Tensor, u: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """CaDM's backward model: x_k from x_{k+1}, u_k and z (a change in one-step units)."""
        xn = ((x_next - self.x_mean) / self.x_std).index_select(-1, self.state_input_index())
        un = (u - self.u_mean) / self.u_std
        change = self.delta_mean + self.delta_std * self.backward_net(torch.cat([xn, un, z], dim=-1))
        return self.renormalise(x_next - change)

    def state_input_index(self) -> torch.Tensor:
        """The state components the State Net sees, as indices (index_select needs no host sync, so
        the model stays capturable in a CUDA graph; boolean-mask indexing does not)."""
        return self._state_index

    def error_index(self) -> torch.Tensor:
        """The state components state_error measures as squared differences (all but a quaternion's),
        as indices (capturable, as state_input_index)."""
        return self._error_index

    def network_input(self, x: torch.Tensor, u: torch.Tensor, z: torch.Tensor, tau=None) -> torch.Tensor:
        """The State Net's input: the normalised state components it sees, the normalised action, z, and for a
        time-conditioned model tau (B, 1) (``step_input``)."""
        xn = ((x - self.x_mean) / self.x_std).index_select(-1, self.state_input_index())
        return torch.cat([xn, (u - self.u_mean) / self.u_std, z] + ([tau] if tau is not None else []), dim=-1)

    def network(self, x: torch.Tensor, u: torch.Tensor, z: torch.Tensor, tau=None) -> torch.Tensor:
        """The State Net in physical units: x_dot (node) or x_next - x (mlp)."""
        return self.out_mean + self.out_std * self.state_net(self.network_input(x, u, z, tau))

    def step_input(self, stride, x: torch.Tensor) -> torch.Tensor | None:
        """A time-conditioned State Net's step input tau = log2(stride) (B, 1) for a step of ``stride`` control
        steps (a number or a (B, 1) tensor); None for a model of the control step alone."""
        if not self.config.time_conditioned:
            return None
        stride = torch.as_tensor(stride, dtype=x.dtype, device=x.device)
        return torch.log2(stride).expand(x.shape[0], 1) if stride.dim() < 2 else torch.log2(stride)

    def check_stride(self, stride) -> None:
        """ConfigError unless this model can step ``stride`` control steps: any for a node, one for the discrete-time
        mlp (its network is the control step's change)."""
        if self.config.kind != "node" and (not isinstance(stride, (int, float)) or stride != 1):
            raise ConfigError(f"stride {stride}: a discrete-time mlp model steps one control step; expected 1")

    def step(self, x: torch.Tensor, u: torch.Tensor, z: torch.Tensor, network=None, stride=1.0) -> torch.Tensor:
        """x after ``stride`` control steps (a number, or (B, 1) per row) from x (B, nx) with u (B, nu) held and z (B,
        nz): the integrator over stride x dt (a time-conditioned model is told the step, ``step_input``; a fixed-dt
        node is only integrated further, the paper's mismatch); ``network``: another evaluation of ``self.network``
        (the same function; InferenceNetwork)."""
        network = network or self.network
        if self.config.kind == "node":
            tau = self.step_input(stride, x)
            x1 = INTEGRATORS[self.config.integrator](lambda s: network(s, u, z, tau), x, self.dt * stride)
        else:
            self.check_stride(stride)
            x1 = x + network(x, u, z)
        return self.renormalise(x1)

    def inference_network(self) -> InferenceNetwork:
        """``self.network`` for inference without autograd (the planner's torch rollouts)."""
        return InferenceNetwork(self)

    def renormalise(self, x: torch.Tensor) -> torch.Tensor:
        """The unit blocks (quaternion, heading) back to unit length."""
        for a, b in self.layout.unit_blocks():
            q = x[..., a:b]
            x = torch.cat([x[..., :a], q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12), x[..., b:]], dim=-1)
        return x

    def rollout(self, x0: torch.Tensor, u: torch.Tensor, z: torch.Tensor, stride=1.0) -> torch.Tensor:
        """Autoregressive prediction: x0 (B, nx), u (B, H, nu), z (B, H, nz) or (B, nz) -> (B, H, nx), every step
        ``stride`` control steps long (a number or (B, 1); ``step``)."""
        if z.dim() == 2:
            z = z.unsqueeze(1).expand(-1, u.shape[1], -1)
        out, x = [], x0
        for k in range(u.shape[1]):
            x = self.step(x, u[:, k], z[:, k], stride=stride)
            out.append(x)
        return torch.stack(out, dim=1)


def _tanh_(y: torch.Tensor) -> torch.Tensor:
    """tanh in place as 2 sigmoid(2 y) - 1 (the same function to 2e-7; about twice as fast as torch.tanh
    on the CPU, where the State Net's tanh costs as much as its matmuls)."""
    return y.mul_(2.0).sigmoid_().mul_(2.0).sub_(1.0)


ACTIVATIONS_INPLACE = {
    "tanh": _tanh_,
    "silu": lambda y: nn.functional.silu(y, inplace=True),
    "relu": torch.relu_,
    "elu": lambda y: nn.functional.elu(y, inplace=True),
}


class InferenceNetwork:
    """A model's ``network`` (the State Net in physical units) for inference without autograd: each
    layer one addmm, the activations in place (ACTIVATIONS_INPLACE). The layers are views of the model's
    parameters, so fine-tuning steps reach it. 1.3-1.5x the nn.Sequential's speed on 2 CPU cores at
    256-1024 rows (3 x 128, tanh)."""

    def __init__(self, model: ContextDynamics):
        self.model = model
        self.layers = [(m.weight.t(), m.bias) for m in model.state_net if isinstance(m, nn.Linear)]
        self.activation = ACTIVATIONS_INPLACE[model.config.activation]

    def __call__(self, x: torch.Tensor, u: torch.Tensor, z: torch.Tensor, tau=None) -> torch.Tensor:
        m = self.model
        y = m.network_input(x, u, z, tau)
        for i, (weight, bias) in enumerate(self.layers):
            y = torch.addmm(bias, y, weight)
            if i < len(self.layers) - 1:
                y = self.activation(y)
        return torch.addcmul(m.out_mean, m.out_std, y)


def state_error(model: ContextDynamics, pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-sample loss (..., ): squared error per state component in units of the training set's
    one-step change (so a one-step prediction that only knows the mean change scores about 1), with
    the attitude term 1 - (q . q_hat)^2 (~ |q - q_hat|^2, and it respects q ~ -q) in place of the
    quaternion components; averaged over the state's components."""
    total = torch.zeros(pred.shape[:-1], device=pred.device, dtype=pred.dtype)
    if model.layout.block("quaternion"):
        a, b = model.layout.block("quaternion")
        attitude = 1.0 - (pred[..., a:b] * target[..., a:b]).sum(-1) ** 2
        total = total + attitude / (model.delta_std[a:b] ** 2).mean()
    idx = model.error_index()
    d = (pred - target).index_select(-1, idx) / model.delta_std.index_select(0, idx)
    return (total + (d * d).sum(-1)) / model.nx
