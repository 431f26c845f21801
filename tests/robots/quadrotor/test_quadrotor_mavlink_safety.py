"""The bridge and the vehicle as an attacker and a careless user would try them (issue 16), over real
loopback UDP: bad telemetry ends the flight in LAND with the cause in the exit code, the log and the
.tlog; an error after arming lands; only the autopilot that answered first is heard and answered;
the vehicle answers every malformed command with a MAV_RESULT instead of dying; one forged signed
packet cannot lock out the real peer, and a replayed one is refused."""

from __future__ import annotations

import math
import socket
import time

import pytest
from mavlink_helpers import fake_autopilot, finish, free_port, read_tlog, vehicle, warm_kernels  # noqa: F401 (fixture)

from wpcanode.cli import main
from wpcanode.robots.quadrotor.px4.bridge import Bridge, FlyOptions, run_fly
from wpcanode.robots.quadrotor.px4.mavlink import PX4_MAIN, Link, LinkError, mavlink, mavutil
from wpcanode.robots.quadrotor.scene import load_scene


def fly_cli(port: int, tmp_path, *args: str) -> int:
    return main(
        [
            "fly",
            "--connect",
            f"udpin:127.0.0.1:{port}",
            "--timeout",
            "20",
            "--device",
            "cpu",
            "--tlog",
            str(tmp_path / "f.tlog"),
            "--json",
            str(tmp_path / "f.json"),
            *args,
        ]
    )


# -- the bridge on bad telemetry --------------------------------------------------------------------


@pytest.mark.parametrize(
    "fault, cause",
    [
        ("nan", "no valid telemetry for .* last rejected: (attitude|position|odometry)"),
        ("jump", r"no valid telemetry for .* last rejected: position jump: 1(09|10|11)\.\d m"),  # 110 m + its motion
        ("identity", "HEARTBEAT changed to autopilot 3, type 10"),
    ],
)
def test_bad_telemetry_mid_flight_lands_and_exits_nonzero(tmp_path, capsys, fault, cause):
    """The vehicle's telemetry goes bad 3 s into its run (about 1.5 s into the flight): the bridge
    holds, then aborts: LAND, waits for the disarm on the ground, exit code 4 naming the cause."""
    import json
    import re

    port = free_port()
    proc = vehicle(port, "--duration", "30", "--telemetry-fault", f"{fault}@3")
    try:
        rc = fly_cli(port, tmp_path, "--duration", "8")
    finally:
        out = finish(proc)
    err = capsys.readouterr().err
    summary = json.loads((tmp_path / "f.json").read_text())
    assert rc == 4 and summary["outcome"] == "aborted", (err, out)
    assert re.search(cause, summary["reason"]) and re.search(cause, err), (summary["reason"], err)
    assert "mode AUTO.LAND" in out, out
    # after an identity change the vehicle's heartbeats no longer count: the landing goes unconfirmed
    assert summary["landing"] == ("unconfirmed" if fault == "identity" else "landed"), summary
    assert fault == "identity" or "Landing detected, disarmed" in out, out
    if fault in ("nan", "jump"):
        assert sum(summary["rejected_telemetry"].values()) > 10, summary
    counts = read_tlog(tmp_path / "f.tlog")
    assert counts[f"COMMAND_LONG:{mavlink.MAV_CMD_NAV_LAND}"] >= 1 and counts["STATUSTEXT"] >= 1
    log = mavutil.mavlink_connection(str(tmp_path / "f.tlog"))
    texts = []
    while (msg := log.recv_match(type="STATUSTEXT")) is not None:
        texts.append(msg.text)
    assert any(t.startswith("wpcanode abort:") for t in texts), texts  # the cause is in the .tlog too


def test_an_error_after_arming_lands_then_propagates(tmp_path, monkeypatch):
    """Any exception in the flight loop after arming (here the planner failing at step 20) ends in
    LAND before it propagates: never a vehicle left armed in OFFBOARD with a dead companion."""
    plan = Bridge.plan

    def failing(self, step):
        if step == 20:
            raise RuntimeError("planner failed")
        return plan(self, step)

    monkeypatch.setattr(Bridge, "plan", failing)
    port = free_port()
    proc = vehicle(port, "--duration", "20")
    try:
        with pytest.raises(RuntimeError, match="planner failed"):
            run_fly(
                load_scene(),
                f"udpin:127.0.0.1:{port}",
                "oracle",
                FlyOptions(duration=5.0, heartbeat_timeout=20.0),
                tlog=str(tmp_path / "f.tlog"),
            )
    finally:
        out = finish(proc)
    assert "mode AUTO.LAND" in out and "Landing detected, disarmed" in out, out
    assert read_tlog(tmp_path / "f.tlog")[f"COMMAND_LONG:{mavlink.MAV_CMD_NAV_LAND}"] >= 1


def test_only_the_locked_autopilot_is_heard_and_answered(tmp_path):
    """With udpin, pymavlink answers every address that ever sent a packet. The bridge locks to the
    autopilot's address: a listener that sent first (a GCS heartbeat) and a spoofer that sends the
    autopilot's ids from elsewhere mid-flight are dropped and counted, never answered."""
    port = free_port()
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    gcs = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    spoof = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)  # the vehicle's ids
    link = Link(f"udpin:127.0.0.1:{port}", 1, 191, tlog=tmp_path / "f.tlog")
    hello = gcs.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    listener.sendto(hello.pack(gcs), ("127.0.0.1", port))
    proc = vehicle(port, "--duration", "20")
    bridge = Bridge(load_scene(), link, "oracle", FlyOptions(duration=2.0, heartbeat_timeout=20.0))
    heard = []
    try:
        bridge.connect()
        listener.settimeout(0.05)
        for _ in range(20):  # the spoofer: ArduPilot rover heartbeats with the vehicle's ids
            rover = spoof.heartbeat_encode(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 0)
            listener.sendto(rover.pack(spoof), ("127.0.0.1", port))
        bridge.engage()
        summary = bridge.fly()
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            try:
                heard.append(listener.recv(4096))
            except TimeoutError:
                pass
    finally:
        bridge.close()
        listener.close()
        finish(proc)
    assert summary["planned_steps"] > 50 and bridge.telemetry.abort is None
    assert link.foreign_datagrams >= 20 and heard == []


# -- the vehicle never dies of a packet -------------------------------------------------------------


def test_malformed_commands_get_a_result_and_the_vehicle_lives(tmp_path):
    """Every COMMAND_LONG field as a careless or hostile client sends it (NaN where MAVLink means
    'unused', NaN and inf modes, sub-modes that do not exist, NaN message ids, wrong targets): the
    vehicle answers with PX4's result and keeps flying its heartbeat."""
    port = free_port()
    proc = vehicle(port, "--duration", "30")
    gcs = Link(f"udpin:127.0.0.1:{port}", 255, 190)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    nan, inf = math.nan, math.inf
    interval, aq = mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE_QUATERNION
    cases = [  # (command, params, expected result)
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0, nan), mavlink.MAV_RESULT_ACCEPTED),  # MAVSDK's disarm
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (nan, 0), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (0.5, 0), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, nan, 0), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, inf, 0), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (nan, PX4_MAIN["POSCTL"], 0), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["AUTO"], 256), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["AUTO"], -1), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["AUTO"], 200), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["AUTO"], 0), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["POSCTL"], 3), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["POSCTL"], 0.5), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["AUTO"], 3), mavlink.MAV_RESULT_ACCEPTED),  # AUTO.LOITER
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["ALTCTL"], nan), mavlink.MAV_RESULT_ACCEPTED),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (nan, 1e5), mavlink.MAV_RESULT_DENIED),
        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, (inf, 1e5), mavlink.MAV_RESULT_DENIED),
        (interval, (aq, nan), mavlink.MAV_RESULT_DENIED),
        (interval, (aq, -2), mavlink.MAV_RESULT_DENIED),
        (interval, (aq, 1), mavlink.MAV_RESULT_DENIED),
        (interval, (aq, 0), mavlink.MAV_RESULT_ACCEPTED),
        (mavlink.MAV_CMD_NAV_TAKEOFF, (nan,) * 7, mavlink.MAV_RESULT_TEMPORARILY_REJECTED),  # disarmed: arm first
        (mavlink.MAV_CMD_DO_REPOSITION, (nan,) * 7, mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
        (mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
        (mavlink.MAV_CMD_DO_SET_MODE, (custom, PX4_MAIN["AUTO"], 4), mavlink.MAV_RESULT_TEMPORARILY_REJECTED),
        (mavlink.MAV_CMD_DO_DIGICAM_CONTROL, (), mavlink.MAV_RESULT_UNSUPPORTED),
    ]  # fmt: skip
    results = []
    try:
        assert _heartbeat(gcs) is not None
        for i, (command, params, _) in enumerate(cases):
            p = [*params, *[0.0] * (7 - len(params))]
            gcs.send(gcs.mav.command_long_encode(1, 1, command, i, *p))
            results.append(_ack(gcs, command))
        gcs.send(gcs.mav.command_long_encode(1, 99, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[0.0] * 6))
        other_component = _ack(gcs, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, timeout=0.5)
        last = _heartbeat(gcs)  # still alive, and its mode is a real one
    finally:
        gcs.close()
        out = finish(proc)
    assert results == [c[2] for c in cases], out
    assert other_component is None  # a command for another component is not ours to answer
    assert last is not None and last.custom_mode == (PX4_MAIN["ALTCTL"] << 16), out
    assert "Traceback" not in out


def _heartbeat(link: Link, timeout: float = 20.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = link.recv(0.5)
        if msg is not None and msg.get_type() == "HEARTBEAT":
            return msg
    return None


def _ack(link: Link, command: int, timeout: float = 3.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = link.recv(0.1)
        if msg is not None and msg.get_type() == "COMMAND_ACK" and msg.command == command:
            return msg.result
    return None


def test_an_unknown_ack_result_is_one_line(tmp_path):
    """An autopilot that answers with a MAV_RESULT this MAVLink does not define (99): a one-line
    refusal during engage, before arming, not a KeyError."""
    port = free_port()
    with fake_autopilot(port, 1, mavlink.MAV_AUTOPILOT_PX4, ack_result=99):
        with pytest.raises(LinkError, match=r"OFFBOARD mode: unknown MAV_RESULT 99 after 1 attempt"):
            run_fly(
                load_scene(),
                f"udpin:127.0.0.1:{port}",
                "oracle",
                FlyOptions(heartbeat_timeout=5.0, prestream=0.1),
                tlog=str(tmp_path / "f.tlog"),
            )


# -- signing --------------------------------------------------------------------------------------


def _signed_pair(key: bytes):
    port = free_port()
    receiver = Link(f"udpin:127.0.0.1:{port}", 1, 1, key=key)
    sender = Link(f"udpout:127.0.0.1:{port}", 255, 190, key=key)
    return port, receiver, sender


def _received(link: Link, kind: str, timeout: float = 1.0) -> list:
    got, deadline = [], time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = link.recv(0.05)
        if msg is not None and msg.get_type() == kind:
            got.append(msg)
    return got


def test_a_forged_future_timestamp_does_not_lock_out_the_real_peer():
    """pymavlink 2.4.50 records a signed packet's timestamp before it checks the signature: one
    packet signed with a wrong key, the real peer's ids and link id and a timestamp far in the
    future made every later genuine packet 'old'. Our check verifies first."""
    key = bytes(range(32))
    port, receiver, sender = _signed_pair(key)
    attacker = mavutil.mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    attacker.signing.secret_key = bytes(32)  # not the key
    attacker.signing.sign_outgoing = True
    attacker.signing.link_id = sender.conn.mav.signing.link_id
    attacker.signing.timestamp = 2**47
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sender.send(sender.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        assert len(_received(receiver, "HEARTBEAT", 0.5)) == 1
        forged = attacker.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        raw.sendto(forged.pack(attacker), ("127.0.0.1", port))
        for _ in range(3):
            sender.send(sender.mav.heartbeat_encode(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
        assert len(_received(receiver, "HEARTBEAT", 0.5)) == 3  # the genuine ones, not the forged one
    finally:
        raw.close()
        receiver.close()
        sender.close()


def test_a_replayed_signed_packet_is_refused():
    key = bytes(range(32))
    port, receiver, sender = _signed_pair(key)
    captured = []
    sender.conn.mav.set_send_callback(lambda msg: captured.append(bytes(msg.get_msgbuf())))
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        arm = sender.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, *[0.0] * 6)
        sender.send(arm)
        assert len(_received(receiver, "COMMAND_LONG", 0.5)) == 1
        for _ in range(3):
            raw.sendto(captured[0], ("127.0.0.1", port))  # the same bytes, same timestamp
        assert _received(receiver, "COMMAND_LONG", 0.5) == []
    finally:
        raw.close()
        receiver.close()
        sender.close()


# -- flags checked before anything is sent ----------------------------------------------------------


@pytest.mark.parametrize(
    "args, message",
    [
        (["--duration", "1e9"], "duration = 1000000000.0: expected a positive number of s up to 86400"),
        (["--duration", "nan"], "argument --duration: expected a finite number, got 'nan'"),
        (["--max-thrust", "2e6"], "max_thrust = 2000000.0: expected a positive thrust in N below 1e6"),
        (["--timeout", "inf"], "argument --timeout: expected a finite number, got 'inf'"),
        (["--timeout", "1e4"], "heartbeat_timeout = 10000.0: expected a positive number of s up to 3600"),
        (["--rate", "0"], "rate = 0.0: expected a positive number of Hz"),
        (["--connect", "udpin:127.0.0.1:70000"], "expected HOST:PORT with a port from 1 to 65535"),
        (["--connect", "udpin:127.0.0.1"], "expected HOST:PORT with a port from 1 to 65535"),
        (["--json", "."], "--json .: is a directory; expected a file path"),
        (["--device", "cuda:7"], "--device 'cuda:7': not a Warp device here"),
    ],
    ids=lambda v: None if isinstance(v, list) else v.split(" ")[0],  # no "cuda" in an id: not a device test
)
def test_bad_flight_flags_are_refused_before_arming(tmp_path, capsys, args, message):
    """No vehicle listens: each of these must be refused before the bridge even looks for one."""
    port = free_port()
    t0 = time.monotonic()
    rc = main(["fly", "--connect", f"udpin:127.0.0.1:{port}", "--device", "cpu", "--tlog", str(tmp_path / "f.tlog"),
               *args])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and message in err and "\n" not in err, err
    assert time.monotonic() - t0 < 5 and not (tmp_path / "f.tlog").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--telemetry-fault", "nan"], "--telemetry-fault 'nan': expected KIND@SECONDS"),
        (["--telemetry-fault", "melt@2"], "expected KIND@SECONDS, KIND one of stop, nan, jump, identity"),
        (["--speed", "inf"], "--speed inf: expected a positive factor"),
        (["--duration", "1e9"], "--duration 1000000000.0: expected sim seconds in (0, 86400]"),
        (["--duration", "inf"], "argument --duration: expected a finite number, got 'inf'"),
        (["--max-thrust", "-1"], "--max-thrust -1.0: expected a positive thrust"),
        (["--latency", "nan"], "argument --latency: expected a finite number, got 'nan'"),
    ],
)
def test_bad_vehicle_flags_are_one_line(capsys, args, message):
    assert main(["vehicle", "--device", "cpu", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err, err


# -- a real second client: MAVSDK --------------------------------------------------------------


def test_mavsdk_flies_the_vehicle_then_wpcanode_fly_does(tmp_path):
    """MAVSDK (the PX4 SDK, its own MAVLink core in C++) as a client of `wpcanode vehicle`: connect,
    telemetry, offboard body rates + thrust, arm, climb, offboard stop (PX4: HOLD), a plain disarm in
    the air refused, land (disarmed on the ground), climb again and kill in the air; MAVSDK's 'unused'
    NaN parameters handled. Then `wpcanode fly` on the same vehicle."""
    import mavsdk
    from mavsdk.plugins.action.action import Action, ActionError
    from mavsdk.plugins.offboard.offboard import AttitudeRate, Offboard
    from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry

    port = free_port()
    proc = vehicle(port, "--duration", "60")
    mode, heights = [], []
    try:
        m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)
        time.sleep(1.0)
        assert not telemetry.armed() and telemetry.flight_mode() == FlightMode.POSCTL

        def climb(seconds: float) -> None:  # offboard body rates + thrust, as a MAVSDK user flies
            offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.5))
            offboard.start()
            action.arm()
            for _ in range(int(seconds * 10)):
                offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 0.0, 0.5))
                time.sleep(0.1)
            heights.append(-telemetry.position_velocity_ned().position.down_m)

        def wait(condition, seconds: float = 20.0) -> bool:
            deadline = time.monotonic() + seconds
            while not condition() and time.monotonic() < deadline:
                time.sleep(0.05)
            return condition()

        climb(1.5)
        mode.append(telemetry.flight_mode())
        offboard.stop()  # PX4 (and MAVSDK): offboard stop switches to HOLD
        assert wait(lambda: telemetry.flight_mode() == FlightMode.HOLD, 3.0), telemetry.flight_mode()
        with pytest.raises(ActionError, match="COMMAND_DENIED"):  # PX4 refuses a plain disarm in the air
            action.disarm()
        action.land()
        landed = wait(lambda: not telemetry.armed())
        heights.append(-telemetry.position_velocity_ned().position.down_m)
        climb(1.0)  # again from the ground, then kill in the air (MAVSDK: param2 = 21196, the rest NaN)
        action.kill()
        killed = wait(lambda: not telemetry.armed(), 3.0)
        m.destroy()
        summary = run_fly(
            load_scene(),
            f"udpin:127.0.0.1:{port}",
            "oracle",
            FlyOptions(goal=(0.0, 0.0, 0.5), duration=2.0, heartbeat_timeout=20.0),
            tlog=str(tmp_path / "f.tlog"),
        )
    finally:
        out = finish(proc)
    assert mode == [FlightMode.OFFBOARD], (mode, out)
    assert heights[0] > 0.2 and heights[1] < 0.05 and heights[2] > 0.1 and landed and killed, (heights, out)
    assert "Landing detected, disarmed" in out and out.count("disarmed") >= 2
    assert summary["outcome"] == "completed" and summary["planned_steps"] > 50, summary
    assert "Traceback" not in out
