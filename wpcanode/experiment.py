"""``wpcanode experiment --robot R``: a robot's paper table. Each robot declares it in
``robots/<r>/experiment.py``: ROWS (the rows it runs by default, the paper's comparison: name,
controller, the checkpoint directory name(s) it looks for under the models directory, or None),
EXTRA_ROWS (the others: the privileged context, the oracle MPPI, ...), ``run_experiment(robot, scene,
models, out, seeds=, device=, rows=, log=, ...)`` (the cells, their JSON, markdown and pictures) and ``summary_lines``.
This module picks the rows, finds their checkpoints and passes the options a robot's table takes."""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path
from types import ModuleType
from typing import Callable

from .core.config import ConfigError


def experiment_module(robot) -> ModuleType:
    """The robot's ``experiment`` module (beside its robot class); a one-line error if it has none."""
    package = type(robot).__module__.rpartition(".")[0]
    try:
        return importlib.import_module(f"{package}.experiment")
    except ModuleNotFoundError as err:
        if err.name != f"{package}.experiment":
            raise
        raise ConfigError(f"--robot {robot.name}: it declares no paper table ({package}.experiment)") from None


def find_checkpoint(models: Path, names) -> Path | None:
    """The first of ``names`` (a name or a sequence of them) under ``models`` that holds a model or a
    policy (model.json / policy.json), or None."""
    for name in (names,) if isinstance(names, str) else names:
        path = models / name
        if (path / "model.json").exists() or (path / "policy.json").exists():
            return path.resolve()
    return None


def split_rows(text: str) -> list[str]:
    """Row names from a comma-separated list; a comma inside parentheses belongs to its name
    ("Ours,Ours (Phase 1, privileged)" is two rows)."""
    names, depth, current = [], 0, ""
    for ch in text:
        depth += (ch == "(") - (ch == ")")
        if ch == "," and depth == 0:
            names.append(current.strip())
            current = ""
        else:
            current += ch
    return [n for n in names + [current.strip()] if n]


def select_rows(module: ModuleType, models: Path, names: list[str] | None, extra: bool, log: Callable = print) -> list:
    """(name, controller, checkpoint path or None) of the rows to run: ``names`` in the robot's order
    (each must exist and have its checkpoint), else its paper rows (+ EXTRA_ROWS when ``extra``) whose
    checkpoints are in ``models`` (the others named as skipped)."""
    declared = tuple(module.ROWS) + tuple(module.EXTRA_ROWS)
    known = [row[0] for row in declared]
    if names is not None:
        unknown = [n for n in names if n not in known]
        if unknown:
            raise ConfigError(f"--rows {', '.join(unknown)}: unknown; expected names among {', '.join(known)}")
        chosen = [row for row in declared if row[0] in names]
    else:
        chosen = list(module.ROWS) + (list(module.EXTRA_ROWS) if extra else [])
    rows = []
    for name, controller, checkpoint in chosen:
        path = find_checkpoint(models, checkpoint) if checkpoint else None
        if checkpoint and path is None:
            wanted = " or ".join(
                f"{models / n}/" for n in ((checkpoint,) if isinstance(checkpoint, str) else checkpoint)
            )
            if names is not None:
                raise ConfigError(f"--rows {name!r}: no checkpoint (model.json or policy.json) in {wanted}")
            log(f"skip {name}: no checkpoint in {wanted}")
            continue
        rows.append((name, controller, str(path) if path else None))
    if not rows:
        raise ConfigError(f"--models {models}: no checkpoint of any row; expected the robot's models directory")
    return rows


def run(
    robot,
    scene,
    models: Path,
    out: Path,
    rows: list,
    seeds: int,
    device,
    overrides=(),
    log: Callable = print,
    **options,
) -> dict:
    """The robot's run_experiment on ``rows``; ``overrides`` (the scene's --set, already applied) go to a
    table that records them, and each of ``options`` (pre_roll, resume) set away from its default to a
    table that takes it: one it does not take is a one-line error."""
    module = experiment_module(robot)
    if not options.get("resume") and (out / "experiment.json").exists():
        raise ConfigError(f"{out / 'experiment.json'} exists: expected a new --out (or --resume)")
    takes = inspect.signature(module.run_experiment).parameters
    for key, value in options.items():
        if key not in takes and value:
            flag = "--" + key.replace("_", "-")
            raise ConfigError(f"{flag}: the {robot.name} experiment does not take it; expected it left out")
    passed = {k: v for k, v in {**options, "overrides": tuple(overrides)}.items() if k in takes}
    return module.run_experiment(robot, scene, models, out, seeds=seeds, device=device, rows=rows, log=log, **passed)
