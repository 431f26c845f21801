"""Online fine-tuning machinery (paper section IV-B): a bounded replay buffer on the device that
records every new (x, u, z, x_next), an update step that fine-tunes the dynamics on a mix of
replayed and offline transitions (against forgetting); ``OnlineLearning`` drives them in the closed
loop (``wpcanode eval --online``) with the epsilon choice between a random action and the planner's
(kernels/actions.py epsilon_policy_actions, shared with ``collect --policy mppi-oracle``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import warp as wp
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from ..core.config import ConfigError, check, positive, unit_interval
from ..core.fileio import atomic_write, staged_directory
from ..kernels import actions as action_kernels
from .checkpoint import CheckpointError, check_weights, inherited, save_checkpoint
from .models import ContextDynamics, state_error
from .training import Trajectories, sample_windows

REPLAY = "replay.safetensors"  # beside a checkpoint that online fine-tuning saved


class ReplayBuffer:
    """Ring buffer of ``capacity`` transitions: x (nx), u (nu), z (nz, the latent used when the
    transition was made), x_next (nx). Adding past capacity overwrites the oldest rows."""

    def __init__(self, capacity: int, nx: int, nu: int, nz: int, device="cpu"):
        if capacity < 1:
            raise ValueError(f"capacity = {capacity}: expected >= 1")
        self.capacity = capacity
        self.data = torch.zeros(capacity, 2 * nx + nu + nz, device=device)
        self.widths = (nx, nu, nz, nx)
        self.next = 0  # row the next transition goes to
        self.count = 0  # valid rows
        self.total = 0  # transitions ever added
        self.rejected = 0  # non-finite transitions refused

    def __len__(self) -> int:
        return self.count

    def add(self, x: torch.Tensor, u: torch.Tensor, z: torch.Tensor, x_next: torch.Tensor) -> None:
        """Append transitions; one with a NaN or inf anywhere (a world that blew up) is counted in
        ``rejected``, not kept: one such row would make every fine-tuning step NaN."""
        rows = torch.cat([x, u, z, x_next], dim=-1).reshape(-1, self.data.shape[1]).detach()
        finite = torch.isfinite(rows).all(dim=1)
        if not bool(finite.all()):
            self.rejected += int((~finite).sum())
            rows = rows[finite]
        n = rows.shape[0]
        self.total += n
        if n >= self.capacity:  # only the newest capacity rows survive
            rows, n = rows[-self.capacity :], self.capacity
        idx = (self.next + torch.arange(n, device=self.data.device)) % self.capacity
        self.data[idx] = rows.to(self.data.dtype)
        self.next = int((self.next + n) % self.capacity)
        self.count = min(self.capacity, self.count + n)

    def rows(self) -> torch.Tensor:
        """The valid rows, oldest first."""
        if self.count < self.capacity:
            return self.data[: self.count]
        return torch.roll(self.data, -self.next, dims=0)

    def save(self, path: Path) -> None:
        tensors = {"rows": self.rows().cpu().contiguous(), "total": torch.tensor([self.total])}
        check_weights(tensors, f"{path}: not written", scales=False)
        atomic_write(path, lambda p: save_file(tensors, str(p)))

    def load(self, path: Path) -> None:
        """Continue from a saved buffer (its newest ``capacity`` rows)."""
        try:
            saved = load_file(str(path))
            rows, total = saved["rows"], int(saved["total"][0])
        except (SafetensorError, KeyError, OSError) as err:
            raise CheckpointError(f"{path}: not a replay buffer of 'wpcanode eval --online-save' ({err})") from None
        if rows.ndim != 2 or rows.shape[1] != self.data.shape[1] or total < len(rows):
            raise CheckpointError(
                f"{path}: rows of width {tuple(rows.shape)[1:]}; expected {self.data.shape[1]} (x, u, z, x_next)"
            )
        if rows.is_floating_point() and not bool(torch.isfinite(rows).all()):
            bad = int((~torch.isfinite(rows).all(dim=1)).sum())
            raise CheckpointError(f"{path}: {bad} transitions hold NaN or inf values; expected finite transitions")
        self.add(*torch.split(rows.to(self.data.device), self.widths, dim=-1))
        self.total = total

    def sample(self, batch: int, generator: torch.Generator | None = None):
        if self.count == 0:
            raise ValueError("replay buffer is empty")
        i = torch.randint(0, self.count, (batch,), generator=generator).to(self.data.device)
        return torch.split(self.data[i], self.widths, dim=-1)


class OnlineFineTuner:
    """Gradient steps on the State Net with one-step prediction losses: ``replay_fraction`` of each
    batch from the replay buffer (z as recorded), the rest from the offline trajectories
    (z = g(e)), so the model adapts without forgetting what it learnt offline."""

    def __init__(
        self,
        model: ContextDynamics,
        offline: Trajectories | None,
        lr: float = 1e-4,
        batch: int = 1024,
        replay_fraction: float = 0.5,
        seed: int = 0,
    ):
        self.model, self.offline, self.batch = model, offline, batch
        self.replay_fraction = replay_fraction if offline is not None else 1.0
        self.opt = torch.optim.Adam(model.state_net.parameters(), lr=lr)
        self.generator = torch.Generator().manual_seed(seed)

    def update(self, replay: ReplayBuffer) -> float:
        model = self.model
        model.train()
        n_new = max(1, int(round(self.batch * self.replay_fraction)))
        x, u, z, x_next = replay.sample(n_new, self.generator)
        loss = state_error(model, model.step(x, u, z), x_next).mean() * n_new
        n_old = self.batch - n_new
        if n_old > 0:
            x0, uo, eo, target = sample_windows(self.offline, 1, n_old, self.generator)
            with torch.no_grad():
                zo = model.encode(eo[:, 0])
            loss = loss + state_error(model, model.step(x0, uo[:, 0], zo), target[:, 0]).mean() * n_old
        loss = loss / self.batch
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        return float(loss.detach())


@dataclass(frozen=True)
class OnlineConfig:
    epsilon: float = field(default=0.1, metadata=check(unit_interval, "probability of a random action per step"))
    every: int = field(default=10, metadata=check(positive, "control steps between fine-tuning updates"))
    updates: int = field(default=5, metadata=check(positive, "gradient steps per update"))
    lr: float = field(default=1e-4, metadata=check(positive))
    batch: int = field(default=512, metadata=check(positive))
    capacity: int = field(default=100_000, metadata=check(positive, "replay buffer transitions"))
    seed: int = 0
    save: str | None = None  # a new directory: the fine-tuned checkpoint and its replay buffer, after the episodes


class OnlineLearning:
    """Online fine-tuning in the closed loop of a learned MPPI controller (the paper's online dynamics
    learning): epsilon-random actions (inside the model's action range) in place of the planner's,
    every live world's (x, u, z, x_next) into the replay buffer, and ``updates`` gradient steps on the
    State Net every ``every`` control steps, after which the planner's rollouts use the new weights.
    Eager only (the updates are torch steps with host decisions)."""

    def __init__(self, ctrl, config: OnlineConfig, offline: Trajectories | None = None):
        self.ctrl, self.config = ctrl, config
        model, env = ctrl.model, ctrl.env
        if offline is not None and model.end_to_end:
            raise ConfigError(
                f"online fine-tuning of a {model.config.context} model: the offline batches need z = g(e), which it "
                "does not have; expected no offline data (replay only)"
            )
        dev = model.x_mean.device
        self.buffer = ReplayBuffer(config.capacity, model.nx, model.nu, model.nz, dev)
        self.tuner = OnlineFineTuner(
            model, offline, config.lr, config.batch, 1.0 if offline is None else 0.5, config.seed
        )
        self.low, self.high = ctrl.planner.u_low, ctrl.planner.u_high
        self.actions = wp.zeros((env.num_worlds, model.nu), dtype=float, device=env.device)
        self.step, self.updates, self.losses = 0, 0, []
        self.continued = (Path(ctrl.checkpoint) / REPLAY).is_file()  # a checkpoint this saved: its buffer goes on
        if self.continued:
            self.buffer.load(Path(ctrl.checkpoint) / REPLAY)
        self._total_at_start = self.buffer.total
        self.online_before = ctrl.meta.get("online", {}).get("online_flight_s", 0.0)
        ctrl.set_exploration(self.explore)

    def explore(self, planned: wp.array) -> wp.array:
        env = self.ctrl.env
        wp.launch(
            action_kernels.epsilon_policy_actions,
            dim=env.num_worlds,
            inputs=[self.low, self.high, self.config.epsilon, env.seed, 1_000_003 + self.step, planned],
            outputs=[self.actions],
            device=env.device,
        )
        return self.actions

    def record(self, x, u, z, x_next, live: np.ndarray) -> None:
        """One control step's transitions (torch tensors (E, .)); ``live``: worlds that were flying
        before and after it. Runs the fine-tuning updates when they are due."""
        keep = torch.as_tensor(live, device=x.device)
        self.buffer.add(x[keep], u[keep], z[keep], x_next[keep])
        self.step += 1
        if self.step % self.config.every == 0 and len(self.buffer):
            for _ in range(self.config.updates):
                self.losses.append(self.tuner.update(self.buffer))
            self.ctrl.model.eval()
            self.ctrl.planner.dynamics.refresh()
            self.updates += 1

    def summary(self) -> dict:
        return {
            "epsilon": self.config.epsilon,
            "updates": self.updates,
            "gradient_steps": len(self.losses),
            "transitions": self.buffer.total,  # ever recorded, the saved buffer's included
            "rejected_transitions": self.buffer.rejected,  # non-finite (a world that blew up), not recorded
            "online_flight_s": self.online_before + self.flight_s,  # world-seconds flown with learning on
            "continued_buffer": self.continued,
            "first_loss": self.losses[0] if self.losses else None,
            "last_loss": self.losses[-1] if self.losses else None,
        }

    @property
    def flight_s(self) -> float:
        """World-seconds of flight recorded in this run (its transitions x the control step)."""
        return (self.buffer.total - self._total_at_start) * self.ctrl.env.dt

    def save(self, out: str | Path) -> Path:
        """The fine-tuned model as a checkpoint of the same phase (what it inherited from its base,
        and the online summary) with the replay buffer beside it: ``eval --model OUT --online``
        continues from both."""
        from ..robot import get_robot

        ctrl = self.ctrl
        with staged_directory(out) as stage:
            extra = {**inherited(ctrl.meta), "online": {**self.summary(), "base_model": str(ctrl.checkpoint)}}
            save_checkpoint(stage, ctrl.model, ctrl.phase, get_robot(ctrl.env.scene.robot).name, extra=extra)
            self.buffer.save(stage / REPLAY)
        return Path(out)
