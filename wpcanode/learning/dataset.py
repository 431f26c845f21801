"""The transition dataset format of any robot (``wpcanode.collect`` writes it): fixed-length
trajectories of E parallel worlds as safetensors shards with a JSON manifest (no pickle), and reading
them back checked.

Each shard holds, per transition: x (N, nx) the robot's observed state (its Layout), u (N, nu),
x_next (N, nx), e (N, ne), trajectory_id (N,) int64 and step (N,) int32, sorted by (trajectory,
step). The manifest records the robot, its layout, dt, the scene, the context, seeds and every
shard's sha256."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file

from ..core.config import ConfigError, UserError, real_number
from ..core.fileio import (
    read_format_json,
    sha256_file,
)
from ..core.schema import SHA256, check_fields, integer, list_of, number
from ..robot import Layout, get_robot

FORMAT = "wpcanode-dataset"
FORMAT_VERSION = 2  # 2: any robot; x is the robot's whole observed state (the quadrotor's body rates included)
MANIFEST = "manifest.json"
PROGRESS = "progress.json"  # an interrupted collect's state in its .OUT.resume/ stage
POLICIES = ("random", "mppi-oracle", "mppi")
UNIT_TOLERANCE = 0.01  # |length - 1| a unit block (quaternion, heading) of a dataset's states may have


def fields(layout: Layout) -> dict[str, tuple[type, int | None]]:
    """Every shard's arrays: name -> (dtype, width or None for a column)."""
    return {
        "x": (np.float32, layout.nx),
        "u": (np.float32, layout.nu),
        "x_next": (np.float32, layout.nx),
        "e": (np.float32, layout.ne),
        "trajectory_id": (np.int64, None),
        "step": (np.int32, None),
    }


class DatasetError(UserError):
    """A dataset directory is missing, incomplete, corrupt or of another layout."""


@dataclass
class Dataset:
    manifest: dict
    x: np.ndarray
    u: np.ndarray
    x_next: np.ndarray
    e: np.ndarray
    trajectory_id: np.ndarray
    step: np.ndarray

    @property
    def dt(self) -> float:
        return float(self.manifest["dt_s"])

    @property
    def robot(self) -> str:
        return self.manifest["robot"]

    @property
    def layout(self) -> Layout:
        return Layout.from_dict(self.manifest["layout"])

    def __len__(self) -> int:
        return len(self.x)


def check_plausible(arrays: dict, layout: Layout, ranges: dict, where: str) -> None:
    """DatasetError unless every value is finite, every component of x, x_next and e that ``ranges``
    names is inside its range (Robot.data.plausible_ranges) and every unit block of x and x_next has unit
    length (to UNIT_TOLERANCE): the first row outside, its value, the range and how many rows are outside."""
    for key, a in arrays.items():
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            row = int(np.argwhere(~np.isfinite(a))[0][0])
            raise DatasetError(f"{where}: {key}[{row}] is not finite; expected finite values")
    for key, names in (("x", layout.state), ("x_next", layout.state), ("e", layout.privileged)):
        a = arrays[key]
        for c, name in enumerate(names):
            if name in ranges:
                lo, hi = ranges[name]
                bad = (a[:, c] < lo) | (a[:, c] > hi)
                if bad.any():
                    row = int(np.argmax(bad))
                    raise DatasetError(
                        f"{where}: {key}[{row}] {name} = {a[row, c]:.6g}; expected within the plausible range "
                        f"[{lo:g}, {hi:g}] ({int(bad.sum())} of {len(a)} rows outside)"
                    )
        for start, stop in layout.unit_blocks() if key != "e" else ():
            length = np.linalg.norm(a[:, start:stop].astype(np.float64), axis=1)
            bad = np.abs(length - 1) > UNIT_TOLERANCE
            if bad.any():
                row = int(np.argmax(bad))
                raise DatasetError(
                    f"{where}: {key}[{row}] {'/'.join(names[start:stop])} has length {length[row]:.6g}; expected a "
                    f"unit vector (to {UNIT_TOLERANCE:g}) ({int(bad.sum())} of {len(a)} rows outside)"
                )


def read_shard(spath: Path, shard: dict, spec: dict, verify: bool = True, advice: str = "") -> dict[str, np.ndarray]:
    """One shard's arrays, checked against its entry (``shard``: sha256 when ``verify``, transitions)
    and the fields ``spec``: a regular file (no link), each field present, of its dtype and shape
    (check_plausible checks the values). ``advice`` ends each error."""
    if spath.is_symlink() or not spath.is_file():
        raise DatasetError(
            f"{spath}: missing or not a regular file; expected a shard written by 'wpcanode collect'{advice}"
        )
    if verify and sha256_file(spath) != shard["sha256"]:
        raise DatasetError(f"{spath}: sha256 differs from the one recorded; the file is corrupt or was changed{advice}")
    try:
        arrays = load_file(str(spath))
    except (SafetensorError, OSError, ValueError) as err:
        raise DatasetError(f"{spath}: not a readable safetensors file ({err}){advice}") from None
    n = shard["transitions"]
    for key, (dtype, width) in spec.items():
        if key not in arrays:
            raise DatasetError(f"{spath}: field {key!r} missing{advice}")
        a = arrays[key]
        shape = (n,) if width is None else (n, width)
        if a.dtype != dtype or a.shape != shape:
            raise DatasetError(
                f"{spath}: {key} is {a.dtype}{list(a.shape)}; expected {np.dtype(dtype)}{list(shape)}{advice}"
            )
    return arrays


def read_manifest(path: str | Path) -> dict:
    path = Path(path)
    mpath = path / MANIFEST
    if not path.is_dir():
        raise DatasetError(f"{path}: no such dataset directory")
    if not mpath.exists():
        raise DatasetError(f"{mpath}: missing; expected a dataset written by 'wpcanode collect'")
    manifest = read_format_json(mpath, FORMAT, FORMAT_VERSION, DatasetError)
    if not isinstance(manifest.get("robot"), str):
        raise DatasetError(
            f"{mpath}: robot = {manifest.get('robot')!r}; expected the name of the robot the data are of"
        )
    try:
        robot = get_robot(manifest["robot"])
        layout = Layout.from_dict(manifest.get("layout", {}))
    except ConfigError as err:
        raise DatasetError(f"{mpath}: {err}") from None
    if layout != robot.layout:
        raise DatasetError(
            f"{mpath}: layout state {list(layout.state)}; expected the {robot.name} robot's {list(robot.layout.state)}"
        )
    _check_fields(mpath, manifest)
    return manifest


PLAIN_NAME = (lambda v: isinstance(v, str) and v not in ("", ".", "..") and Path(v).name == v,
              "a file name inside the dataset directory")  # fmt: skip


def _check_fields(mpath: Path, manifest: dict) -> None:
    """Every manifest field the readers use, type- and range-checked, and every shard confined to
    the dataset directory: a plain file name (no directory part, no '..', not absolute) of a
    regular file, so a manifest cannot make training read /etc/passwd or hang on /dev/zero."""
    check_fields(manifest, {
        "dt_s": (lambda v: real_number(v) and 0 < v < 1e3, "a positive control step in s"),
        "steps_per_trajectory": integer(1),
        "transitions": integer(0),
        "shards": (lambda v: isinstance(v, list) and len(v) >= 1, "a non-empty list of shards"),
    }, str(mpath), DatasetError)  # fmt: skip
    ranges = manifest.get("plausible_ranges")
    if ranges is not None:
        layout = Layout.from_dict(manifest["layout"])
        names = set(layout.state) | set(layout.privileged)
        pair = (lambda v: isinstance(v, list) and len(v) == 2 and all(map(real_number, v)) and v[0] <= v[1],
                "[low, high], finite numbers, low <= high")  # fmt: skip
        check_fields(ranges, dict.fromkeys(ranges, pair), f"{mpath}: plausible_ranges", DatasetError)
        if not set(ranges) <= names:
            raise DatasetError(
                f"{mpath}: plausible_ranges names {sorted(set(ranges) - names)}; expected components of the layout"
            )
    actions = manifest.get("random_actions")
    if actions is not None:
        bounds = list_of(number())
        check_fields(actions, {"low": bounds, "high": bounds}, f"{mpath}: random_actions", DatasetError)
    for i, shard in enumerate(manifest["shards"]):
        check_fields(shard, {"file": PLAIN_NAME, "sha256": SHA256, "transitions": integer(0)}, f"{mpath}: shards[{i}]",
                     DatasetError)  # fmt: skip
        spath = mpath.parent / shard["file"]
        if spath.is_symlink() or (spath.exists() and not spath.is_file()):
            raise DatasetError(f"{spath}: not a regular file; expected a shard written by 'wpcanode collect'")


def manifest_ranges(manifest: dict) -> dict[str, tuple[float, float]]:
    """The plausible ranges a dataset is checked against: the ones it was collected with (checked by
    read_manifest), or for data written before they were recorded the robot's in its default scene."""
    if "plausible_ranges" in manifest:
        return {name: tuple(r) for name, r in manifest["plausible_ranges"].items()}
    robot = get_robot(manifest["robot"])
    return robot.data.plausible_ranges(robot.load_scene())


def load_dataset(path: str | Path, verify: bool = True) -> Dataset:
    """Read and check a dataset directory: manifest, shard hashes (``verify``), field shapes and
    dtypes, finite values, counts. Any problem raises DatasetError naming the file and field."""
    path = Path(path)
    manifest = read_manifest(path)
    spec = fields(Layout.from_dict(manifest["layout"]))
    parts: dict[str, list[np.ndarray]] = {k: [] for k in spec}
    layout = Layout.from_dict(manifest["layout"])
    ranges = manifest_ranges(manifest)
    for shard in manifest.get("shards", []):
        arrays = read_shard(path / shard["file"], shard, spec, verify)
        check_plausible(arrays, layout, ranges, str(path / shard["file"]))
        for key in spec:
            parts[key].append(arrays[key])
    if not parts["x"]:
        raise DatasetError(f"{path / MANIFEST}: lists no shards")
    data = {k: np.concatenate(v) for k, v in parts.items()}
    if len(data["x"]) != manifest.get("transitions"):
        raise DatasetError(
            f"{path / MANIFEST}: transitions = {manifest.get('transitions')}; the shards hold {len(data['x'])}"
        )
    return Dataset(manifest=manifest, **data)
