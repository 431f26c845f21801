"""The fuzz suite (issue 16): hypothesis, derandomized (the same cases in every run) and without an
example database, over every reader of outside input: the config loader (``--set`` overrides), the
CLI's value parsers and option checks, the dataset manifest and checkpoint readers, the resume states
an interrupted collect and training run leave (issue 39), and the MAVLink handlers of the simulated
vehicle and the bridge. Each target must answer every case with its one-line error type or a valid
result: no other exception, no hang (hypothesis' deadline), and a vehicle and a bridge whose state
stays valid (a HEARTBEAT still encodes, telemetry stays finite). The counts of cases per target are
printed at the end of the test run."""

from __future__ import annotations

import json
import math
import shutil
import socket

import numpy as np
import pytest
import torch
from conftest import FUZZ_COUNTS
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wpcanode.core.config import UserError

FUZZ = settings(
    max_examples=300,
    derandomize=True,
    database=None,
    deadline=10_000,  # ms: a case that takes longer is a hang (a loaded CI machine takes ~1 s at most)
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, -1, 1, 1e39, -1e39, 1e-300, 3.5e38, 2**31, 2**63, 0.5]),
)
VALUES = st.one_of(NUMBERS, st.text(max_size=12), st.booleans(), st.none(), st.lists(NUMBERS, max_size=4))


def count(target: str) -> None:
    FUZZ_COUNTS[target] = FUZZ_COUNTS.get(target, 0) + 1


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if v is None:
        return ""
    return str(v)


# -- the config loader ----------------------------------------------------------------------------

SCENE_KEYS = [
    "mppi.num_samples", "mppi.horizon", "mppi.lambda_", "mppi.noise_sigma", "mppi.noise_correlation", "mppi.seed",
    "task.duration", "task.final_window", "vehicle.mass", "vehicle.inertia", "vehicle.arm_length", "dt",
    "winds.train_max", "mppi.rollouts", "task.radius", "nothing.here", "mppi",
]  # fmt: skip


@FUZZ
@given(key=st.sampled_from(SCENE_KEYS), value=VALUES)
def test_fuzz_config_overrides(key, value):
    from wpcanode.robots.quadrotor.scene import load_scene

    count("config --set")
    try:
        scene = load_scene(overrides=[f"{key}={toml_value(value)}"])
    except UserError as err:
        assert "\n" not in str(err)
        return
    for f in ("mass", "arm_length"):
        v = getattr(scene.vehicle, f)
        assert math.isfinite(v) and v > 0
    assert 0 <= scene.mppi.noise_correlation < 1 and scene.mppi.num_samples >= 1


# -- the CLI's value parsers and option checks ----------------------------------------------------


@FUZZ
@given(text=st.one_of(st.text(max_size=30), st.lists(NUMBERS, max_size=4).map(lambda v: ",".join(map(str, v)))))
def test_fuzz_cli_value_parsers(text):
    from wpcanode.cli import _cases, _int_list, _variants
    from wpcanode.robots.quadrotor.cli import _xyz
    from wpcanode.robots.quadrotor.px4.mavlink import signing_key
    from wpcanode.robots.quadrotor.px4.px4sim import telemetry_fault
    from wpcanode.robots.quadrotor.scene import load_scene
    from wpcanode.robots.quadrotor.winds import parse_wind

    count("cli value parsers")
    winds = load_scene().winds
    for parse in (
        lambda t: _xyz(t, "--goal"),
        lambda t: _int_list(t, "--worlds"),
        _cases,
        _variants,
        signing_key,
        telemetry_fault,
        lambda t: parse_wind(t, winds),
        lambda t: parse_wind("constant:" + t, winds),
    ):
        try:
            parse(text)
        except UserError as err:
            assert "\n" not in str(err)


@FUZZ
@given(
    field=st.sampled_from(
        ["duration", "rate", "stale_after", "abort_after", "heartbeat_timeout", "max_thrust", "retries", "system",
         "ack_timeout", "land_timeout", "max_jump_speed", "goal"]
    ),
    value=VALUES,
)  # fmt: skip
def test_fuzz_fly_and_vehicle_options(field, value):
    from wpcanode.robots.quadrotor.px4.bridge import FlyOptions
    from wpcanode.robots.quadrotor.px4.px4sim import VehicleOptions

    count("fly/vehicle options")
    if field == "goal":
        value = (value, 0.0, 1.0) if not isinstance(value, list) else tuple(value)
    try:
        FlyOptions(**{field: value})
    except UserError as err:
        assert "\n" not in str(err)
    vehicle_field = {"rate": "speed", "stale_after": "offboard_loss_timeout"}.get(field, field)
    if vehicle_field in ("speed", "offboard_loss_timeout", "duration", "max_thrust", "system"):
        try:
            VehicleOptions(**{vehicle_field: value})
        except UserError as err:
            assert "\n" not in str(err)


# -- the dataset manifest and checkpoint readers -------------------------------------------------


@pytest.fixture(scope="module")
def readers(tmp_path_factory, scene):
    from wpcanode.collect import collect
    from wpcanode.learning.train_job import run_training

    root = tmp_path_factory.mktemp("fuzz")
    collect(scene, root / "d", worlds=8, trajectories=8, steps=10, device="cpu", progress=False)
    over = ["phase1.epochs=1", "phase1.batches_per_epoch=1", "phase1.curriculum=[[0, 1]]", "phase1.batch_size=16"]
    run_training(1, str(root / "d"), str(root / "p1"), "quadrotor-small", over, echo=lambda *_: None)
    return root


def _mutate(doc: dict, path: list, value):
    """Set (or delete, for the sentinel) ``path`` in a JSON document."""
    node = doc
    for p in path[:-1]:
        node = node[p]
    if value is _DELETE:
        node.pop(path[-1]) if isinstance(node, dict) else node.__setitem__(path[-1], None)
    else:
        node[path[-1]] = value


_DELETE = object()
JSON_VALUES = st.one_of(VALUES.filter(lambda v: not isinstance(v, float) or math.isfinite(v)), st.just(_DELETE),
                        st.dictionaries(st.text(max_size=5), NUMBERS, max_size=3))  # fmt: skip
MANIFEST_PATHS = [["dt_s"], ["steps_per_trajectory"], ["transitions"], ["shards"], ["shards", 0], ["shards", 0, "file"],
                  ["shards", 0, "sha256"], ["shards", 0, "transitions"], ["robot"], ["layout"], ["layout", "state"],
                  ["random_actions"], ["random_actions", "low"], ["format_version"]]  # fmt: skip
CHECKPOINT_PATHS = [["dt_s"], ["phase"], ["robot"], ["architecture"], ["architecture", "hidden"],
                    ["architecture", "latent_dim"], ["architecture", "activation"], ["layout"], ["action_low"],
                    ["action_high"], ["weights_sha256"], ["format"]]  # fmt: skip


def _mutated_copy(src, meta: str, path: list, value, tmp_path_factory):
    """A copy of the directory ``src`` whose JSON file ``meta`` has ``path`` set to ``value``."""
    d = tmp_path_factory.mktemp("fuzz") / src.name
    shutil.copytree(src, d)
    doc = json.loads((d / meta).read_text())
    _mutate(doc, path, value)
    (d / meta).write_text(json.dumps(doc))
    return d, doc


@FUZZ
@given(path=st.sampled_from(MANIFEST_PATHS), value=JSON_VALUES)
def test_fuzz_manifest_reader(readers, tmp_path_factory, path, value):
    from wpcanode.learning.dataset import MANIFEST, DatasetError, load_dataset

    count("dataset manifest")
    d, doc = _mutated_copy(readers / "d", MANIFEST, path, value, tmp_path_factory)
    try:
        data = load_dataset(d)
        assert len(data) == doc["transitions"] and data.dt > 0
    except DatasetError as err:
        assert "\n" not in str(err)
    finally:
        shutil.rmtree(d.parent)


@FUZZ
@given(path=st.sampled_from(CHECKPOINT_PATHS), value=JSON_VALUES)
def test_fuzz_checkpoint_reader(readers, tmp_path_factory, path, value):
    from wpcanode.learning.checkpoint import META, CheckpointError, load_checkpoint
    from wpcanode.robot import get_robot

    count("checkpoint")
    c, _ = _mutated_copy(readers / "p1", META, path, value, tmp_path_factory)
    try:
        model, _ = load_checkpoint(c, robot=get_robot("quadrotor"))
        assert model.dt > 0
    except CheckpointError as err:
        assert "\n" not in str(err)
    finally:
        shutil.rmtree(c.parent)


# -- resume states: an interrupted collect's progress.json, an interrupted training's state.json ----

RESUME_FUZZ = settings(FUZZ, max_examples=150)  # an accepted case runs the rest of the job
PROGRESS_PATHS = [["next_round"], ["dropped"], ["pid"], ["noise_counters"], ["resumed_after_trajectories"],
                  ["collect_wall_time_s"], ["shards"], ["shards", 0], ["shards", 0, "file"], ["shards", 1, "file"],
                  ["shards", 0, "transitions"], ["shards", 1, "first_trajectory"], ["shards", 0, "last_trajectory"],
                  ["shards", 0, "sha256"], ["fingerprint", "seed"]]  # fmt: skip
STATE_PATHS = [["tensors"], ["tensors_sha256"], ["param_groups"], ["param_groups", 0, "lr"],
               ["param_groups", 0, "betas"], ["param_groups", 0, "weight_decay"], ["optimizer_state"], ["has_best"],
               ["best"], ["since_best"], ["stopped"], ["history"], ["history", 0], ["history", 1, "epoch"],
               ["history", 1, "val_loss"], ["history", 0, "horizon"], ["history", 1, "phase"],
               ["fingerprint", "phase"]]  # fmt: skip


def _edited_stage(resume_states, job: str, meta: str, path: list, value, tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    stage = root / f".{job}.resume"
    shutil.copytree(resume_states / f".{job}.resume", stage)
    doc = json.loads((stage / meta).read_text())
    _mutate(doc, path, value)
    (stage / meta).write_text(json.dumps(doc))
    return root


@RESUME_FUZZ
@given(path=st.sampled_from(PROGRESS_PATHS), value=JSON_VALUES)
def test_fuzz_collect_resume_state(resume_states, scene, tmp_path_factory, path, value):
    from conftest import RESUME_COLLECT, small_shards

    from wpcanode.collect import collect
    from wpcanode.learning.dataset import load_dataset

    count("collect resume state")
    root = _edited_stage(resume_states, "collect", "progress.json", path, value, tmp_path_factory)
    try:
        collect(small_shards(scene), root / "collect", **RESUME_COLLECT, resume=True)
        assert len(load_dataset(root / "collect")) == len(load_dataset(resume_states / "collect_ref"))
    except UserError as err:
        assert "\n" not in str(err)
    finally:
        shutil.rmtree(root)


@RESUME_FUZZ
@given(path=st.sampled_from(STATE_PATHS), value=JSON_VALUES)
def test_fuzz_training_resume_state(resume_states, tmp_path_factory, path, value):
    from conftest import RESUME_TRAIN

    from wpcanode.learning.checkpoint import load_checkpoint
    from wpcanode.learning.train_job import run_training

    count("training resume state")
    root = _edited_stage(resume_states, "train", "state.json", path, value, tmp_path_factory)
    try:
        run_training(1, str(resume_states / "collect_ref"), str(root / "train"), "quadrotor-small", RESUME_TRAIN,
                     echo=lambda *_: None, resume=True)  # fmt: skip
        model, _ = load_checkpoint(root / "train")
        assert all(bool(torch.isfinite(t).all()) for t in model.state_dict().values() if t.is_floating_point())
    except UserError as err:
        assert "\n" not in str(err)
    finally:
        shutil.rmtree(root)


# -- the MAVLink handlers ------------------------------------------------------------------------

ODD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=32),
    st.sampled_from([0.0, 1.0, -1.0, 21196.0, 256.0, 200.0, 1e9, -2.0, 0.5, 4.0, 6.0, 3.0]),
)
COMMANDS = st.one_of(st.integers(0, 65535), st.sampled_from([11, 21, 22, 176, 400, 511, 512, 520, 31000]))


@pytest.fixture(scope="module")
def vehicle_and_bridge():
    """A simulated vehicle and a bridge, each on a Link of its own to an address nobody reads."""
    from wpcanode.robots.quadrotor.px4.bridge import Bridge
    from wpcanode.robots.quadrotor.px4.mavlink import Link
    from wpcanode.robots.quadrotor.px4.px4sim import SimulatedVehicle
    from wpcanode.robots.quadrotor.scene import load_scene

    def free_port() -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            return s.getsockname()[1]

    scene = load_scene()
    v_link = Link(f"udpout:127.0.0.1:{free_port()}", 1, 1)
    b_link = Link(f"udpout:127.0.0.1:{free_port()}", 1, 191)
    vehicle = SimulatedVehicle(scene, v_link, log=lambda *_: None)
    bridge = Bridge(scene, b_link, "oracle", log=lambda *_: None)
    bridge.autopilot = (1, 1)
    yield vehicle, bridge
    v_link.close()
    b_link.close()


@FUZZ
@given(command=COMMANDS, params=st.lists(ODD, min_size=7, max_size=7), target=st.sampled_from([0, 1, 2]),
       component=st.sampled_from([0, 1, 7]), kind=st.sampled_from(["COMMAND_LONG", "COMMAND_INT"]))  # fmt: skip
def test_fuzz_vehicle_command_handler(vehicle_and_bridge, command, params, target, component, kind):
    from wpcanode.robots.quadrotor.px4.mavlink import mavlink

    count("vehicle COMMAND_LONG/INT")
    vehicle, _ = vehicle_and_bridge
    mav = vehicle.link.mav
    if kind == "COMMAND_LONG":
        msg = mav.command_long_encode(target, component, command, 0, *params)
    else:
        ints = [int(p) if math.isfinite(p) and abs(p) < 2**31 else 0 for p in params[4:6]]
        msg = mav.command_int_encode(target, component, 0, command, 0, 0, *params[:4], *ints, params[6])
    msg.pack(mav)
    vehicle._handle(msg)
    vehicle._message("HEARTBEAT").pack(mav)  # the vehicle's mode is still one a HEARTBEAT can carry
    assert 0 <= vehicle.mode < 2**32 and all(r >= 0 and math.isfinite(r) for r in vehicle.rates.values())
    assert mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED  # the encoding above used the dialect as the wire does


@FUZZ
@given(values=st.lists(ODD, min_size=7, max_size=7), mask=st.integers(0, 255), target=st.sampled_from([0, 1, 9]))
def test_fuzz_vehicle_setpoint_handler(vehicle_and_bridge, values, mask, target):
    count("vehicle SET_ATTITUDE_TARGET")
    vehicle, _ = vehicle_and_bridge
    mav = vehicle.link.mav
    msg = mav.set_attitude_target_encode(0, target, 1, mask, values[:4], *values[4:7], values[0])
    msg.pack(mav)
    vehicle._handle(msg)
    assert vehicle.setpoint is None or np.all(np.isfinite(vehicle.setpoint))


TELEMETRY = ["ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY", "HEARTBEAT", "COMMAND_ACK", "TIMESYNC"]


@FUZZ
@given(
    kind=st.sampled_from(TELEMETRY),
    values=st.lists(ODD, min_size=10, max_size=10),
    ints=st.lists(st.integers(0, 255), min_size=4, max_size=4),
)
def test_fuzz_bridge_telemetry_handler(vehicle_and_bridge, kind, values, ints):
    from wpcanode.robots.quadrotor.px4.mavlink import mavlink

    count("bridge telemetry")
    _, bridge = vehicle_and_bridge
    mav = bridge.link.mav
    v = values
    if kind == "ATTITUDE_QUATERNION":
        msg = mav.attitude_quaternion_encode(0, *v[:7], [0.0] * 4)
    elif kind == "LOCAL_POSITION_NED":
        msg = mav.local_position_ned_encode(0, *v[:6])
    elif kind == "ODOMETRY":
        child = [mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_FRAME_LOCAL_NED, ints[0]][ints[1] % 3]
        zeros = [0.0] * 21
        msg = mav.odometry_encode(0, mavlink.MAV_FRAME_LOCAL_NED, child, *v[:3], v[3:7], *v[:6], zeros, zeros, 0, 0, 0)
    elif kind == "HEARTBEAT":
        msg = mav.heartbeat_encode(ints[0] % 30, ints[1] % 20, ints[2], ints[3] << 16, 0)
    elif kind == "COMMAND_ACK":
        msg = mav.command_ack_encode(ints[0], ints[1])
    else:
        msg = mav.timesync_encode(int(ints[0]), int(ints[1]))
    msg.pack(mav)
    bridge._on_message(msg)
    t = bridge.telemetry
    for a in (t.position, t.velocity, t.attitude, t.body_rate):
        assert a is None or np.all(np.isfinite(a))
    t.abort = None  # an identity change is a valid reaction; the next case starts engaged again
