"""Atomic file and directory writes, hashing and JSON output: nothing half-written is left behind."""

from __future__ import annotations

import contextlib
import glob
import hashlib
import json
import math
import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from .config import UserError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def atomic_write(path: str | Path, write: Callable[[Path], None]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, fsync it, then rename it over
    ``path``; on any error the temporary file is removed and ``path`` is untouched."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_leftovers(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".partial", dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        write(tmp_path)
        os.chmod(tmp_path, 0o666 & ~_umask())  # after writing: a writer may replace the file (safetensors does)
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
        _fsync_dir(path.parent)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise
    return path


def as_json(value: Any) -> Any:
    """``value`` as it reads back from a JSON file (tuples as lists, NaN as null): what a saved
    fingerprint is compared with."""
    return json.loads(json.dumps(json_safe(value)))


def json_safe(value: Any) -> Any:
    """NaN/inf are not JSON: write them as null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def write_json(path: str | Path, data: Any) -> Path:
    text = json.dumps(json_safe(data), indent=2, sort_keys=False) + "\n"
    return atomic_write(path, lambda p: p.write_text(text))


def check_output_file(path: str | Path | None, flag: str) -> None:
    """One line before the work, not after it: ``path`` (``flag``'s value; None: not asked for) must
    name a file that can be written, not a directory and not under a file."""
    if path is None:
        return
    p = Path(path)
    if p.is_dir():
        raise UserError(f"{flag} {path}: is a directory; expected a file path")
    parent = p.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise UserError(f"{flag} {path}: {parent} is not a writable directory; expected a path that can be written")


def require_new_directory(path: str | Path) -> None:
    """FileExistsError unless ``path`` is absent or an empty directory."""
    path = Path(path)
    if path.exists() and (not path.is_dir() or any(path.iterdir())):
        raise FileExistsError(f"{path}: exists and is not an empty directory; expected a new output directory")


def alive(pid: int) -> bool:
    """Whether process ``pid`` exists (on this host)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_leftovers(path: Path, log=None) -> list[Path]:
    """Remove what a killed run (kill -9, a lost machine) left beside ``path``: the hidden staging
    directories and temporary files ``.NAME.PID.*.partial`` of processes that no longer exist.
    Each removal is reported on stderr; stages of live processes are left alone."""
    removed = []
    for p in path.parent.glob(f".{glob.escape(path.name)}.*.partial"):
        pid = p.name[len(path.name) + 2 :].split(".", 1)[0]
        if not pid.isdigit() or alive(int(pid)):
            continue
        if p.is_dir():
            size = sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
            shutil.rmtree(p, ignore_errors=True)
        else:
            size = p.stat().st_size
            p.unlink(missing_ok=True)
        (log or (lambda text: print(text, file=sys.stderr)))(
            f"wpcanode: removed {p} ({size / 1e6:.1f} MB), left by process {pid} that ended before finishing"
        )
        removed.append(p)
    return removed


def resume_path(path: str | Path) -> Path:
    """Where a resumable job keeps its state beside ``path`` until ``path`` is complete: ``.NAME.resume``."""
    path = Path(path)
    return path.parent / f".{path.name}.resume"


@contextlib.contextmanager
def staged_directory(path: str | Path, resumable: bool = False) -> Iterator[Path]:
    """Build a directory under a temporary name beside ``path`` (``.NAME.PID.*.partial``) and rename
    it into place only when the block succeeds. ``path`` must not exist or be empty. On any error or
    interruption (Ctrl-C, SIGTERM) the stage is removed; one left by a killed process is removed by
    the next run (remove_leftovers). If ``path`` appeared while the block ran, the finished result is
    kept beside it and the error names where.

    resumable: the stage is ``resume_path(path)`` instead, which may hold an interrupted run's work
    for the block to continue, and is kept on any error or interruption."""
    path = Path(path)
    require_new_directory(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_leftovers(path)
    if resumable:
        stage = resume_path(path)
        stage.mkdir(exist_ok=True)
    else:
        stage = Path(tempfile.mkdtemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".partial", dir=path.parent))
    try:
        os.chmod(stage, 0o777 & ~_umask())
        yield stage
    except BaseException:
        if not resumable:
            shutil.rmtree(stage, ignore_errors=True)
        raise
    try:
        if path.exists():
            path.rmdir()  # an empty directory made meanwhile is replaced; anything else is not touched
        os.replace(stage, path)
    except OSError:
        kept = path.with_name(f"{path.name}.{time.strftime('%Y%m%d-%H%M%S')}.{os.getpid()}")
        os.replace(stage, kept)
        raise UserError(f"{path}: appeared while this run wrote it; nothing was overwritten, the result is in {kept}")
    _fsync_dir(path.parent)


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_format_json(path: Path, fmt: str, version: int, error: type[Exception]) -> dict:
    """Read a JSON file that names its format; raise ``error`` with one line if it is not JSON or
    is not (fmt, version)."""
    try:
        data = json.loads(Path(path).read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise error(f"{path}: not valid JSON ({err})") from None
    found = (data.get("format"), data.get("format_version")) if isinstance(data, dict) else (None, None)
    if found != (fmt, version):
        raise error(f"{path}: format {found[0]!r} version {found[1]!r}; expected {fmt!r} version {version}")
    return data
