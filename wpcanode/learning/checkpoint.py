"""Checkpoints: ``model.safetensors`` (weights and normalisers) + ``model.json`` (robot, architecture,
layout, dt, integrator, training data hash, phase, metrics, versions). No pickle; atomic writes;
loading rejects a corrupt, mismatched or foreign file with one line."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file

from .. import __version__
from ..core.config import ConfigError, UserError, from_dict, real_number
from ..core.fileio import as_json, atomic_write, read_format_json, sha256_file, write_json
from ..robot import Layout, get_robot
from .models import ContextDynamics, ModelConfig

FORMAT = "wpcanode-checkpoint"
FORMAT_VERSION = 2  # 2: the robot's name and the layout's named blocks
WEIGHTS, META = "model.safetensors", "model.json"


class CheckpointError(UserError):
    """A checkpoint is missing, corrupt, of another format, robot or architecture."""


OWN_KEYS = ("format", "format_version", "robot", "phase", "architecture", "layout", "dt_s", "integrator",
            "weights_sha256", "wpcanode_version", "torch_version")  # fmt: skip


PHASES = (1, 2)  # Phase 1: the environment encoder on privileged information; Phase 2: the adaptive module


def inherited(meta: dict) -> dict:
    """What a checkpoint made from another (online fine-tuning) keeps of that one's ``model.json``:
    everything save_checkpoint does not write anew (the action range, the data hashes, the training
    config and summary)."""
    return {k: v for k, v in meta.items() if k not in OWN_KEYS}


def weights_sha256(path: str | Path | None) -> str | None:
    """The weights' hash a checkpoint directory records (what names a model in a resumable job's
    fingerprint; load_checkpoint checks it against the file), or None: no checkpoint there."""
    if path is None:
        return None
    try:
        return read_format_json(Path(path) / META, FORMAT, FORMAT_VERSION, CheckpointError).get("weights_sha256")
    except (OSError, CheckpointError):
        return None


def check_weights(tensors: dict, where: str, scales: bool = True) -> None:
    """CheckpointError unless every floating tensor is finite (and with ``scales`` every normaliser
    scale, a ``*_std`` tensor, positive): what every writer of weights or data checks first."""
    for name, tensor in tensors.items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            bad = int((~torch.isfinite(tensor)).sum())
            raise CheckpointError(
                f"{where}: {name} holds {bad} NaN or inf values (a diverged training run?); expected finite values"
            )
        if scales and name.endswith("_std") and not bool((tensor > 0).all()):
            raise CheckpointError(f"{where}: {name} has a value <= 0; expected positive normaliser scales")


def save_checkpoint(out: str | Path, model: ContextDynamics, phase: int, robot: str, extra: dict | None = None) -> Path:
    """The checkpoint directory ``out`` (weights, then metadata, each written atomically); a model with
    non-finite weights is refused before anything is written."""
    out = Path(out)
    tensors = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    check_weights(tensors, f"{out}: not written")
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "robot": robot,
        "phase": phase,
        "architecture": dataclasses.asdict(model.config),
        "layout": model.layout.to_dict(),
        "dt_s": model.dt,
        "integrator": model.config.integrator,
        "wpcanode_version": __version__,
        "torch_version": torch.__version__,
        **(extra or {}),
    }
    check_meta(as_json(meta), f"{out}: not written", get_robot(robot))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / WEIGHTS, lambda p: save_file(tensors, str(p), metadata={"format": FORMAT}))
    write_json(out / META, {**meta, "weights_sha256": sha256_file(out / WEIGHTS)})
    return out


def check_meta(meta: dict, where: str, robot=None) -> tuple[ModelConfig, Layout]:
    """A checkpoint's metadata checked field by field, on load and before save_checkpoint writes
    anything: the architecture and layout (with ``robot``: its layout cut to the model's blocks), the
    phase (the integer 1 or 2), dt_s, the action range (nu finite numbers each). Returns (config, layout)."""
    try:
        config = from_dict(ModelConfig, meta["architecture"], "architecture")
        layout = Layout.from_dict(meta["layout"])
    except (ConfigError, KeyError, TypeError) as err:
        raise CheckpointError(f"{where}: {err}") from None
    phase = meta.get("phase")
    if type(phase) is not int or phase not in PHASES:
        raise CheckpointError(f"{where}: phase = {phase!r}; expected 1 or 2 (the integer)")
    if robot is not None:
        if meta.get("robot") != robot.name:
            raise CheckpointError(
                f"{where}: a model of the {meta.get('robot')!r} robot; expected one of {robot.name!r}"
            )
        kinds = [kind for kind, _, _ in layout.blocks]
        try:  # the robot's layout cut to the model's blocks, names and order included
            expected = robot.layout.select(kinds)
        except ConfigError as err:
            raise CheckpointError(f"{where}: {err}") from None
        for field in ("state", "action", "privileged", "blocks"):
            got, want = getattr(layout, field), getattr(expected, field)
            if got != want:
                raise CheckpointError(
                    f"{where}: layout {field} {list(got)}; expected the {robot.name} robot's {list(want)} "
                    f"(blocks {', '.join(kinds)})"
                )
    step = meta.get("dt_s")
    if not (real_number(step) and 0 < step < 1e3):
        raise CheckpointError(f"{where}: dt_s = {step!r}; expected a positive, finite control step in s")
    for key in ("action_low", "action_high"):
        bound = meta.get(key)
        if bound is not None and not (
            isinstance(bound, list) and len(bound) == layout.nu and all(map(real_number, bound))
        ):
            raise CheckpointError(
                f"{where}: {key} = {bound!r}; expected a list of {layout.nu} finite numbers, one per action"
            )
    return config, layout


def misfit_tensor(build, weights_path, extra_allowed: bool = False) -> str | None:
    """The first tensor in which the safetensors file ``weights_path`` and the module ``build()`` makes
    differ, as "NAME: STORED stored, EXPECTED expected", or None where they fit; the module is built on
    torch's meta device (no memory, whatever widths its architecture names) and the file's shapes are read
    from its header. ``extra_allowed``: the file may hold more tensors than the module's. Raises
    SafetensorError or OSError for a file that is not safetensors."""
    with torch.device("meta"):
        shapes = {k: tuple(v.shape) for k, v in build().state_dict().items()}
    with safe_open(str(weights_path), framework="pt") as f:
        stored = {k: tuple(f.get_slice(k).get_shape()) for k in f.keys() if not extra_allowed or k in shapes}
    names = sorted(set(stored) | set(shapes))
    wrong = [k for k in names if stored.get(k) != shapes.get(k)]
    return f"{wrong[0]}: {stored.get(wrong[0])} stored, {shapes.get(wrong[0])} expected" if wrong else None


def load_checkpoint(
    path: str | Path, robot=None, dt: float | None = None, device="cpu"
) -> tuple[ContextDynamics, dict]:
    """Load a checkpoint directory. With ``robot`` (a wpcanode.robot.Robot) given, reject one made for
    another robot or whose state is not part of the robot's; with ``dt``, one made for another rate."""
    path = Path(path)
    meta_path, weights_path = path / META, path / WEIGHTS
    for p in (meta_path, weights_path):
        if not p.exists():
            raise CheckpointError(f"{p}: missing; expected a checkpoint written by 'wpcanode train'")
    meta = read_format_json(meta_path, FORMAT, FORMAT_VERSION, CheckpointError)
    if sha256_file(weights_path) != meta.get("weights_sha256"):
        raise CheckpointError(f"{weights_path}: sha256 differs from {META}; the weights are corrupt or were replaced")
    config, layout = check_meta(meta, str(meta_path), robot)
    if dt is not None and abs(float(meta["dt_s"]) - dt) > 1e-12:
        raise CheckpointError(
            f"{meta_path}: dt_s = {meta['dt_s']}; expected {dt} (the model was trained at another control step)"
        )
    try:  # an architecture edited to huge widths is refused here, before anything is built
        wrong = misfit_tensor(lambda: ContextDynamics(config, layout, 1.0), weights_path)
    except (SafetensorError, OSError) as err:
        raise CheckpointError(f"{weights_path}: not a safetensors file ({err})") from None
    if wrong:
        raise CheckpointError(f"{weights_path}: weights do not fit the architecture in {META} (tensor {wrong})")
    model = ContextDynamics(config, layout, float(meta["dt_s"]))
    try:
        model.load_state_dict(load_file(str(weights_path)), strict=True)
    except (SafetensorError, RuntimeError, OSError) as err:
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(f"{weights_path}: weights do not fit the architecture in {META} ({first})") from None
    check_weights(model.state_dict(), str(weights_path))
    return model.to(device), meta
