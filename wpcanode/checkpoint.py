"""Checkpoints: ``model.safetensors`` (weights and normalisers) + ``model.json`` (architecture,
layout, dt, integrator, training data hash, phase, metrics, versions). No pickle; atomic writes;
loading rejects a corrupt, mismatched or foreign file with one line."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from . import __version__
from .config import ConfigError, from_dict
from .fileio import atomic_write, read_format_json, sha256_file, write_json
from .models import ContextDynamics, Layout, ModelConfig

FORMAT = "wpcanode-checkpoint"
FORMAT_VERSION = 1
WEIGHTS, META = "model.safetensors", "model.json"


class CheckpointError(ValueError):
    """A checkpoint is missing, corrupt, of another format, robot or architecture."""


def save_checkpoint(out: str | Path, model: ContextDynamics, phase: int, extra: dict | None = None) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    atomic_write(out / WEIGHTS, lambda p: save_file(tensors, str(p), metadata={"format": FORMAT}))
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "phase": phase,
        "architecture": dataclasses.asdict(model.config),
        "layout": model.layout.to_dict(),
        "dt_s": model.dt,
        "integrator": model.config.integrator,
        "weights_sha256": sha256_file(out / WEIGHTS),
        "wpcanode_version": __version__,
        "torch_version": torch.__version__,
        **(extra or {}),
    }
    write_json(out / META, meta)
    return out


def load_checkpoint(path: str | Path, layout=None, dt: float | None = None, device="cpu") -> tuple[ContextDynamics, dict]:
    """Load a checkpoint directory; with ``layout`` / ``dt`` given, reject one made for another robot or
    rate. ``layout`` is a Layout or a function of the saved ModelConfig returning one (the expected
    layout can depend on the architecture, e.g. on ``body_rates``)."""
    path = Path(path)
    meta_path, weights_path = path / META, path / WEIGHTS
    for p in (meta_path, weights_path):
        if not p.exists():
            raise CheckpointError(f"{p}: missing; expected a checkpoint written by 'wpcanode train'")
    meta = read_format_json(meta_path, FORMAT, FORMAT_VERSION, CheckpointError)
    if sha256_file(weights_path) != meta.get("weights_sha256"):
        raise CheckpointError(f"{weights_path}: sha256 differs from {META}; the weights are corrupt or were replaced")
    try:
        config = from_dict(ModelConfig, meta["architecture"], f"{meta_path.name}: architecture")
        saved_layout = Layout.from_dict(meta["layout"])
    except (ConfigError, KeyError, TypeError) as err:
        raise CheckpointError(f"{meta_path}: {err}") from None
    if callable(layout):
        layout = layout(config)
    if layout is not None and saved_layout != layout:
        raise CheckpointError(f"{meta_path}: layout is state {list(saved_layout.state)}, action {list(saved_layout.action)}; "
                              f"expected state {list(layout.state)}, action {list(layout.action)} for this scene")
    if dt is not None and abs(float(meta["dt_s"]) - dt) > 1e-12:
        raise CheckpointError(f"{meta_path}: dt_s = {meta['dt_s']}; expected {dt} (the model was trained at another control step)")
    model = ContextDynamics(config, saved_layout, float(meta["dt_s"]))
    try:
        model.load_state_dict(load_file(str(weights_path)), strict=True)
    except (SafetensorError, RuntimeError, OSError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{weights_path}: weights do not fit the architecture in {META} ({first})") from None
    return model.to(device), meta
