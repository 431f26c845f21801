"""The MAVLink bridge against the PX4-like simulated vehicle over real loopback UDP sockets (each
test on its own free port, bounded in time, nothing sent off the machine): frames, handshake,
engage, PX4's offboard rules, failsafes, hover flights with the oracle planner (also with 10 %
packet loss), the .tlog, signing, Ctrl-C."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from mavlink_helpers import fake_autopilot, finish, free_port, read_tlog, vehicle, warm_kernels  # noqa: F401 (fixture)

from wpcanode.cli import main
from wpcanode.robots.quadrotor.px4 import frames
from wpcanode.robots.quadrotor.px4.bridge import Bridge, FlyOptions, OffboardLost, run_fly
from wpcanode.robots.quadrotor.px4.mavlink import (
    PX4_MAIN,
    Faults,
    Link,
    LinkError,
    ThrustMap,
    mavlink,
    px4_mode,
    px4_mode_name,
)
from wpcanode.robots.quadrotor.scene import load_scene

# -- frames and maps ------------------------------------------------------------------------------


def random_quaternions(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def test_attitude_round_trip_and_vectors_agree_across_frames():
    for q in random_quaternions(50):
        q_ned = frames.attitude_enu_flu_to_ned_frd(q)
        back = frames.attitude_ned_frd_to_enu_flu(q_ned)
        assert abs(abs(np.dot(back, q)) - 1.0) < 1e-12  # the same rotation (q ~ -q)
        v_flu = np.array([0.3, -1.2, 0.7])
        world_enu = frames.quat_xyzw_to_matrix(q) @ v_flu
        w, x, y, z = q_ned
        world_ned = frames.quat_xyzw_to_matrix([x, y, z, w]) @ frames.body_vector_flu_to_frd(v_flu)
        np.testing.assert_allclose(frames.world_vector_ned_to_enu(world_ned), world_enu, atol=1e-12)


def test_known_attitudes():
    # Engine identity: body x forward points east -> PX4 yaw +90 deg (north -> east), level.
    w, x, y, z = frames.attitude_enu_flu_to_ned_frd([0.0, 0.0, 0.0, 1.0])
    yaw = np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    assert yaw == pytest.approx(90.0) and abs(x) < 1e-12 and abs(y) < 1e-12
    # Facing north in ENU (yaw +90 deg about up) is PX4's identity attitude.
    s = np.sqrt(0.5)
    np.testing.assert_allclose(np.abs(frames.attitude_enu_flu_to_ned_frd([0.0, 0.0, s, s])), [1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(frames.world_vector_enu_to_ned([1.0, 2.0, 3.0]), [2.0, 1.0, -3.0])
    np.testing.assert_allclose(frames.body_vector_flu_to_frd([0.1, 0.2, 0.3]), [0.1, -0.2, -0.3])


def test_thrust_map_is_its_own_inverse_and_bounded():
    m = ThrustMap(20.0)
    for t in (0.0, 3.3, 9.81, 20.0):
        assert m.newtons(m.normalised(t)) == pytest.approx(t)
    assert m.normalised(25.0) == 1.0 and m.normalised(-1.0) == 0.0
    with pytest.raises(LinkError, match="max_thrust = 0"):
        ThrustMap(0.0)


def test_px4_mode_encoding():
    assert px4_mode("OFFBOARD") == 6 << 16
    assert px4_mode_name(px4_mode("AUTO", "LOITER")) == "AUTO.LOITER"
    assert px4_mode_name(4 << 16 | 6 << 24) == "AUTO.LAND"


# -- handshake and refusals -------------------------------------------------------------------------


def test_no_peer_is_a_clean_one_line_timeout(tmp_path, capsys):
    port = free_port()
    t0 = time.monotonic()
    rc = main(
        [
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--timeout",
            "1",
            "--device",
            "cpu",
            "--tlog",
            str(tmp_path / "f.tlog"),
        ]
    )
    assert rc == 2 and time.monotonic() - t0 < 10
    err = capsys.readouterr().err.strip()
    assert "no autopilot HEARTBEAT" in err and "within 1 s" in err and "\n" not in err
    assert not list(tmp_path.iterdir())  # a log that recorded nothing is not left behind


def test_wrong_peer_is_named(tmp_path):
    port = free_port()
    with fake_autopilot(port, 7, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA):  # a real MAVLink peer that is not PX4
        with pytest.raises(LinkError, match=r"peer 7/1 is not a PX4 multicopter \(autopilot 3"):
            run_fly(
                load_scene(),
                f"udpin:127.0.0.1:{port}",
                "oracle",
                FlyOptions(heartbeat_timeout=5.0),
                tlog=str(tmp_path / "f.tlog"),
            )


def test_offboard_refused_without_setpoints_then_accepted_with_them():
    port = free_port()
    proc = vehicle(port, "--duration", "6")
    gcs = Link(f"udpin:127.0.0.1:{port}", 1, 191)
    try:
        hb = _first_heartbeat(gcs)
        assert hb.autopilot == mavlink.MAV_AUTOPILOT_PX4 and px4_mode_name(hb.custom_mode) == "POSCTL"

        def set_offboard():
            gcs.send(
                gcs.mav.command_long_encode(
                    1,
                    1,
                    mavlink.MAV_CMD_DO_SET_MODE,
                    0,
                    mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                    PX4_MAIN["OFFBOARD"],
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline:
                msg = gcs.recv(0.5)
                if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                    return msg.result
            return None

        assert set_offboard() == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        for _ in range(25):  # 0.5 s of setpoints at 50 Hz
            gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.4))
            time.sleep(0.02)
        assert set_offboard() == mavlink.MAV_RESULT_ACCEPTED
    finally:
        gcs.close()
        out = finish(proc)
    assert "Offboard refused: no setpoint stream" in out and "mode OFFBOARD" in out


def _first_heartbeat(link: Link):
    msg = link.recv(20.0)
    while msg is not None and msg.get_type() != "HEARTBEAT":
        msg = link.recv(20.0)
    assert msg is not None, "no HEARTBEAT from the vehicle"
    return msg


@pytest.mark.parametrize("fault", ["interval", "latency"])
def test_message_interval_and_latency_fault(fault):
    """MAV_CMD_SET_MESSAGE_INTERVAL changes a stream's rate; --latency delays what the vehicle sends
    (seen in the TIMESYNC round trip)."""
    port = free_port()
    proc = vehicle(port, "--duration", "8", *(["--latency", "0.15"] if fault == "latency" else []))
    gcs = Link(f"udpin:127.0.0.1:{port}", 1, 191)
    try:
        _first_heartbeat(gcs)

        def count(kind: str, seconds: float) -> int:
            n, end = 0, time.monotonic() + seconds
            while time.monotonic() < end:
                m = gcs.recv(0.05)
                n += m is not None and m.get_type() == kind
            return n

        if fault == "interval":
            default = count("ATTITUDE_QUATERNION", 1.0)
            gcs.send(
                gcs.mav.command_long_encode(
                    1,
                    1,
                    mavlink.MAV_CMD_SET_MESSAGE_INTERVAL,
                    0,
                    mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                    100_000,
                    0,
                    0,
                    0,
                    0,
                    0,
                )
            )
            time.sleep(0.3)
            slowed = count("ATTITUDE_QUATERNION", 1.0)
            assert 35 <= default <= 65 and 5 <= slowed <= 0.4 * default, (
                default,
                slowed,
            )  # 50 Hz -> 10 Hz, with scheduling jitter
        else:
            sent = time.monotonic_ns()
            gcs.send(gcs.mav.timesync_encode(0, sent))
            deadline, rtt = time.monotonic() + 3.0, None
            while time.monotonic() < deadline and rtt is None:
                m = gcs.recv(0.1)
                if m is not None and m.get_type() == "TIMESYNC" and m.ts1 == sent:
                    rtt = (time.monotonic_ns() - sent) * 1e-9
            assert rtt is not None and 0.15 <= rtt < 1.0, rtt
    finally:
        gcs.close()
        finish(proc)


# -- flights ---------------------------------------------------------------------------------------


# Packet loss flies lock-step only: in real time the outcome depends on the wall clock (with 10 % loss
# on a loaded 2-core CI machine one flight ended 0.22 m off), which is a benchmark's business, not a test's.
# For the same reason no wall time is asserted here (a lock-step flight of 6 s once took 5.1 s on CI's
# loaded 2 cores): how much faster than real time lock-step runs is docs/mavlink.md's measured figure.
@pytest.mark.parametrize("drop, lockstep", [(0.0, False), (0.1, True)])
def test_hover_flight_reaches_and_holds_the_goal(tmp_path, drop, lockstep):
    """Oracle MPPI through the bridge; the vehicle drops ``drop`` of the packets each way; real time,
    or lock-step (faster than real time: one vehicle step per setpoint)."""
    tlog = tmp_path / "flight.tlog"

    def fly():
        port = free_port()
        proc = vehicle(
            port, "--duration", "12", "--drop", str(drop), "--seed", "3", *(["--speed", "lockstep"] if lockstep else [])
        )
        try:
            summary = run_fly(
                load_scene(),
                f"udpin:127.0.0.1:{port}",
                "oracle",
                FlyOptions(goal=(0.2, -0.1, 1.0), duration=6.0, heartbeat_timeout=20.0, lockstep=lockstep),
                tlog=str(tlog),
            )
        finally:
            out = finish(proc)
        return summary, out

    summary, out = fly()
    assert summary["outcome"] == "completed", out
    keys = ("rmse_final_m", "max_error_final_m", "stale_events", "planned_steps", "plan_ms_mean", "flight_wall_s")
    assert summary["rmse_final_m"] < 0.04 and summary["max_error_final_m"] < 0.08, {k: summary[k] for k in keys}
    np.testing.assert_allclose(summary["final_position"], [0.2, -0.1, 1.0], atol=0.08)
    assert "mode OFFBOARD" in out and "armed" in out and "mode AUTO.LAND" in out
    counts = read_tlog(tlog)  # pymavlink reads our .tlog back: both directions are in it
    assert counts["SET_ATTITUDE_TARGET"] > 200 and counts["ATTITUDE_QUATERNION"] > 200 and counts["HEARTBEAT"] >= 10
    assert counts[f"COMMAND_LONG:{mavlink.MAV_CMD_NAV_LAND}"] >= 1
    assert not tlog.with_name(tlog.name + ".part").exists()


def test_learned_phase2_model_flies_over_mavlink(tmp_path):
    """The shipped Phase 2 checkpoint through the bridge (lock-step): z~ from the flight's own (x, u)
    history, built from telemetry."""
    from wpcanode.robot import scenes_dir

    def fly():
        port = free_port()
        proc = vehicle(port, "--duration", "20", "--speed", "lockstep")
        try:
            summary = run_fly(
                load_scene(overrides=["mppi.num_samples=64"]),
                f"udpin:127.0.0.1:{port}",
                str(scenes_dir("quadrotor") / "models" / "phase2"),
                FlyOptions(goal=(0.0, 0.0, 0.5), duration=4.0, heartbeat_timeout=20.0, lockstep=True),
                tlog=str(tmp_path / "f.tlog"),
            )
        finally:
            out = finish(proc)
        return summary, out

    summary, out = fly()
    assert summary["outcome"] == "completed", out
    assert summary["rmse_final_m"] < 0.08, summary  # measured 0.023 m (no wind)


def test_setpoint_loss_triggers_failsafe_and_no_reengage(tmp_path):
    port = free_port()
    proc = vehicle(port, "--duration", "10", "--offboard-loss-timeout", "0.5")
    tlog = tmp_path / "f.tlog"
    link = Link(f"udpin:127.0.0.1:{port}", 1, 191, tlog=tlog)
    bridge = Bridge(load_scene(), link, "oracle", FlyOptions(duration=5.0, heartbeat_timeout=20.0))
    try:
        bridge.connect()
        bridge.engage()
        bridge._streaming.clear()  # the setpoint stream stalls (a hung companion process)
        bridge.send_setpoint = lambda: None
        t0 = time.monotonic()
        with pytest.raises(OffboardLost, match="left OFFBOARD .*AUTO.LOITER.*not re-engaging"):
            bridge.fly()
        assert time.monotonic() - t0 < 3.0
    finally:
        bridge.close()
        out = finish(proc)
    assert "Failsafe: offboard setpoints lost" in out
    assert read_tlog(tlog)[f"COMMAND_LONG:{mavlink.MAV_CMD_DO_SET_MODE}"] == 1  # asked for OFFBOARD once, never again


def test_stale_telemetry_holds_and_says_so(tmp_path):
    port = free_port()
    proc = vehicle(port, "--duration", "8", "--telemetry-fault", "stop@3")
    lines = []
    try:
        summary = run_fly(
            load_scene(),
            f"udpin:127.0.0.1:{port}",
            "oracle",
            FlyOptions(duration=3.0, heartbeat_timeout=20.0, abort_after=10.0),  # holds, does not abort
            tlog=str(tmp_path / "f.tlog"),
            log=lines.append,
        )
    finally:
        finish(proc)
    assert summary["outcome"] == "completed" and summary["stale_events"] == 1
    assert any("telemetry stale" in line for line in lines)


def test_signed_link_flies_and_a_wrong_key_is_refused(tmp_path):
    key = "ab" * 32
    port = free_port()
    proc = vehicle(port, "--duration", "6", "--signing-key", key)
    try:
        summary = run_fly(
            load_scene(),
            f"udpin:127.0.0.1:{port}",
            "oracle",
            FlyOptions(duration=1.0, heartbeat_timeout=20.0),
            tlog=str(tmp_path / "f.tlog"),
            key=bytes.fromhex(key),
        )
        assert summary["outcome"] == "completed"
        with pytest.raises(LinkError, match="no autopilot HEARTBEAT"):
            run_fly(
                load_scene(),
                f"udpin:127.0.0.1:{port}",
                "oracle",
                FlyOptions(duration=1.0, heartbeat_timeout=1.5),
                tlog=str(tmp_path / "g.tlog"),
                key=bytes.fromhex("cd" * 32),
            )
    finally:
        finish(proc)


def test_ctrl_c_lands(tmp_path):
    port = free_port()
    proc = vehicle(port, "--duration", "12")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    fly = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wpcanode.cli",
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--duration",
            "30",
            "--timeout",
            "20",
            "--device",
            "cpu",
            "--tlog",
            str(tmp_path / "f.tlog"),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        deadline = time.monotonic() + 40
        seen = []
        for line in fly.stdout:
            seen.append(line)
            if "OFFBOARD and armed" in line or time.monotonic() > deadline:
                break
        rest = finish(fly, 20)  # Ctrl-C half a second into the flight
    finally:
        out = finish(proc)
    assert fly.returncode == 3 and "interrupted" in rest and "landing" in rest, "".join(seen) + rest
    assert "mode AUTO.LAND" in out


def test_bad_arguments_are_one_line(capsys):
    assert main(["fly", "--goal", "1,2", "--device", "cpu"]) == 2
    assert "--goal '1,2': expected x,y,z in metres" in capsys.readouterr().err
    assert main(["vehicle", "--speed", "0", "--device", "cpu"]) == 2
    assert "--speed 0.0: expected a positive factor" in capsys.readouterr().err
    assert main(["fly", "--signing-key", "xyz", "--device", "cpu", "--timeout", "0.1"]) == 2
    assert "--signing-key: expected 64 hex digits" in capsys.readouterr().err
    with pytest.raises(LinkError, match="drop = 1.5"):
        Faults(drop=1.5)
