"""``wpcanode train``: a training config (model + phase settings), one dataset or several, a checkpoint
out. The datasets name their robot; the config is a path or a name in scenes/<robot>/train/.

Phase 1 builds the model, fits its normalisation on the training trajectories and trains g and f;
Phase 2 starts from a Phase 1 checkpoint (``--init``) and trains h. The end-to-end baselines
(model.context = cadm | meta) train in Phase 1 alone (wpcanode.learning.baselines). Every run
writes the checkpoint, ``metrics.jsonl`` (one line per epoch), ``summary.json`` (open-loop errors on the validation
trajectories for every latent mode the phase allows) and ``losses.png``, into a new directory that
appears only when complete. Under torchrun (``ranks``) the phases run data parallel
(wpcanode.training) and rank 0 alone writes the directory.
"""

from __future__ import annotations

import dataclasses
import time
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..core.config import ConfigError, apply_overrides, from_dict, load_toml
from ..core.distributed import Ranks, restarted
from ..core.fileio import sha256_file, staged_directory, write_json
from ..robot import Layout, Robot, get_robot, resolve_file
from .baselines import train_context
from .checkpoint import load_checkpoint, save_checkpoint
from .dataset import load_dataset
from .models import ContextDynamics, ModelConfig
from .resume import ResumeState
from .training import (
    PhaseConfig,
    Trajectories,
    fitted_model,
    jsonl_logger,
    open_loop_errors,
    split_by_trajectory,
    train_phase1,
    train_phase2,
    trajectories_from,
)


@dataclass(frozen=True)
class TrainConfig:
    model: ModelConfig = field(default_factory=ModelConfig)
    phase1: PhaseConfig = field(default_factory=PhaseConfig)
    phase2: PhaseConfig = field(default_factory=lambda: PhaseConfig(curriculum=((0, 1),)))


def load_train_config(robot: Robot, name_or_path: str | None = None, overrides: list[str] | None = None) -> TrainConfig:
    """A training config: a .toml path, or a name in scenes/<robot>/train (default: the robot's)."""
    p = resolve_file(robot.name, name_or_path or robot.data.default_train_config, "train", "training config")
    return from_dict(TrainConfig, apply_overrides(load_toml(p), overrides or []), p.name)


def model_layout(robot: Robot, config: ModelConfig) -> Layout:
    """The state a model of ``config`` sees: its blocks of the robot's layout (default: the robot's model blocks)."""
    return robot.layout.select(config.blocks or robot.model_blocks)


# The adaptive module's architecture (ModelConfig keys): Phase 2 may choose it anew.
ADAPTIVE_KEYS = (
    "history",
    "adaptive_channels",
    "adaptive_hidden",
    "adaptive_kernels",
    "adaptive_stride",
    "adaptive_position",
)


def with_adaptive(model: ContextDynamics, config: ModelConfig, seed: int) -> ContextDynamics:
    """``model`` with the adaptive module of ``config`` (initialised from ``seed``); the State Net,
    the encoder and the normalisation are ``model``'s."""
    torch.manual_seed(seed)
    fresh = ContextDynamics(config, model.layout, model.dt).to(model.x_mean.device)
    kept = {k: v for k, v in model.state_dict().items() if not k.startswith("adaptive.")}
    missing, unexpected = fresh.load_state_dict(kept, strict=False)
    assert not unexpected and all(k.startswith("adaptive.") for k in missing), (missing, unexpected)
    return fresh


def time_conditioned(model: ContextDynamics, strides: tuple[int, ...]) -> ContextDynamics:
    """A time-conditioned copy of a fixed-dt ``model`` for ``strides``: every weight and normaliser ``model``'s, the
    State Net's step input (its last input) with zero weights, so at any step it starts as ``model`` integrated over
    it (Phase 1 from a fixed-dt checkpoint, ``--init``: the paper's model fine-tuned on the longer steps)."""
    config = dataclasses.replace(model.config, strides=tuple(strides))
    fresh = ContextDynamics(config, model.layout, model.dt).to(model.x_mean.device)
    state = model.state_dict()
    first = state["state_net.0.weight"]
    state["state_net.0.weight"] = torch.cat([first, torch.zeros_like(first[:, :1])], dim=1)
    fresh.load_state_dict(state)
    return fresh


def run_training(
    phase: int,
    data: str | list[str],
    out: str,
    config: str | None = None,
    overrides: list[str] | None = None,
    init: str | None = None,
    device: str = "cpu",
    echo=print,
    progress: bool = False,
    ranks: Ranks | None = None,
    resume: bool = False,
) -> dict:
    """Phase 1 or 2 on one dataset or several of one robot (trained on together: e.g. Phase 2 on the
    Phase 1 data and on-policy rollouts); ``config`` names a training config of the datasets' robot
    (default its own). The run's state is saved after every epoch (wpcanode.learning.resume): with
    ``resume`` (or in a worker torchrun restarted) a run that was killed continues from it."""
    if phase not in (1, 2):
        raise ConfigError(f"--phase {phase!r}: expected 1 or 2")
    if phase == 2 and not init:
        raise ConfigError("--phase 2: expected --init DIR, the Phase 1 checkpoint whose f and g stay frozen")
    paths = [str(data)] if isinstance(data, (str, Path)) else [str(d) for d in data]
    if not paths:
        raise ConfigError("--data: expected at least one dataset directory")
    datasets = [load_dataset(p) for p in paths]
    robot = get_robot(datasets[0].robot)
    cfg = load_train_config(robot, config, overrides)
    if phase == 2 and cfg.model.context != "two-phase":
        raise ConfigError(
            f"--phase 2 with model.context = {cfg.model.context}: that model learns z end to end in one phase; "
            "expected --phase 1"
        )
    layout = model_layout(robot, cfg.model)
    dt = datasets[0].dt
    parts = []
    for p, d in zip(paths, datasets):
        if d.robot != robot.name or d.dt != dt:
            raise ConfigError(
                f"--data {p}: {d.robot!r} at dt {d.dt} s; expected the {robot.name!r} robot at dt {dt} s "
                f"(as {paths[0]})"
            )
        parts.append(trajectories_from(d, layout.columns_in(robot.layout)))
        if parts[-1].steps != parts[0].steps:
            raise ConfigError(
                f"--data {p}: {parts[-1].steps} steps per trajectory; expected {parts[0].steps} (as {paths[0]}): "
                "datasets train together with equal trajectory lengths"
            )
    traj = Trajectories(*(torch.cat([getattr(q, k) for q in parts]) for k in ("X", "U", "E"))).to(device)
    phase_cfg = cfg.phase1 if phase == 1 else cfg.phase2
    train, val = split_by_trajectory(traj, phase_cfg.val_fraction, phase_cfg.seed)
    if phase == 1:
        torch.manual_seed(phase_cfg.seed)
    if phase == 1 and init:
        base, init_meta = load_checkpoint(init, robot=robot, dt=dt, device=device)
        same = dataclasses.replace(cfg.model, strides=base.config.strides)
        if (
            init_meta["phase"] != 1
            or base.config.time_conditioned
            or not cfg.model.time_conditioned
            or (same != base.config or base.layout != layout)
        ):
            raise ConfigError(
                f"--phase 1 --init {init}: a phase {init_meta['phase']} checkpoint of strides "
                f"{list(base.config.strides)}; expected a fixed-dt Phase 1 checkpoint of this config's architecture "
                f"and model.strides other than [1] (a time-conditioned NODE fine-tuned from it)"
            )
        model = time_conditioned(base, cfg.model.strides)
    elif phase == 1:
        model = fitted_model(cfg.model, layout, dt, train)
    else:
        model, init_meta = load_checkpoint(init, robot=robot, dt=dt, device=device)
        if init_meta["phase"] != 1 or model.end_to_end:
            raise ConfigError(
                f"--init {init}: a phase {init_meta['phase']} {model.config.context} checkpoint; expected a Phase 1 "
                "two-phase checkpoint"
            )
        chosen = {}  # h's architecture is Phase 2's to choose; f's and g's are the --init checkpoint's
        for o in overrides or []:
            key = o.split("=", 1)[0].strip()
            name = key.removeprefix("model.")
            if not key.startswith("model.") or getattr(cfg.model, name, None) == getattr(model.config, name, None):
                continue
            if name not in ADAPTIVE_KEYS:
                raise ConfigError(
                    f"--set {o}: Phase 2 keeps the State Net and encoder of its --init checkpoint ({name} = "
                    f"{getattr(model.config, name, None)!r}); expected phase2.* keys or the adaptive module's "
                    f"({', '.join('model.' + k for k in ADAPTIVE_KEYS)})"
                )
            chosen[name] = getattr(cfg.model, name)
        if chosen:
            model = with_adaptive(model, dataclasses.replace(model.config, **chosen), phase_cfg.seed)
        if model.layout != layout:
            raise ConfigError(
                f"--init {init}: its state is {list(model.layout.state)}; expected {list(layout.state)} "
                "(model.blocks of this config)"
            )
    hashes = [sha256_file(Path(p) / "manifest.json") for p in paths]
    # transitions behind the model, each dataset counted once: Phase 1's and Phase 2's (the paper's
    # sample column: Phase 1's data + Phase 2's on-policy rollouts)
    seen = sum(len(d) for d in datasets)
    if phase == 2:
        known = init_meta.get("data_manifests_sha256") or [init_meta.get("data_manifest_sha256")]  # older: one
        seen = int(init_meta.get("summary", {}).get("training_transitions", 0))
        seen += sum(len(d) for d, h in zip(datasets, hashes) if h not in known)
    ranks = ranks or Ranks()
    writer = ranks.rank == 0
    identity = dataclasses.asdict(cfg)
    for part in ("phase1", "phase2"):  # how a step runs (eager or a CUDA graph) does not change the run
        identity[part].pop("step")
    state = ResumeState(out, {"phase": phase, "data_manifests_sha256": hashes, "train_config": identity, "init": init})
    if state.exists() and not (resume or restarted()):
        done = state.epochs_done()
        done = f" ({done} epochs done)" if done is not None else ""
        raise ConfigError(
            f"--out {out}: an interrupted run left its state in {state.path}{done}; "
            "expected --resume to continue it (or that directory removed)"
        )
    with staged_directory(out) if writer else nullcontext() as stage:
        log = (
            jsonl_logger(
                stage / "metrics.jsonl",
                lambda r: echo(_row_text(r)),
                stage / "tensorboard",
                phase_cfg.batches_per_epoch * phase_cfg.batch_size,
            )  # fmt: skip
            if writer
            else (lambda row: None)
        )
        t0 = time.perf_counter()
        try:
            trainer = train_phase2 if phase == 2 else train_context if model.end_to_end else train_phase1
            result = trainer(
                model, train, val, phase_cfg, log=log, progress=progress and writer, ranks=ranks, resume=state
            )
        finally:
            if writer:
                log.close()
        wall = time.perf_counter() - t0
        if not writer:
            return {
                "phase": phase,
                "best_val_loss": result["best_val_loss"],
                "epochs_run": result["epochs_run"],
                "train_wall_time_s": wall,
                "rank": ranks.rank,
            }
        if model.end_to_end:
            latents = ("adaptive",)
        else:
            latents = ("privileged", "fixed") if phase == 1 else ("privileged", "fixed", "adaptive")
        errors = {mode: open_loop_errors(model, val, latent=mode) for mode in latents}
        summary = {
            "phase": phase,
            "kind": cfg.model.kind,
            "train_trajectories": len(train),
            "val_trajectories": len(val),
            "best_val_loss": result["best_val_loss"],
            "epochs_run": result["epochs_run"],
            "train_wall_time_s": wall,
            "open_loop_errors": errors,
            "device": str(device),
            "data": paths,
            "data_manifests_sha256": hashes,
            "data_transitions": sum(len(d) for d in datasets),
            "training_transitions": seen,
            "processes": ranks.world,
            "robot": robot.name,
        }
        # the range the planner samples: every dataset's collect bounds together
        ranges = [d.manifest["random_actions"] for d in datasets if "random_actions" in d.manifest]
        low = np.min([r["low"] for r in ranges], axis=0).tolist() if ranges else None
        high = np.max([r["high"] for r in ranges], axis=0).tolist() if ranges else None
        save_checkpoint(
            stage,
            model,
            phase,
            robot.name,
            extra={
                "data_manifests_sha256": hashes,
                "init": init,
                "action_low": low,
                "action_high": high,
                "train_config": dataclasses.asdict(cfg),
                "summary": {k: v for k, v in summary.items() if k != "open_loop_errors"},
            },
        )
        write_json(stage / "summary.json", summary)
        plot_training(stage / "losses.png", result["history"], errors, f"Phase {phase} ({cfg.model.kind})")
    state.remove()  # the output is complete: nothing to resume
    echo(error_table(errors))
    return summary


def _row_text(r: dict) -> str:
    return (
        f"phase {r['phase']} epoch {r['epoch']:3d}  H={r['horizon']:<3d} lr={r['lr']:.2e}  "
        f"train {r['train_loss']:.4e}  val {r['val_loss']:.4e}  ({r['epoch_time_s']:.1f} s)"
    )


ERROR_COLUMNS = (
    ("position_m", "position (m)", ".4f"),
    ("attitude_deg", "attitude (deg)", ".3f"),
    ("heading_deg", "heading (deg)", ".3f"),
)


def error_table(errors: dict) -> str:
    """The open-loop errors per latent mode and horizon, one column per error the layout has."""
    present = {k for rows in errors.values() for row in rows.values() for k in row}
    columns = [c for c in ERROR_COLUMNS if c[0] in present]
    lines = [f"{'latent':<12}{'horizon':>8}" + "".join(f"{title:>16}" for _, title, _ in columns)]
    for mode, rows in errors.items():
        for h, row in rows.items():
            lines.append(f"{mode:<12}{h:>8}" + "".join(f"{row[key]:>16{fmt}}" for key, _, fmt in columns))
    return "\n".join(lines)


def plot_training(path: Path, history: list[dict], errors: dict, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ep = [r["epoch"] for r in history]
    ax[0].semilogy(ep, [r["train_loss"] for r in history], label="train")
    ax[0].semilogy(ep, [r["val_loss"] for r in history], label="validation")
    ax[0].set(xlabel="epoch", ylabel="loss", title="loss (horizon grows with the curriculum)")
    ax[0].legend()
    for mode, rows in errors.items():
        hs = [int(h) for h in rows]
        ax[1].plot(hs, [rows[str(h)].get("position_m", float("nan")) for h in hs], "o-", label=mode)
    ax[1].set(
        xlabel="prediction horizon (steps)",
        ylabel="position error (m)",
        title="open-loop error, validation",
        yscale="log",
    )
    ax[1].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
