"""The bridge and the vehicle on a bad link (issue 38, item 6): the .tlog holds what was really received
(after the bridge's own --drop); an engage whose COMMAND_ACKs are lost is recognised from the vehicle's
HEARTBEAT (before: "no COMMAND_ACK after 3 attempts" while the vehicle had armed in OFFBOARD); a flight
whose tracking error passes --max-error, or that sinks past --max-sink, is aborted and landed, never
"completed"; a lock-step vehicle with --latency sends its delayed packets on time (before: up to 2 s
late, flushed once per step while it waited for a setpoint); a real-time flight behind a 60 ms
one-way latency is flown by carrying each sample forward over the measured delay (before: every
such flight swung past 1 m and was aborted)."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from mavlink_helpers import finish, free_port, read_tlog, vehicle, warm_kernels  # noqa: F401 (fixture)

from wpcanode.cli import main
from wpcanode.robots.quadrotor.px4.bridge import MAX_AHEAD, Bridge, FlyOptions
from wpcanode.robots.quadrotor.px4.mavlink import ONBOARD_COMPONENT, PX4_MAIN, Faults, Link, mavlink
from wpcanode.robots.quadrotor.scene import load_scene


def test_the_tlog_records_what_was_received_not_what_was_dropped(tmp_path):
    port = free_port()
    counts = {}
    for drop in (0.5, 0.0):
        path = tmp_path / f"drop{drop}.tlog"
        rx = Link(f"udpin:127.0.0.1:{port}", 1, 1, tlog=path, faults=Faults(drop=drop, seed=1))
        tx = Link(f"udpout:127.0.0.1:{port}", 2, 1)
        got = 0
        for _ in range(20):
            tx.send(tx.mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0))
            got += rx.recv(0.2) is not None
        tx.close()
        rx.close()
        counts[drop] = (got, read_tlog(path)["HEARTBEAT"])
    (lossy, logged), clean = counts[0.5], counts[0.0]
    assert 0 < lossy < 20 and logged == lossy and clean == (20, 20), counts  # before: 20 logged of the 0.5 drop


def test_an_engage_whose_acks_are_lost_is_recognised_from_the_heartbeat():
    port = free_port()
    proc = vehicle(port, "--duration", "30")
    link = Link(f"udpin:127.0.0.1:{port}", 1, ONBOARD_COMPONENT)
    logs = []
    bridge = Bridge(load_scene(), link, "oracle", FlyOptions(heartbeat_timeout=20.0, retries=2), log=logs.append)
    handle = bridge._on_message
    bridge._on_message = lambda msg: None if msg.get_type() == "COMMAND_ACK" else handle(msg)  # the ACKs lost
    try:
        bridge.connect()
        bridge.engage()
        with bridge.telemetry.lock:
            engaged = bridge.telemetry.armed and bridge.telemetry.custom_mode == PX4_MAIN["OFFBOARD"] << 16
        bridge.land()  # its ACK lost too: done once the HEARTBEAT shows AUTO.LAND
    finally:
        bridge.close()
        out = finish(proc)
    assert engaged, (logs, out)
    assert sum("no COMMAND_ACK, the vehicle's heartbeat shows it done" in line for line in logs) == 3, logs
    assert "mode AUTO.LAND" in out, out
    assert "Traceback" not in out


def test_a_flight_past_its_error_bound_is_aborted_and_landed(tmp_path, capsys):
    """A 6 N side wind the oracle planner does not know pushes the vehicle about 0.27 m off (measured),
    past a bound of 0.2 m."""
    port = free_port()
    proc = vehicle(port, "--duration", "40", "--wind", "constant:6")
    try:
        rc = main(["fly", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "20", "--device", "cpu",
                   "--tlog", str(tmp_path / "f.tlog"), "--json", str(tmp_path / "f.json"), "--goal", "0,0,1",
                   "--duration", "6", "--max-error", "0.2"])  # fmt: skip
    finally:
        out = finish(proc)
    summary = json.loads((tmp_path / "f.json").read_text())
    assert rc == 4 and summary["outcome"] == "aborted", (summary, out)
    assert "tracking error" in summary["reason"] and "above --max-error 0.2 m" in summary["reason"], summary
    assert summary["landing"] == "landed" and "Landing detected, disarmed" in out, (summary, out)


def test_a_lockstep_vehicle_sends_its_delayed_packets_on_time():
    """In OFFBOARD, lock-step, waiting up to 2 s for the next setpoint: a command's ACK, delayed by
    --latency 0.05, arrives 0.05 s later, not when the wait ends."""
    port = free_port()
    proc = vehicle(port, "--duration", "60", "--speed", "lockstep", "--latency", "0.05")
    gcs = Link(f"udpin:127.0.0.1:{port}", 255, 190)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    delays = []
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not ((m := gcs.recv(0.5)) is not None and m.get_type() == "HEARTBEAT"):
            pass

        def setpoint():
            gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.45))

        for _ in range(20):
            setpoint()
            time.sleep(0.02)
        offboard = (mavlink.MAV_CMD_DO_SET_MODE, 0, custom, PX4_MAIN["OFFBOARD"], 0, 0, 0, 0, 0)
        gcs.send(gcs.mav.command_long_encode(1, 1, *offboard))
        gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        for _ in range(20):
            setpoint()
            time.sleep(0.02)
        for _ in range(3):  # no setpoint now: the vehicle waits (up to 2 s) for one
            sent = time.monotonic()
            gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 0, 0, 0, 0, 0, 0))
            while time.monotonic() < sent + 3.0:
                m = gcs.recv(0.05)
                if m is not None and m.get_type() == "COMMAND_ACK" and m.command == 511:
                    delays.append(time.monotonic() - sent)
                    break
            setpoint()
            time.sleep(0.1)
    finally:
        gcs.close()
        out = finish(proc)
    assert len(delays) == 3 and max(delays) < 0.5, (delays, out)
    assert "mode OFFBOARD" in out and "armed" in out
    assert "Traceback" not in out


def _offline_bridge(**options) -> Bridge:
    """A bridge that is never connected: its planner mirror and telemetry, for the delay prediction."""
    return Bridge(load_scene(), Link(f"udpin:127.0.0.1:{free_port()}", 1, ONBOARD_COMPONENT), "oracle",
                  FlyOptions(**options))  # fmt: skip


def test_the_delay_is_the_round_trip_plus_the_samples_age_plus_planning_in_whole_steps():
    bridge = _offline_bridge()
    try:
        now, t = time.monotonic(), bridge.telemetry
        assert bridge.delay_steps(now) == 0  # no round trip measured yet
        t.rtt_s.extend([0.050, 0.048, 0.300])  # the median, not the one late answer
        assert bridge.delay_steps(now) == 0  # no setpoint sent yet: nothing to carry the sample with
        t.attitude_time = now - 0.004
        bridge._plan_times.extend([0.005, 0.004, 0.9])
        bridge._sent.extend([bridge.hover] * 5)
        assert bridge.delay_steps(now) == 2  # (0.050 + 0.004 + 0.005) s / 0.02 s = 2.95
        t.rtt_s.extend([1.0] * 3)  # 1 s: as far back as the setpoints sent reach (4), then MAX_AHEAD
        assert bridge.delay_steps(now) == 4
        bridge._sent.extend([bridge.hover] * 20)
        assert bridge.delay_steps(now) == MAX_AHEAD
    finally:
        bridge.close()
    for options in ({"lockstep": True}, {"predict_delay": False}):
        bridge = _offline_bridge(**options)
        try:
            bridge.telemetry.rtt_s.append(0.5)
            bridge._sent.extend([bridge.hover] * 5)
            assert bridge.delay_steps(time.monotonic()) == 0, options
        finally:
            bridge.close()


@pytest.mark.parametrize("ahead", [0, 3])
def test_a_sample_is_carried_forward_under_the_setpoints_sent_since(ahead):
    """Level at rest, the motors already at 1.4 m g (the setpoint before the window): `ahead` steps of
    1.4 m g climb at 0.4 g, v = 0.4 g t and z = 0.2 g t^2 (no drag in the nominal model; the motors'
    lag does not enter, they start at the thrust they hold)."""
    bridge = _offline_bridge()
    try:
        v = bridge.scene.vehicle
        t, dt = bridge.telemetry, bridge.env.dt
        t.position, t.velocity = np.array([0.0, 0.0, 1.0]), np.zeros(3)
        t.attitude, t.body_rate = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)
        up = np.array([1.4 * v.hover_thrust, 0.0, 0.0, 0.0])
        bridge._sent.extend([bridge.hover] * 3 + [up] * (ahead + 1))
        bridge.carry_forward(ahead)
        x = bridge.env.x.numpy()[0]
        time_ahead = ahead * dt
        assert x[5] == pytest.approx(0.4 * v.gravity * time_ahead, rel=1e-3, abs=1e-6), x
        assert x[2] == pytest.approx(1.0 + 0.2 * v.gravity * time_ahead**2, rel=1e-3, abs=1e-6), x
        assert np.allclose(x[:2], 0.0, atol=1e-6) and np.allclose(x[3:5], 0.0, atol=1e-6), x
    finally:
        bridge.close()


def test_a_real_time_flight_behind_a_60_ms_latency_holds_its_hover(tmp_path):
    """60 ms one-way from the vehicle (about 80 ms round trip with its input wait): planned on the raw
    samples, both such flights swung past 1 m and were aborted (measured); carried forward, the hover
    test's bound holds."""
    port = free_port()
    proc = vehicle(port, "--duration", "40", "--latency", "0.06")
    try:
        rc = main(["fly", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "20", "--device", "cpu",
                   "--tlog", str(tmp_path / "f.tlog"), "--json", str(tmp_path / "f.json"), "--goal", "0,0,1",
                   "--duration", "6"])  # fmt: skip
    finally:
        out = finish(proc)
    s = json.loads((tmp_path / "f.json").read_text())
    assert rc == 0 and s["outcome"] == "completed", (s, out)
    assert s["rmse_final_m"] < 0.04 and s["max_error_final_m"] < 0.08, s
    # the delay in steps adds the planning time, which a loaded CI host stretches (5.07 measured with 3 test workers
    # on 2 cores; 3-4 on a quiet one)
    assert 60 < s["timesync_rtt_ms"] < 120 and 2.5 < s["delay_steps_mean"] < 6.0, s
