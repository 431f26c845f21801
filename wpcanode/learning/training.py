"""Two-phase training (paper section IV).

Phase 1 trains the environment encoder g and the State Net f end to end on (x, u, e, x') with
privileged e, under a horizon curriculum: the loss is the autoregressive H-step prediction error,
H growing from 1 to the final horizon on the configured schedule. Phase 2 freezes f and g and trains
the adaptive module h to regress z~ = h(history) onto z = g(e) with an MSE loss.

Validation is split by trajectory; the learning rate follows a cosine schedule; early stopping
watches the validation loss once the curriculum has reached its final horizon; seeds make runs
repeatable. Metrics go to a JSONL log, one line per epoch.

Data parallel under torchrun (``ranks``): every process draws the same global batch indices from the
same generator and evaluates its contiguous share of the batch; DistributedDataParallel averages the
gradients, and each share's loss is scaled so that the average is the gradient of the global batch's
mean loss. Validation is computed on every process alike, so early stopping agrees everywhere.
"""

from __future__ import annotations

import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from ..core.config import ConfigError, UserError, check, non_negative, open_unit_interval, positive
from ..core.distributed import Ranks
from ..core.fileio import json_safe
from ..core.progress import Progress
from ..core.seeds import seed_range
from .dataset import Dataset
from .models import ContextDynamics, state_error


@dataclass(frozen=True)
class PhaseConfig:
    epochs: int = field(default=30, metadata=check(positive))
    batch_size: int = field(default=4096, metadata=check(positive))
    lr: float = field(default=1e-3, metadata=check(positive))
    lr_min: float = field(default=1e-5, metadata=check(positive))
    weight_decay: float = field(default=0.0, metadata=check(non_negative))
    grad_clip: float = field(default=1.0, metadata=check(positive))
    batches_per_epoch: int = field(default=100, metadata=check(positive))
    val_fraction: float = field(default=0.1, metadata=check(open_unit_interval))
    patience: int = field(default=8, metadata=check(positive, "epochs without improvement at the final horizon"))
    seed: int = field(default=0, metadata=check(seed_range))
    # Phase 1: (first epoch, horizon) pairs, epochs ascending from 0, horizons ascending from 1.
    curriculum: tuple[tuple[int, int], ...] = ((0, 1), (3, 5), (6, 10), (10, 25))
    # How an optimiser step runs: "graph" (each horizon's step captured once in a CUDA graph and
    # replayed: one launch instead of hundreds; CUDA, one process), "eager", or "auto" (graph where it can).
    step: str = "auto"

    def __post_init__(self):
        if self.step not in ("auto", "eager", "graph"):
            raise ValueError(f"step = {self.step!r}: expected auto, eager or graph")
        c = self.curriculum
        if not c or c[0][0] != 0 or any(len(s) != 2 for s in c):
            raise ValueError(f"curriculum = {c!r}: expected [[0, H0], [epoch, H], ...] starting at epoch 0")
        if any(b[0] <= a[0] or b[1] < a[1] for a, b in zip(c, c[1:])) or c[0][1] < 1:
            raise ValueError(
                f"curriculum = {c!r}: expected epochs strictly and horizons weakly increasing, horizons >= 1"
            )

    def horizon(self, epoch: int) -> int:
        """The curriculum's prediction horizon at ``epoch``."""
        h = self.curriculum[0][1]
        for start, horizon in self.curriculum:
            if epoch >= start:
                h = horizon
        return h

    @property
    def final_horizon(self) -> int:
        return self.curriculum[-1][1]

    def lr_at(self, epoch: int, batch: int) -> float:
        progress = (epoch + batch / self.batches_per_epoch) / self.epochs
        return self.lr_min + 0.5 * (self.lr - self.lr_min) * (1.0 + math.cos(math.pi * min(progress, 1.0)))


@dataclass
class Trajectories:
    """Fixed-length trajectories as tensors: X (T, S + 1, nx), U (T, S, nu), E (T, S, ne)."""

    X: torch.Tensor
    U: torch.Tensor
    E: torch.Tensor
    _sums: torch.Tensor | None = field(default=None, repr=False)

    def action_sums(self) -> torch.Tensor:
        """(T, S + 1, nu): the actions' running sums from step 0 (float64; computed once), for mean actions."""
        if self._sums is None:
            zero = torch.zeros_like(self.U[:, :1], dtype=torch.float64)
            self._sums = torch.cat([zero, self.U.double().cumsum(1)], dim=1)
        return self._sums

    @property
    def steps(self) -> int:
        return self.U.shape[1]

    def __len__(self) -> int:
        return self.U.shape[0]

    def subset(self, index: torch.Tensor) -> "Trajectories":
        return Trajectories(self.X[index], self.U[index], self.E[index])

    def to(self, device) -> "Trajectories":
        return Trajectories(self.X.to(device), self.U.to(device), self.E.to(device))


def trajectories_from(data: Dataset, columns: np.ndarray | None = None) -> Trajectories:
    """The dataset's trajectories, with the state's ``columns`` (a model layout's Layout.columns_in
    the robot's; default all)."""
    s = int(data.manifest["steps_per_trajectory"])
    n = len(data) // s
    if n * s != len(data) or not np.all(data.step.reshape(n, s) == np.arange(s)):
        raise ConfigError("dataset: expected whole trajectories of steps_per_trajectory transitions, sorted by step")
    x_rows, next_rows = data.x, data.x_next
    if columns is not None:
        x_rows, next_rows = np.ascontiguousarray(x_rows[:, columns]), np.ascontiguousarray(next_rows[:, columns])
    x = torch.from_numpy(x_rows.reshape(n, s, -1))
    x_last = torch.from_numpy(next_rows.reshape(n, s, -1)[:, -1:])
    return Trajectories(
        torch.cat([x, x_last], dim=1),
        torch.from_numpy(data.u.reshape(n, s, -1)),
        torch.from_numpy(data.e.reshape(n, s, -1)),
    )


def fitted_model(config, layout, dt: float, train: Trajectories) -> ContextDynamics:
    """A new ContextDynamics on ``train``'s device with its normalisation fitted on ``train``."""
    model = ContextDynamics(config, layout, dt).to(train.X.device)
    s = train.steps
    model.fit_normalisation(
        train.X[:, :s].reshape(-1, model.nx),
        train.U.reshape(-1, model.nu),
        train.E.reshape(-1, model.ne),
        train.X[:, 1:].reshape(-1, model.nx),
    )
    return model


def split_by_trajectory(traj: Trajectories, val_fraction: float, seed: int) -> tuple[Trajectories, Trajectories]:
    g = torch.Generator().manual_seed(seed)
    perm = torch.randperm(len(traj), generator=g)
    n_val = max(1, int(round(val_fraction * len(traj)))) if val_fraction > 0 else 0
    if n_val >= len(traj):
        raise ConfigError(f"val_fraction = {val_fraction}: leaves no training trajectories out of {len(traj)}")
    return traj.subset(perm[n_val:]), traj.subset(perm[:n_val])


def _draw(traj: Trajectories, batch: int, g: torch.Generator, part: tuple[int, int] | None, first: int, stop: int):
    """A batch's trajectory indices t and steps in [first, stop), drawn on the CPU from ``g``; only
    the rows [start, stop) of ``part`` move to the device (every rank draws the whole batch alike)."""
    t = torch.randint(0, len(traj), (batch,), generator=g, device="cpu")
    s = torch.randint(first, stop, (batch,), generator=g, device="cpu")
    if part is not None:
        t, s = t[part[0] : part[1]], s[part[0] : part[1]]
    return t.to(traj.X.device), s.to(traj.X.device)


def _draw_strided(traj: Trajectories, horizon: int, batch: int, g: torch.Generator, part, strides: tuple[int, ...]):
    """A time-conditioned model's batch: trajectories t, a stride m per window (uniform over ``strides``) and a first
    step s where ``horizon`` steps of m fit (from 0 where they do not: its late steps are masked, strided_windows)."""
    t = torch.randint(0, len(traj), (batch,), generator=g, device="cpu")
    m = torch.tensor(strides, dtype=torch.long)[torch.randint(0, len(strides), (batch,), generator=g, device="cpu")]
    span = (traj.steps - m * horizon).clamp_min(0) + 1
    s = (torch.rand(batch, generator=g, device="cpu") * span).long().clamp_max(span - 1)
    if part is not None:
        t, s, m = t[part[0] : part[1]], s[part[0] : part[1]], m[part[0] : part[1]]
    return t.to(traj.X.device), s.to(traj.X.device), m.to(traj.X.device)


def windows(traj: Trajectories, horizon: int, t: torch.Tensor, s: torch.Tensor):
    """The windows of ``horizon`` steps of trajectories ``t`` from steps ``s``: x0 (B, nx),
    u (B, H, nu), e (B, H, ne), target (B, H, nx)."""
    k = s[:, None] + torch.arange(horizon, device=traj.X.device)[None]
    return traj.X[t, s], traj.U[t[:, None], k], traj.E[t[:, None], k], traj.X[t[:, None], k + 1]


def strided_windows(traj: Trajectories, horizon: int, t: torch.Tensor, s: torch.Tensor, m: torch.Tensor):
    """Windows of ``horizon`` model steps of m (B,) control steps each from steps s: x0 (B, nx), u (B, H, nu) the
    actions averaged over each model step (what a held action would be), e (B, H, ne) at each step's start, target
    (B, H, nx), valid (B, H) the steps that end inside the trajectory (the rest repeat its last state)."""
    steps = traj.steps
    start = s[:, None] + m[:, None] * torch.arange(horizon, device=s.device)[None]
    stop = (start + m[:, None]).clamp_max(steps)
    start = start.clamp_max(steps - 1)
    sums = traj.action_sums()
    u = (sums[t[:, None], stop] - sums[t[:, None], start]) / (stop - start)[..., None].to(sums.dtype)
    valid = (s[:, None] + m[:, None] * torch.arange(1, horizon + 1, device=s.device)[None]) <= steps
    return traj.X[t, s], u, traj.E[t[:, None], start], traj.X[t[:, None], stop], valid


def draw_windows(traj: Trajectories, horizon: int, batch: int, g: torch.Generator, part=None, strides=None):
    """A batch's (t, s) of random windows of ``horizon`` steps (``part``: as in _draw); with ``strides`` (a
    time-conditioned model's) (t, s, m), m each window's stride (_draw_strided)."""
    if strides is not None:
        return _draw_strided(traj, horizon, batch, g, part, strides)
    return _draw(traj, batch, g, part, 0, traj.steps - horizon + 1)


def sample_windows(
    traj: Trajectories, horizon: int, batch: int, g: torch.Generator, part: tuple[int, int] | None = None
):
    """Random windows of ``horizon`` steps (see ``windows``); ``part`` = [start, stop): only those
    windows of the batch (the same draws from ``g`` either way)."""
    return windows(traj, horizon, *draw_windows(traj, horizon, batch, g, part))


def history_windows(model: ContextDynamics, traj: Trajectories, t: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """(B, M, nx + nu) histories {(x_i, u_i)}_{i=k-M}^{k-1}; rows before the trajectory's start are
    filled with the training means (zeros after normalisation), or for a transition encoder
    (model.end_to_end) with the first state and the mean action (padding transitions without motion)."""
    m = model.config.history
    i = k[:, None] - m + torch.arange(m, device=k.device)[None]
    valid = (i >= 0)[..., None]
    ic = i.clamp_min(0)
    x, u = traj.X[t[:, None], ic], traj.U[t[:, None], ic]
    if not model.end_to_end:
        x = torch.where(valid, x, model.x_mean)
    return torch.cat([x, torch.where(valid, u, model.u_mean)], dim=-1)


@torch.no_grad()
def open_loop_errors(
    model: ContextDynamics,
    traj: Trajectories,
    horizons=(1, 10, 25, 50),
    latent: str = "privileged",
    start: int = 0,
    stride: int = 1,
) -> dict:
    """Open-loop prediction error from every trajectory's state at step ``start`` over the rest of it, in model steps
    of ``stride`` control steps (the actions averaged over each, z at each one's start: strided_windows); horizons
    in control steps (those a multiple of the stride).

    latent: "privileged" (z_k = g(e_k), Phase 1), "fixed" (z = g(e_0), the environment at the
    episode's first step: the Fixed NODE ablation) or "adaptive" (z_k = h(history up to k), Phase 2;
    start >= M gives it a full history). Returns the position error (m, mean over trajectories),
    the attitude (quaternion) or heading error (deg) and the state loss at each horizon that fits.
    """
    model.eval()
    n, s = len(traj), traj.steps
    if not 0 <= start < s:
        raise ConfigError(f"start = {start}: expected a step inside the trajectories' {s} steps")
    if latent == "privileged":
        z = model.encode(traj.E)
    elif latent == "fixed":
        z = model.encode(traj.E[:, :1]).expand(-1, s, -1)
    elif latent == "adaptive":
        t = torch.arange(n, device=traj.X.device).repeat_interleave(s)
        k = torch.arange(s, device=traj.X.device).repeat(n)
        z = model.adapt(history_windows(model, traj, t, k), traj.X[t, k]).reshape(n, s, -1)
    else:
        raise ConfigError(f"latent = {latent!r}: expected privileged, fixed or adaptive")
    if stride == 1:
        pred = model.rollout(traj.X[:, start], traj.U[:, start:], z[:, start:])
    else:
        steps = (s - start) // stride
        t, m = torch.arange(n, device=traj.X.device), torch.full((n,), stride, device=traj.X.device)
        x0, u, _, _, _ = strided_windows(traj, steps, t, torch.full_like(t, start), m)
        zs = z[:, start : start + steps * stride : stride]
        pred = model.rollout(x0, u.to(x0.dtype), zs, float(stride))
    s -= start
    out = {}
    for h in horizons:
        if h > s or h % stride:
            continue
        p, q = pred[:, h // stride - 1], traj.X[:, start + h]
        row = {}
        lay = model.layout
        if lay.block("position"):
            a, b = lay.block("position")
            row["position_m"] = float((p[:, a:b] - q[:, a:b]).norm(dim=-1).mean())
        if lay.block("quaternion"):
            a, b = lay.block("quaternion")
            dot = (p[:, a:b] * q[:, a:b]).sum(-1).abs().clamp(max=1.0)
            row["attitude_deg"] = float(torch.rad2deg(2 * torch.acos(dot)).mean())
        if lay.block("heading"):
            a, b = lay.block("heading")
            dot = (p[:, a:b] * q[:, a:b]).sum(-1).clamp(-1.0, 1.0)  # unit vectors: the angle between them
            row["heading_deg"] = float(torch.rad2deg(torch.acos(dot)).mean())
        row["state_loss"] = float(state_error(model, p, q).mean())
        out[str(h)] = row
    return out


class _BatchLoss(torch.nn.Module):
    """One batch's loss as a module's forward (what DistributedDataParallel wraps):
    ``loss(model, h, *index)`` of the batch's device index tensors."""

    def __init__(self, model: ContextDynamics, loss: Callable):
        super().__init__()
        self.model, self.loss = model, loss

    def forward(self, horizon: int, *index: torch.Tensor) -> torch.Tensor:
        return self.loss(self.model, horizon, *index)


def graph_step(cfg: PhaseConfig, device: torch.device, world: int) -> bool:
    """Whether ``cfg.step`` captures the optimiser step in a CUDA graph on this device and world."""
    can = device.type == "cuda" and world == 1
    if cfg.step == "graph" and not can:
        raise ConfigError(
            f"step = graph: needs a CUDA device and one process (here {device.type}, {world} processes); "
            "expected auto or eager"
        )
    return cfg.step == "graph" or (cfg.step == "auto" and can)


class OptimiserStep:
    """AdamW on ``params`` with gradient clipping, one batch per call: ``step(horizon, index, lr)``
    returns the batch loss (a device tensor). Eager, or with ``graph`` the step of each horizon
    (forward, backward, clipping, AdamW) is captured in a CUDA graph after ``WARM`` eager batches and
    replayed; the batch's index tensors (drawn on the host, as eagerly) are copied into the graph's
    inputs and the learning rate is a device tensor, so the schedule and the batches are those of
    the eager run."""

    WARM = 3

    def __init__(self, loss, params, cfg: PhaseConfig, graph: bool):
        self.loss, self.params, self.clip, self.graph = loss, params, cfg.grad_clip, graph
        dev = params[0].device
        lr = torch.tensor(cfg.lr, dtype=torch.float32, device=dev) if graph else cfg.lr
        self.opt = torch.optim.AdamW(params, lr=lr, weight_decay=cfg.weight_decay, capturable=graph)
        self.captured = None  # (horizon, graph, input index tensors, output loss)
        self.warm = (None, 0)  # (horizon, eager batches run at it)
        self.stream = torch.cuda.Stream(dev) if graph else None

    def _eager(self, horizon: int, index) -> torch.Tensor:
        loss = self.loss(horizon, *index)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.params, self.clip)
        self.opt.step()
        return loss

    def __call__(self, horizon: int, index, lr: float) -> torch.Tensor:
        for group in self.opt.param_groups:
            if self.graph:
                group["lr"].fill_(lr)
            else:
                group["lr"] = lr
        if not self.graph:
            return self._eager(horizon, index)
        if self.captured is None or self.captured[0] != horizon:
            self.captured = None  # the curriculum moved on: the old graph is never replayed again
            seen = self.warm[1] if self.warm[0] == horizon else 0
            if seen < self.WARM:  # warm-up on a side stream, as capture needs
                self.warm = (horizon, seen + 1)
                self.stream.wait_stream(torch.cuda.current_stream())
                with torch.cuda.stream(self.stream):
                    loss = self._eager(horizon, index)
                torch.cuda.current_stream().wait_stream(self.stream)
                return loss
            inputs = tuple(i.clone() for i in index)
            self.opt.zero_grad(set_to_none=True)  # the graph's backward allocates the gradients
            g = torch.cuda.CUDAGraph()
            with torch.cuda.graph(g):
                out = self._eager(horizon, inputs)
            self.captured = (horizon, g, inputs, out)
        _, g, inputs, out = self.captured
        for dst, src in zip(inputs, index):
            dst.copy_(src)
        g.replay()
        return out

    def state_dict(self) -> dict:
        """The optimiser's state with plain-number hyperparameters (what the resume files hold)."""
        sd = self.opt.state_dict()
        groups = [{k: float(v) if torch.is_tensor(v) else v for k, v in g.items()} for g in sd["param_groups"]]
        return {"state": sd["state"], "param_groups": groups}

    def load_state_dict(self, sd: dict) -> None:
        """Restores a state saved by either kind of step into this one's kind."""
        self.opt.load_state_dict(sd)
        for group in self.opt.param_groups:
            group["capturable"] = self.graph
            if self.graph:
                group["lr"] = torch.tensor(float(group["lr"]), dtype=torch.float32, device=self.params[0].device)
                for p in group["params"]:
                    st = self.opt.state.get(p, {})
                    if "step" in st:
                        st["step"] = st["step"].to(dtype=torch.float32, device=p.device)


class TrainingDiverged(UserError):
    """A loss became NaN or inf: the run stops and writes no checkpoint."""


def _loop(
    model,
    params,
    cfg: PhaseConfig,
    draw: Callable,
    batch_loss: Callable,
    val_loss: Callable,
    log: Callable,
    phase: int,
    progress: bool,
    ranks: Ranks,
    rng: torch.Generator,
    resume=None,
) -> dict:
    """The shared epoch loop: cosine LR, gradient clipping, early stopping at the final horizon,
    the best weights restored at the end; a progress bar over all batches on stderr. A batch is
    ``batch_loss(model, horizon, *draw(horizon))``: the draw (indices, on the host) apart from the
    loss, so the step can be a CUDA graph (``cfg.step``). With several ranks the batch loss runs
    through DistributedDataParallel (only ``params`` require gradients).
    ``resume`` (wpcanode.learning.resume.ResumeState): the loop's whole state is saved after every
    epoch and, when it holds one, restored first (weights, optimizer, the batch sampler ``rng``, the
    early-stopping bookkeeping), so a resumed run continues exactly as the uninterrupted one."""
    trained = {id(p) for p in params}
    frozen = [p for p in model.parameters() if p.requires_grad and id(p) not in trained]
    for p in frozen:  # DDP reduces every parameter that requires a gradient
        p.requires_grad_(False)
    step_loss = _BatchLoss(model, batch_loss)
    if ranks.world > 1:
        step_loss = torch.nn.parallel.DistributedDataParallel(step_loss, broadcast_buffers=False)
    try:
        return _epochs(model, params, cfg, draw, step_loss, val_loss, log, phase, progress, ranks, rng, resume)
    finally:
        for p in frozen:
            p.requires_grad_(True)


def _epochs(
    model,
    params,
    cfg: PhaseConfig,
    draw: Callable,
    step_loss,
    val_loss: Callable,
    log: Callable,
    phase: int,
    progress: bool,
    ranks: Ranks,
    rng: torch.Generator,
    resume,
) -> dict:
    step = OptimiserStep(step_loss, params, cfg, graph_step(cfg, params[0].device, ranks.world))
    best, best_state, since_best, history, first = math.inf, None, 0, [], 0
    saved = resume.restore(model, step, rng, cfg, phase) if resume is not None else None
    if saved is not None:
        best, best_state, since_best = saved["best"], saved["best_state"], saved["since_best"]
        history = saved["history"]
        first = history[-1]["epoch"] + 1
        for row in history:
            log(row)  # the new metrics file holds every epoch
    if progress and first < cfg.epochs and ranks.world == 1:
        _print_estimate(draw, step_loss, params, cfg, phase, first, rng)
    bar = Progress((cfg.epochs - first) * cfg.batches_per_epoch, f"phase {phase}", "batches", enabled=progress)
    last = first if saved is not None and saved["stopped"] else cfg.epochs  # a run that had stopped early ends here
    for epoch in range(first, last):
        horizon = cfg.horizon(epoch) if phase == 1 else 0
        model.train()
        t0, total = time.perf_counter(), torch.zeros(())
        for b in range(cfg.batches_per_epoch):
            loss = step(horizon, draw(horizon), cfg.lr_at(epoch, b))
            total = total + loss.detach()  # on the device: no host sync per batch
            bar.update()
        v = val_loss(horizon)
        if ranks.world > 1:  # each rank's loss is its share's part of the batch mean, scaled by the world size
            torch.distributed.all_reduce(total)
            total = total / ranks.world
        row = {
            "phase": phase,
            "epoch": epoch,
            "horizon": horizon,
            "lr": cfg.lr_at(epoch, cfg.batches_per_epoch),
            "train_loss": float(total) / cfg.batches_per_epoch,
            "val_loss": v,
            "epoch_time_s": time.perf_counter() - t0,
        }
        if not (math.isfinite(row["train_loss"]) and math.isfinite(v)):
            raise TrainingDiverged(
                f"phase {phase} epoch {epoch}: training loss {row['train_loss']}, validation loss {v} (diverged); "
                f"nothing was written; expected finite losses: try a lower lr (now {cfg.lr:g}) or check the data"
            )
        history.append(row)
        log(row)
        final_stage = phase == 2 or horizon == cfg.final_horizon
        if final_stage and v < best:
            best, since_best = v, 0
            best_state = {k: t.detach().clone() for k, t in model.state_dict().items()}
        elif final_stage:
            since_best += 1
        stopped = final_stage and since_best >= cfg.patience
        if resume is not None and ranks.rank == 0:
            resume.save(
                {"model": model.state_dict(), "optimizer": step.state_dict(), "rng": rng.get_state(), "best": best,
                 "best_state": best_state, "since_best": since_best, "history": history, "stopped": stopped}
            )  # fmt: skip
        if stopped:
            break
    if best_state is not None:
        model.load_state_dict(best_state)
    return {"best_val_loss": best, "epochs_run": len(history), "history": history}


def _print_estimate(draw, step_loss, params, cfg: PhaseConfig, phase: int, first: int, rng: torch.Generator) -> None:
    """Before the work, on stderr: the run's size and an upper bound of its time from two timed
    batches at the final horizon (forward and backward; the weights, gradients and the sampler's
    state are left as they were, so the run is the same with or without it)."""
    horizon = cfg.final_horizon if phase == 1 else 0
    state = rng.get_state()
    times = []
    for _ in range(3):  # the first one includes warm-up
        t0 = time.perf_counter()
        step_loss(horizon, *draw(horizon)).backward()
        for p in params:
            if p.grad is not None:
                float(p.grad.flatten()[0])  # the device's work done
                break
        times.append(time.perf_counter() - t0)
    for p in params:
        p.grad = None
    rng.set_state(state)
    batches = (cfg.epochs - first) * cfg.batches_per_epoch
    bound = min(times[1:]) * batches
    text = f"{bound / 3600:.1f} h" if bound >= 3600 else f"{bound / 60:.1f} min" if bound >= 60 else f"{bound:.0f} s"
    print(
        f"phase {phase}: {cfg.epochs - first} epochs x {cfg.batches_per_epoch} batches of {cfg.batch_size}, "
        f"at most about {text} here (a batch at the final horizon {horizon} takes {min(times[1:]):.3f} s)",
        file=sys.stderr,
        flush=True,
    )


def _share(ranks: Ranks, batch: int) -> tuple[tuple[int, int], float]:
    """This rank's windows of a batch and the factor that turns their mean loss into its part of the
    gradient DDP averages: world x share / batch."""
    start, stop = ranks.shard(batch)
    if stop == start:
        raise ConfigError(f"batch_size {batch}: expected at least one window per process ({ranks.world} processes)")
    return (start, stop), ranks.world * (stop - start) / batch


def train_windows(
    model: ContextDynamics,
    train: Trajectories,
    val: Trajectories,
    cfg: PhaseConfig,
    params: list,
    loss: Callable,
    log=print,
    progress: bool = False,
    ranks: Ranks | None = None,
    resume=None,
) -> dict:
    """The horizon-curriculum loop over random windows that Phase 1 and the end-to-end baselines
    share: ``loss(model, traj, horizon, index, training)`` is the mean loss of the windows ``index`` = (t, s) of
    ``traj`` ((t, s, m) for a time-conditioned model, draw_windows); validation uses fixed windows of ``val`` per
    horizon with training=False."""
    ranks = ranks or Ranks()
    if cfg.final_horizon > train.steps:
        raise ConfigError(
            f"phase1.curriculum: final horizon {cfg.final_horizon} exceeds the trajectories' {train.steps} steps"
        )
    g = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    part, scale = _share(ranks, cfg.batch_size)
    strides = tuple(model.config.strides) if model.config.time_conditioned else None

    def draw(horizon):
        return draw_windows(train, horizon, cfg.batch_size, g, part, strides)

    def batch_loss(m, horizon, *index):
        return scale * loss(m, train, horizon, index, True)

    vg = torch.Generator().manual_seed(cfg.seed + 1)
    val_windows = {
        h: draw_windows(val, h, min(cfg.batch_size, 8192), vg, None, strides)
        for h in {cfg.horizon(ep) for ep in range(cfg.epochs)}
    }

    @torch.no_grad()
    def val_loss(horizon):
        model.eval()
        return float(loss(model, val, horizon, val_windows[horizon], False))

    return _loop(model, params, cfg, draw, batch_loss, val_loss, log, 1, progress, ranks, g, resume)


def phase1_loss(m: ContextDynamics, traj: Trajectories, horizon: int, index, training: bool) -> torch.Tensor:
    """Phase 1's loss: the autoregressive H-step error from x0 with z = g(e_k); for a time-conditioned model's
    windows (t, s, m) of H steps of m control steps each, the mean over the steps inside the trajectories of the error
    over m^2: state_error measures in one-step changes, a step of m control steps changes the state ~m times as much
    (so every stride weighs alike; weighed as they come, the longest steps' errors drown the control step's)."""
    if len(index) == 3:
        x0, u, e, target, valid = strided_windows(traj, horizon, *index)
        err = state_error(m, m.rollout(x0, u.to(x0.dtype), m.encode(e), index[2][:, None].to(x0.dtype)), target)
        w = valid / index[2][:, None].to(err.dtype) ** 2  # each in units of its own step's change (m one-step ones)
        return (err * w).sum() / valid.sum()
    x0, u, e, target = windows(traj, horizon, *index)
    return state_error(m, m.rollout(x0, u, m.encode(e)), target).mean()


def train_phase1(
    model: ContextDynamics,
    train: Trajectories,
    val: Trajectories,
    cfg: PhaseConfig,
    log=print,
    progress: bool = False,
    ranks: Ranks | None = None,
    resume=None,
) -> dict:
    """Phase 1: g and f end to end with the horizon curriculum."""
    params = list(model.state_net.parameters()) + list(model.encoder.parameters())
    return train_windows(model, train, val, cfg, params, phase1_loss, log, progress, ranks, resume)


def latent_pairs(model: ContextDynamics, traj: Trajectories, t: torch.Tensor, k: torch.Tensor):
    """(history, z = g(e_k)) pairs of trajectories ``t`` at steps ``k``."""
    with torch.no_grad():
        z = model.encode(traj.E[t, k])
    return history_windows(model, traj, t, k), z


def latent_batch(
    model: ContextDynamics, traj: Trajectories, batch: int, g: torch.Generator, part: tuple[int, int] | None = None
):
    """Random (history, z = g(e_k)) pairs, k in [1, S - 1] (``part``: as in sample_windows)."""
    return latent_pairs(model, traj, *_draw(traj, batch, g, part, 1, traj.steps))


def train_phase2(
    model: ContextDynamics,
    train: Trajectories,
    val: Trajectories,
    cfg: PhaseConfig,
    log=print,
    progress: bool = False,
    ranks: Ranks | None = None,
    resume=None,
) -> dict:
    """Phase 2: f and g frozen; h regresses z~ onto z = g(e)."""
    if model.config.history > train.steps:
        raise ConfigError(
            f"model.history = {model.config.history}: longer than the data's {train.steps}-step trajectories; "
            f"expected at most {train.steps} (the rest of every history would be padding)"
        )
    ranks = ranks or Ranks()
    for p in list(model.state_net.parameters()) + list(model.encoder.parameters()):
        p.requires_grad_(False)
    g = torch.Generator().manual_seed(cfg.seed)
    torch.manual_seed(cfg.seed)
    params = list(model.adaptive.parameters())
    part, scale = _share(ranks, cfg.batch_size)

    def draw(_h):
        return _draw(train, cfg.batch_size, g, part, 1, train.steps)

    def batch_loss(m, _h, t, k):
        hist, z = latent_pairs(m, train, t, k)
        return scale * torch.nn.functional.mse_loss(m.adapt(hist, train.X[t, k]), z)

    vt, vk = _draw(val, min(cfg.batch_size, 8192), torch.Generator().manual_seed(cfg.seed + 1), None, 1, val.steps)
    val_hist, val_z = latent_pairs(model, val, vt, vk)

    @torch.no_grad()
    def val_loss(_h):
        model.eval()
        return float(torch.nn.functional.mse_loss(model.adapt(val_hist, val.X[vt, vk]), val_z))

    return _loop(model, params, cfg, draw, batch_loss, val_loss, log, 2, progress, ranks, g, resume)


def jsonl_logger(
    path,
    echo: Callable | None = None,
    tensorboard=None,
    samples_per_epoch: int = 0,
    tag: Callable[[dict], str] = lambda row: f"phase{row.get('phase', 0)}",
    step: str = "epoch",
) -> Callable:
    """A log function appending one JSON line per call (an epoch's row) to ``path`` (flushed each time);
    with ``tensorboard`` (a folder) and the tensorboard package installed, also each numeric field as the
    scalar ``<tag(row)>/<field>`` at the row's ``step`` there, the losses per curriculum stage (rows with a
    horizon) as ``<tag>/<loss>_h<H>``, and ``<tag>/samples_per_s`` (``samples_per_epoch`` / the epoch's time)."""
    fh = open(path, "a")
    board = None
    if tensorboard is not None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard not installed: metrics.jsonl alone
            pass
        else:
            board = SummaryWriter(str(tensorboard))

    def log(row: dict) -> None:
        fh.write(json.dumps(json_safe(row), allow_nan=False) + "\n")  # always valid JSON
        fh.flush()
        if board is not None:
            prefix, at = tag(row), int(row.get(step, 0))
            for key, value in row.items():
                if key not in ("phase", step) and isinstance(value, (int, float)) and not isinstance(value, bool):
                    board.add_scalar(f"{prefix}/{key}", value, at)
                    if key.endswith("_loss") and "horizon" in row:
                        board.add_scalar(f"{prefix}/{key}_h{row['horizon']}", value, at)
            if samples_per_epoch and row.get("epoch_time_s"):
                board.add_scalar(f"{prefix}/samples_per_s", samples_per_epoch / row["epoch_time_s"], at)
            board.flush()
        if echo:
            echo(row)

    def close() -> None:
        fh.close()
        if board is not None:
            board.close()

    log.close = close  # type: ignore[attr-defined]
    return log
