"""Dataset collection and loading: round trip, trajectory consistency, independence from the
number of parallel worlds, and rejection of missing, corrupt or mismatched data."""

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
from safetensors.numpy import load_file, save_file

from wpcanode.collect import collect
from wpcanode.core.fileio import sha256_file
from wpcanode.learning.dataset import MANIFEST, DatasetError, load_dataset


@pytest.fixture(scope="module")
def dataset_dir(tmp_path_factory, scene):
    out = tmp_path_factory.mktemp("data") / "quad"
    collect(scene, out, worlds=16, trajectories=40, steps=50, context="train", seed=3, device="cpu", progress=False)
    return out


def test_round_trip_and_layout(dataset_dir, scene):
    d = load_dataset(dataset_dir)
    m = d.manifest
    assert len(d) == 40 * 50 == m["transitions"]
    assert m["dt_s"] == scene.simulation.dt and m["steps_per_trajectory"] == 50
    assert m["robot"] == "quadrotor" and d.robot == "quadrotor" and d.layout.nx == 13
    assert m["layout"]["state"] == [
        "px",
        "py",
        "pz",
        "vx",
        "vy",
        "vz",
        "qx",
        "qy",
        "qz",
        "qw",
        "rate_x",
        "rate_y",
        "rate_z",
    ]
    assert d.x.dtype == np.float32 and d.trajectory_id.dtype == np.int64
    np.testing.assert_array_equal(np.unique(d.trajectory_id), np.arange(40))
    np.testing.assert_array_equal(d.step, np.tile(np.arange(50), 40))
    # within a trajectory, x_next is the next x; the wind is constant per episode, in [-1, 1] N along x
    same = d.trajectory_id[1:] == d.trajectory_id[:-1]
    np.testing.assert_array_equal(d.x_next[:-1][same], d.x[1:][same])
    # the measured rates follow the commanded ones (rate loop): each step's change correlates with
    # the command's distance from the current rate (about 0.6 with the rate loop and motor lags)
    change, gap = d.x_next[:, 10:] - d.x[:, 10:], d.u[:, 1:] - d.x[:, 10:]
    assert all(np.corrcoef(change[:, i], gap[:, i])[0, 1] > 0.4 for i in range(3))
    for t in range(40):
        e = d.e[d.trajectory_id == t]
        assert np.all(e == e[0]) and -1 <= e[0, 0] <= 1 and np.all(e[:, 1:] == 0)
    np.testing.assert_allclose(np.linalg.norm(d.x[:, 6:10], axis=1), 1.0, atol=1e-5)
    lo, hi = np.array(m["random_actions"]["low"]), np.array(m["random_actions"]["high"])
    assert np.all(d.u >= lo - 1e-5) and np.all(d.u <= hi + 1e-5)


def test_data_do_not_depend_on_the_number_of_worlds(dataset_dir, scene, tmp_path):
    other = tmp_path / "other"
    collect(scene, other, worlds=7, trajectories=40, steps=50, context="train", seed=3, device="cpu", progress=False)
    a, b = load_dataset(dataset_dir), load_dataset(other)
    for key in ("x", "u", "x_next", "e", "trajectory_id", "step"):
        np.testing.assert_array_equal(getattr(a, key), getattr(b, key))


def test_shards_split_at_the_configured_size(scene, tmp_path):
    from wpcanode.robots.quadrotor.scene import load_scene

    small = load_scene(overrides=["collect.shard_transitions=300"])
    m = collect(small, tmp_path / "s", worlds=4, trajectories=20, steps=50, device="cpu", progress=False)
    assert len(m["shards"]) > 1 and sum(s["transitions"] for s in m["shards"]) == 1000
    assert len(load_dataset(tmp_path / "s")) == 1000


def copy(src, tmp_path):
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def test_missing_manifest_or_directory(dataset_dir, tmp_path):
    with pytest.raises(DatasetError, match="no such dataset directory"):
        load_dataset(tmp_path / "nowhere")
    d = copy(dataset_dir, tmp_path)
    (d / MANIFEST).unlink()
    with pytest.raises(DatasetError, match="manifest.json: missing"):
        load_dataset(d)


def test_corrupt_shard_is_rejected(dataset_dir, tmp_path):
    d = copy(dataset_dir, tmp_path)
    shard = d / "shard-00000.safetensors"
    raw = bytearray(shard.read_bytes())
    raw[-10] ^= 0xFF
    shard.write_bytes(bytes(raw))
    with pytest.raises(DatasetError, match="sha256 differs"):
        load_dataset(d)


def rewrite_shard(d, edit):
    shard = d / "shard-00000.safetensors"
    arrays = load_file(str(shard))
    edit(arrays)
    save_file(arrays, str(shard))
    manifest = json.loads((d / MANIFEST).read_text())
    manifest["shards"][0]["sha256"] = sha256_file(shard)
    (d / MANIFEST).write_text(json.dumps(manifest))


def test_nan_in_a_shard_is_rejected(dataset_dir, tmp_path):
    d = copy(dataset_dir, tmp_path)
    rewrite_shard(d, lambda a: a["x_next"].__setitem__((5, 2), np.nan))
    with pytest.raises(DatasetError, match=r"x_next\[5\] is not finite"):
        load_dataset(d)


def test_wrong_field_shape_is_rejected(dataset_dir, tmp_path):
    d = copy(dataset_dir, tmp_path)
    rewrite_shard(d, lambda a: a.__setitem__("u", a["u"][:, :3].copy()))
    with pytest.raises(DatasetError, match=r"u is float32\[2000, 3\]; expected float32\[2000, 4\]"):
        load_dataset(d)


def test_manifest_layout_mismatch_is_rejected(dataset_dir, tmp_path):
    d = copy(dataset_dir, tmp_path)
    manifest = json.loads((d / MANIFEST).read_text())
    manifest["layout"]["state"] = ["px", "py", "pz"]
    manifest["layout"]["blocks"] = [["position", 0, 3]]
    (d / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match=r"layout state \['px', 'py', 'pz'\]; expected the quadrotor robot's"):
        load_dataset(d)
    manifest["robot"] = "submarine"
    (d / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="--robot 'submarine': unknown robot"):
        load_dataset(d)
    del manifest["robot"]
    (d / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="robot = None; expected the name of the robot"):
        load_dataset(d)


def _edit_manifest(d, edit) -> None:
    manifest = json.loads((d / MANIFEST).read_text())
    edit(manifest)
    (d / MANIFEST).write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda m: m["shards"][0].__setitem__("file", "../../etc/passwd"), r"shards\[0\]: file = '../../etc/passwd'"),
        (lambda m: m["shards"][0].__setitem__("file", "/etc/passwd"), r"shards\[0\]: file = '/etc/passwd'"),
        (lambda m: m["shards"][0].__setitem__("file", ".."), r"shards\[0\]: file = '..'"),
        (lambda m: m["shards"][0].__setitem__("file", 7), r"shards\[0\]: file = 7; expected a file name"),
        (lambda m: m["shards"][0].__setitem__("sha256", None), r"shards\[0\]: sha256 = None; expected 64"),
        (lambda m: m["shards"][0].__setitem__("transitions", "10"), r"shards\[0\]: transitions = '10'"),
        (lambda m: m["shards"].__setitem__(0, "shard"), r"shards\[0\] = 'shard'; expected a table"),
        (lambda m: m.pop("dt_s"), "dt_s = missing; expected a positive control step"),
        (lambda m: m.__setitem__("dt_s", 0), "dt_s = 0; expected a positive control step"),
        (lambda m: m.__setitem__("dt_s", float("nan")), "dt_s = nan; expected a positive control step"),
        (lambda m: m.__setitem__("dt_s", True), "dt_s = True; expected a positive control step"),
        (
            lambda m: m.__setitem__("steps_per_trajectory", "50"),
            "steps_per_trajectory = '50'; expected an integer >= 1",
        ),
        (lambda m: m.pop("steps_per_trajectory"), "steps_per_trajectory = missing; expected an integer >= 1"),
        (lambda m: m.__setitem__("shards", {}), "shards = {}; expected a non-empty list"),
        (lambda m: m.__setitem__("transitions", 1.5), "transitions = 1.5; expected an integer >= 0"),
        (lambda m: m.__setitem__("random_actions", {"low": [0]}), "random_actions: high = missing; expected a list of"),
    ],
)
def test_a_manifest_cannot_reach_outside_or_mistype(dataset_dir, tmp_path, edit, message):
    """Shard paths stay inside the dataset directory; every field the readers use is type-checked
    with one line (before: KeyError, TypeError, ZeroDivisionError, or /etc/passwd read and hashed)."""
    d = copy(dataset_dir, tmp_path)
    _edit_manifest(d, edit)
    with pytest.raises(DatasetError, match=message) as err:
        load_dataset(d)
    assert "\n" not in str(err.value)


def test_a_shard_that_is_not_a_regular_file_is_refused(dataset_dir, tmp_path):
    """A shard replaced by a link to /dev/zero (which hung training) or by a directory."""
    d = copy(dataset_dir, tmp_path)
    shard = d / "shard-00000.safetensors"
    shard.unlink()
    shard.symlink_to("/dev/zero")
    with pytest.raises(DatasetError, match="not a regular file"):
        load_dataset(d)
    shard.unlink()
    shard.mkdir()
    with pytest.raises(DatasetError, match="not a regular file"):
        load_dataset(d)


def test_no_partial_output_on_failure(scene, tmp_path):
    out = tmp_path / "partial"
    with pytest.raises(Exception, match="--wind"):
        collect(scene, out, worlds=4, trajectories=8, context="gust", device="cpu", progress=False)
    assert not out.exists() and list(tmp_path.iterdir()) == []
    # an existing non-empty directory is never written into
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not an empty directory"):
        collect(scene, out, worlds=4, trajectories=8, device="cpu", progress=False)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_on_policy_data_fly_towards_the_goal_inside_the_collect_bounds(scene, tmp_path):
    """--policy mppi-oracle: with epsilon = 0 every action is the oracle MPPI's (clamped to the collect
    bounds), and the goal-task rounds close in on the goal; with epsilon = 1 every action is random."""
    low, high = scene.collect_action_bounds()
    small = replace(scene, mppi=replace(scene.mppi, num_samples=32))
    dist = {}
    for eps in (0.0, 1.0):
        m = collect(
            small,
            tmp_path / f"d{eps}",
            worlds=8,
            trajectories=8,
            steps=40,
            policy="mppi-oracle",
            epsilon=eps,
            device="cpu",
            progress=False,
        )
        assert m["policy"] == {"name": "mppi-oracle", "epsilon": eps, "model": None}
        d = load_dataset(tmp_path / f"d{eps}")
        assert np.all(d.u >= low - 1e-5) and np.all(d.u <= high + 1e-5)
        p = d.x_next[:, :3].reshape(-1, 40, 3)
        dist[eps] = (
            np.linalg.norm(p[:, -1] - scene.task.centre, axis=1).mean(),
            np.linalg.norm(d.x[::40, :3] - scene.task.centre, axis=1).mean(),
        )
    final, start = dist[0.0]
    assert final < 0.7 * start  # the planner flies to the goal (0.8 s from ~1 m away)
    assert dist[1.0][0] > final  # random actions do not
    with pytest.raises(Exception, match="--policy 'greedy': expected one of random, mppi-oracle"):
        collect(scene, tmp_path / "bad", worlds=2, trajectories=2, policy="greedy", device="cpu", progress=False)


def _edit_shard(d, key, row, columns, value):
    """Set ``key[row, columns]`` of the first shard to ``value`` and fix its hash in the manifest (the
    hash check is not what is tested)."""
    shard = d / "shard-00000.safetensors"
    arrays = load_file(str(shard))
    arrays[key][row, columns] = value
    save_file(arrays, str(shard), metadata={"format": "wpcanode-dataset"})
    _edit_manifest(d, lambda m: m["shards"][0].__setitem__("sha256", sha256_file(shard)))


@pytest.mark.parametrize(
    "key, columns, value, message",
    [
        (
            "x",
            0,
            1e30,
            r"x\[7\] px = 1e\+30; expected within the plausible range \[-20, 20\] \(1 of 2000 rows outside\)",
        ),
        ("x_next", 5, -500.0, r"x_next\[7\] vz = -500; expected within the plausible range \[-80.8999, 80.8999\]"),
        ("x", slice(6, 10), 0.0, r"x\[7\] qx/qy/qz/qw has length 0; expected a unit vector \(to 0.01\)"),
        ("x", slice(6, 10), 0.6, r"x\[7\] qx/qy/qz/qw has length 1.2; expected a unit vector"),
        ("x", 12, 1e4, r"x\[7\] rate_z = 10000; expected within the plausible range \[-100, 100\]"),
        ("e", 1, 3e38, r"e\[7\] wind_fy = 3e\+38; expected within the plausible range \[-48, 48\]"),
    ],
    ids=["position 1e30 m", "speed 500 m/s", "zero quaternion", "quaternion of length 1.2", "rate", "wind 3e38 N"],
)
def test_implausible_data_are_refused_on_load(dataset_dir, tmp_path, key, columns, value, message):
    """Finite but physically implausible values (issue 39, item 5): outside the robot's plausible
    ranges for the scene (Robot.data.plausible_ranges: the arena, the actuators' limits), or a quaternion
    that is not unit length; before, they trained silently."""
    d = copy(dataset_dir, tmp_path)
    _edit_shard(d, key, 7, columns, value)
    with pytest.raises(DatasetError, match=message) as err:
        load_dataset(d)
    assert "\n" not in str(err.value)


def test_the_plausible_ranges_are_the_collects_and_checked(dataset_dir, tmp_path, scene):
    """The manifest records the ranges it was collected with (the scene's); edited ranges must be
    [low, high] pairs of the layout's components; data written before they were recorded are checked
    against the robot's ranges in its default scene."""
    from wpcanode.robot import get_robot

    m = json.loads((dataset_dir / MANIFEST).read_text())
    robot = get_robot("quadrotor")
    assert m["plausible_ranges"] == {k: list(v) for k, v in robot.data.plausible_ranges(scene).items()}
    for edit, message in [
        (
            lambda m: m["plausible_ranges"].__setitem__("px", [1, -1]),
            r"plausible_ranges: px = \[1, -1\]; expected \[low",
        ),
        (lambda m: m["plausible_ranges"].__setitem__("px", "wide"), "plausible_ranges: px = 'wide'"),
        (lambda m: m["plausible_ranges"].__setitem__("altitude", [0, 1]), r"names \['altitude'\]; expected components"),
        (lambda m: m.__setitem__("plausible_ranges", [0, 1]), r"plausible_ranges = \[0, 1\]; expected a table"),
    ]:
        d = copy(dataset_dir, tmp_path / str(len(list(tmp_path.iterdir()))))
        _edit_manifest(d, edit)
        with pytest.raises(DatasetError, match=message):
            load_dataset(d)
    d = copy(dataset_dir, tmp_path / "old")
    _edit_manifest(d, lambda m: m.pop("plausible_ranges"))
    assert len(load_dataset(d)) == 2000
    _edit_shard(d, "x", 3, 2, 25.0)
    with pytest.raises(DatasetError, match=r"x\[3\] pz = 25; expected within the plausible range \[-20, 20\]"):
        load_dataset(d)


def test_implausible_data_are_not_written(scene, tmp_path):
    """On write: a collect whose contexts leave the plausible range (a wind of 60 N on a vehicle whose
    rotors give 24 N) stops at its first shard with one line and leaves no dataset."""
    out = tmp_path / "d"
    with pytest.raises(DatasetError, match=r"shard-00000.safetensors \(not written\): e\[0\] wind_fx = 60; expected"):
        collect(scene, out, worlds=4, trajectories=4, steps=5, context="alpha:60", device="cpu", progress=False)
    assert not out.exists() and not list((tmp_path / ".d.resume").glob("shard-*"))
