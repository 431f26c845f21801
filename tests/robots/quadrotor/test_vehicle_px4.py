"""The simulated vehicle as PX4 (issue 38): PX4's parameter protocol over its real settings (list
with count and index, read by name and index, set with echo, bytewise INT32, refusals echoed
unchanged with a STATUSTEXT), each set changing the behaviour it names; a ground it rests on and
takes off from (zero thrust on the pad stays on the pad; before, it fell through 18.8 m) and the
landed state in EXTENDED_SYS_STATE; a geodetic home, GLOBAL_POSITION_INT, GPS_RAW_INT, SYS_STATUS
health and REQUEST_MESSAGE (before: MAVSDK's health false, no home, AUTOPILOT_VERSION unsupported).
Clients: a pymavlink ground station and MAVSDK-Python."""

from __future__ import annotations

import time

import pytest
from mavlink_helpers import finish, free_port, vehicle, warm_kernels  # noqa: F401 (fixture)

from wpcanode.robots.quadrotor.px4.mavlink import PX4_MAIN, Link, mavlink
from wpcanode.robots.quadrotor.px4.params import INT32, REAL32, decode, encode
from wpcanode.robots.quadrotor.scene import load_scene

NAMES = ["COM_OBL_RC_ACT", "COM_OF_LOSS_T", "GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "MIS_TAKEOFF_ALT",
         "MPC_LAND_SPEED", "MPC_THR_HOVER", "MPC_XY_VEL_MAX", "RTL_RETURN_ALT"]  # fmt: skip


def wait_for(link: Link, kind: str, timeout: float = 5.0, where=lambda m: True):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = link.recv(0.1)
        if msg is not None and msg.get_type() == kind and where(msg):
            return msg
    return None


def param(link: Link, name: str, timeout: float = 3.0):
    return wait_for(link, "PARAM_VALUE", timeout, lambda m: m.param_id == name)


def test_bytewise_integers_round_trip():
    for v in (0, 4, 5, -7, 2**31 - 1, 123456):
        assert decode(encode(v, INT32), INT32) == v
    assert encode(0.25, REAL32) == 0.25


def test_the_parameter_protocol_over_pymavlink():
    port = free_port()
    proc = vehicle(port, "--duration", "40")
    gcs = Link(f"udpin:127.0.0.1:{port}", 255, 190)
    try:
        assert wait_for(gcs, "HEARTBEAT", 20.0) is not None
        gcs.send(gcs.mav.param_request_list_encode(1, 1))
        listed = {}
        while (msg := wait_for(gcs, "PARAM_VALUE", 2.0)) is not None and len(listed) < len(NAMES):
            listed[msg.param_id] = msg
        by_index = [m.param_id for m in sorted(listed.values(), key=lambda m: m.param_index)]
        counts = {m.param_count for m in listed.values()}
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"", 3))  # by index
        third = wait_for(gcs, "PARAM_VALUE")
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"COM_OBL_RC_ACT", -1))  # by name
        action = param(gcs, "COM_OBL_RC_ACT")
        gcs.send(gcs.mav.param_request_read_encode(1, 1, b"NO_SUCH_PARAM", -1))
        unknown = param(gcs, "NO_SUCH_PARAM", 1.0)

        def set_(name, value, kind):
            gcs.send(gcs.mav.param_set_encode(1, 1, name.encode(), encode(value, kind), kind))
            return param(gcs, name)

        sets = {
            "COM_OF_LOSS_T 0.3": set_("COM_OF_LOSS_T", 0.3, REAL32),
            "COM_OF_LOSS_T 100 (out of range)": set_("COM_OF_LOSS_T", 100.0, REAL32),
            "COM_OBL_RC_ACT 2 (not implemented)": set_("COM_OBL_RC_ACT", 2, INT32),
            "COM_OBL_RC_ACT as a float": set_("COM_OBL_RC_ACT", 4.0, REAL32),
            "COM_OBL_RC_ACT 4": set_("COM_OBL_RC_ACT", 4, INT32),
        }
        # the two sets in effect: after the setpoints stop for 0.3 s, the failsafe lands
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        for _ in range(5):
            gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.6))
            time.sleep(0.02)
        gcs.send(
            gcs.mav.command_long_encode(
                1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, custom, PX4_MAIN["OFFBOARD"], 0, 0, 0, 0, 0
            )
        )
        gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        for _ in range(40):  # 0.8 s of climb, then silence
            gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.6))
            time.sleep(0.02)
        lost = wait_for(gcs, "STATUSTEXT", 3.0, lambda m: "setpoints lost" in m.text)
        landed = wait_for(gcs, "STATUSTEXT", 15.0, lambda m: "Landing detected" in m.text)
    finally:
        gcs.close()
        out = finish(proc)
    assert by_index == NAMES and counts == {len(NAMES)}, (listed, out)
    assert third.param_id == NAMES[3] and third.param_index == 3
    assert action.param_type == INT32 and decode(action.param_value, INT32) == 5  # Hold: this vehicle's default
    hover = decode(listed["MPC_THR_HOVER"].param_value, REAL32)
    v = load_scene().vehicle
    assert hover == pytest.approx(v.mass * v.gravity / v.max_thrust, rel=1e-6)
    assert unknown is None
    values = {k: decode(m.param_value, m.param_type) for k, m in sets.items()}
    assert values["COM_OF_LOSS_T 0.3"] == pytest.approx(0.3)
    assert values["COM_OF_LOSS_T 100 (out of range)"] == pytest.approx(0.3)  # refused: the value in effect
    assert values["COM_OBL_RC_ACT 2 (not implemented)"] == 5 and values["COM_OBL_RC_ACT as a float"] == 5
    assert values["COM_OBL_RC_ACT 4"] == 4
    assert "outside [0.01, 60]" in out and "2 not supported here" in out and "type 9, expected 6" in out
    assert lost is not None and "landing" in lost.text and landed is not None, out
    assert "Traceback" not in out


def test_the_hover_thrust_parameter_is_the_position_controllers():
    """MPC_THR_HOVER is the hover thrust the position controller assumes: set 30 % low, a held
    vehicle sinks until its integral makes up the difference; the vehicle's value holds level."""
    from wpcanode.robots.quadrotor.px4.px4sim import SimulatedVehicle

    def sag(hover_scale: float) -> float:
        link = Link(f"udpout:127.0.0.1:{free_port()}", 1, 1)
        vehicle = SimulatedVehicle(load_scene(), link, log=lambda *_: None)
        hover = vehicle.params.by_name["MPC_THR_HOVER"]
        hover.apply(hover.get() * hover_scale)
        vehicle.armed = True
        vehicle.hold_ref.hold([0.0, 0.0, 1.0])
        lowest = 1.0
        for _ in range(150):  # 3 s
            vehicle.env.step(vehicle._command())
            vehicle._state = vehicle._read_state()
            if vehicle.t > 1.5:
                lowest = min(lowest, float(vehicle._state[0][2]))
            vehicle.t += vehicle.env.dt
        link.close()
        return float(vehicle._state[0][2]), lowest

    exact, low = sag(1.0), sag(0.7)
    assert exact[0] > 0.95 and low[1] < exact[1] - 0.05, (exact, low)  # deterministic: 0.981 against 0.887


def test_the_pad_holds_the_vehicle_and_the_landed_state_follows():
    """Zero thrust armed in OFFBOARD on the pad stays on the pad (before: it fell 18.8 m through the
    floor in 2 s); EXTENDED_SYS_STATE says ON_GROUND there, IN_AIR after a climb, and a kill in the air
    drops it back onto the pad."""
    port = free_port()
    proc = vehicle(port, "--duration", "40")
    gcs = Link(f"udpin:127.0.0.1:{port}", 255, 190)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED

    def fly(thrust: float, seconds: float) -> None:
        for _ in range(int(seconds / 0.02)):
            gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, thrust))
            time.sleep(0.02)

    def state():  # the newest landed state and height (the socket holds what came while flying)
        newest, deadline = {}, time.monotonic() + 0.5
        while time.monotonic() < deadline or len(newest) < 2:
            msg = gcs.recv(0.05)
            if msg is not None and msg.get_type() in ("EXTENDED_SYS_STATE", "LOCAL_POSITION_NED"):
                newest[msg.get_type()] = msg
        return newest["EXTENDED_SYS_STATE"].landed_state, -newest["LOCAL_POSITION_NED"].z

    try:
        assert wait_for(gcs, "HEARTBEAT", 20.0) is not None
        rest = state()
        fly(0.0, 0.2)
        gcs.send(
            gcs.mav.command_long_encode(
                1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, custom, PX4_MAIN["OFFBOARD"], 0, 0, 0, 0, 0
            )
        )
        gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))
        fly(0.0, 2.0)
        zero_thrust = state()
        fly(0.6, 1.0)
        climbing = state()
        gcs.send(gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0))
        time.sleep(2.0)
        killed = state()
    finally:
        gcs.close()
        out = finish(proc)
    on, air = mavlink.MAV_LANDED_STATE_ON_GROUND, mavlink.MAV_LANDED_STATE_IN_AIR
    assert rest == (on, 0.0) and zero_thrust[0] == on and abs(zero_thrust[1]) < 1e-6, (rest, zero_thrust, out)
    assert climbing[0] == air and climbing[1] > 0.2, (climbing, out)
    assert killed[0] == on and abs(killed[1]) < 1e-6, (killed, out)
    assert "Traceback" not in out


def test_mavsdk_reads_and_sets_px4_parameters():
    """MAVSDK-Python's param plugin, as a user scripts PX4: get a float and an int by PX4 name, set
    both (the set is confirmed by the vehicle's echo), and the whole list."""
    import mavsdk
    from mavsdk.plugins.param.param import Param

    port = free_port()
    proc = vehicle(port, "--duration", "40")
    try:
        m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot"
        p = Param(system)
        hover = p.get_param_float("MPC_THR_HOVER")
        action = p.get_param_int("COM_OBL_RC_ACT")
        p.set_param_float("MPC_LAND_SPEED", 1.2)
        p.set_param_int("COM_OBL_RC_ACT", 4)
        after = p.get_param_float("MPC_LAND_SPEED"), p.get_param_int("COM_OBL_RC_ACT")
        every = p.get_all_params()
        m.destroy()
    finally:
        out = finish(proc)
    v = load_scene().vehicle
    assert hover == pytest.approx(v.mass * v.gravity / v.max_thrust, rel=1e-6) and action == 5, out
    assert after == (pytest.approx(1.2), 4), out
    names = sorted([x.name for x in every.float_params] + [x.name for x in every.int_params])
    assert names == NAMES, (names, out)
    assert "Traceback" not in out


def test_the_tangent_plane_keeps_distances_and_bearings():
    """ned_to_geodetic against the haversine great-circle distance and the bearing (independent
    formulas): equal to 1e-6 m within 5 km; north moves only the latitude, east only (nearly) the longitude."""
    import math

    from wpcanode.robots.quadrotor.px4.frames import EARTH_RADIUS, ned_to_geodetic

    origin = (47.397742, 8.545594, 488.0)
    for north, east in [(100.0, 0.0), (0.0, 100.0), (-3000.0, 4000.0), (0.3, -0.4)]:
        lat, lon, alt = ned_to_geodetic(origin, (north, east, -10.0))
        p1, p2 = math.radians(origin[0]), math.radians(lat)
        dl = math.radians(lon - origin[1])
        h = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
        assert 2 * EARTH_RADIUS * math.asin(math.sqrt(h)) == pytest.approx(math.hypot(north, east), abs=1e-6)
        bearing = math.atan2(
            math.sin(dl) * math.cos(p2), math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl)
        )
        assert math.cos(bearing - math.atan2(east, north)) == pytest.approx(1.0, abs=1e-9) and alt == 498.0
    assert ned_to_geodetic(origin, (100.0, 0.0, 0.0))[1] == origin[1]


def test_home_requests_and_the_global_position_over_pymavlink():
    port = free_port()
    proc = vehicle(port, "--duration", "40", "--home=-33.8568,151.2153,10", "--start", "1,2,0")
    gcs = Link(f"udpin:127.0.0.1:{port}", 255, 190)

    def request(command, *params):
        gcs.send(gcs.mav.command_long_encode(1, 1, command, 0, *params, *[0.0] * (7 - len(params))))
        return wait_for(gcs, "COMMAND_ACK", 3.0, lambda m: m.command == command).result

    try:
        assert wait_for(gcs, "HEARTBEAT", 20.0) is not None
        version_ack = request(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        version = wait_for(gcs, "AUTOPILOT_VERSION")
        capabilities_ack = request(mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
        home_ack = request(mavlink.MAV_CMD_GET_HOME_POSITION)
        home = wait_for(gcs, "HOME_POSITION")
        unknown = request(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_HIGHRES_IMU)
        nan = request(mavlink.MAV_CMD_REQUEST_MESSAGE, float("nan"))
        status = wait_for(gcs, "SYS_STATUS")
        fix, where = wait_for(gcs, "GPS_RAW_INT"), wait_for(gcs, "GLOBAL_POSITION_INT")
        # SET_MODE (message 11) as DO_SET_MODE; COMMAND_INT answered as COMMAND_LONG
        gcs.send(gcs.mav.set_mode_encode(1, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN["ALTCTL"] << 16))
        set_mode = wait_for(gcs, "COMMAND_ACK", 3.0, lambda m: m.command == mavlink.MAV_CMD_DO_SET_MODE)
        altctl = wait_for(gcs, "HEARTBEAT", 3.0, lambda m: m.custom_mode == PX4_MAIN["ALTCTL"] << 16)
        frame = mavlink.MAV_FRAME_GLOBAL_INT
        takeoff = mavlink.MAV_CMD_NAV_TAKEOFF
        gcs.send(gcs.mav.command_int_encode(1, 1, frame, takeoff, 0, 0, *[float("nan")] * 4, 0, 0, float("nan")))
        takeoff_int = wait_for(gcs, "COMMAND_ACK", 3.0, lambda m: m.command == takeoff)
    finally:
        gcs.close()
        out = finish(proc)
    ok, denied = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
    assert (version_ack, capabilities_ack, home_ack, unknown, nan) == (ok, ok, ok, denied, denied), out
    assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert version.flight_sw_version >> 16 == (1 << 8) | 15  # PX4 1.15
    # the pad is 1 m east and 2 m north of the origin in Sydney
    assert (home.x, home.y, home.z) == (2.0, 1.0, 0.0)
    assert home.latitude == pytest.approx(-33.8568e7 + 2 / 6_371_000 * 180 / 3.141592653589793 * 1e7, abs=1)
    assert home.longitude > 151.2153e7 and home.altitude == 10_000
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    assert status.battery_remaining == -1 and status.voltage_battery == 65535  # no battery simulated: unknown
    assert fix.fix_type == mavlink.GPS_FIX_TYPE_3D_FIX and abs(fix.lat - home.latitude) <= 1
    assert abs(where.lat - home.latitude) <= 1 and where.relative_alt == 0 and where.alt == 10_000
    assert set_mode.result == mavlink.MAV_RESULT_ACCEPTED and altctl is not None
    assert takeoff_int.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # disarmed: arm first (was UNSUPPORTED)
    assert "Traceback" not in out


def test_mavsdk_reports_the_vehicle_healthy_armable_and_at_home():
    """MAVSDK-Python's telemetry as a user's script waits for it before take-off: health all true
    (is_armable, global, local and home position ok), the home and the position at the origin, landed."""
    import mavsdk
    from mavsdk.plugins.telemetry.telemetry import LandedState, Telemetry

    port = free_port()
    proc = vehicle(port, "--duration", "40")
    try:
        m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry = Telemetry(system)
        deadline = time.monotonic() + 10.0  # as a script waits: health, and a landed state reported (5 Hz)
        while time.monotonic() < deadline and not (
            telemetry.health_all_ok() and telemetry.landed_state() != LandedState.UNKNOWN
        ):
            time.sleep(0.1)
        health, home, position = telemetry.health(), telemetry.home(), telemetry.position()
        landed = telemetry.landed_state()
        m.destroy()
    finally:
        out = finish(proc)
    assert health.is_armable and health.is_global_position_ok and health.is_home_position_ok, (health, out)
    assert health.is_local_position_ok and health.is_gyrometer_calibration_ok, health
    assert home.latitude_deg == pytest.approx(47.397742, abs=1e-7) and home.longitude_deg == pytest.approx(
        8.545594, abs=1e-7
    )
    assert position.latitude_deg == pytest.approx(47.397742, abs=1e-7) and abs(position.relative_altitude_m) < 0.01
    assert landed == LandedState.ON_GROUND, landed
    assert "Traceback" not in out


def test_mavsdk_takes_off_goes_to_a_location_and_returns_to_launch():
    """MAVSDK's action plugin as a user flies PX4: set the take-off altitude (MIS_TAKEOFF_ALT), arm,
    take off (AUTO.TAKEOFF, then Hold at the altitude), goto_location 3 m north (DO_REPOSITION in a
    COMMAND_INT), return_to_launch (AUTO.RTL: climb to RTL_RETURN_ALT, back over the pad, land, disarm)."""
    import mavsdk
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.telemetry.telemetry import FlightMode, Telemetry

    port = free_port()
    proc = vehicle(port, "--duration", "90")
    log = {}
    try:
        m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, action = Telemetry(system), Action(system)

        def wait(condition, seconds: float = 20.0) -> bool:
            deadline = time.monotonic() + seconds
            while not condition() and time.monotonic() < deadline:
                time.sleep(0.05)
            return condition()

        def ned():
            p = telemetry.position_velocity_ned().position
            return p.north_m, p.east_m, -p.down_m

        assert wait(telemetry.health_all_ok, 10.0)
        action.set_takeoff_altitude(1.5)
        action.set_return_to_launch_altitude(2.0)
        action.arm()
        action.takeoff()
        log["took_off"] = wait(lambda: telemetry.flight_mode() == FlightMode.HOLD and abs(ned()[2] - 1.5) < 0.1)
        log["after_takeoff"] = ned()
        home = telemetry.home()
        target = 3.0 / 6_371_000 * 180 / 3.141592653589793  # 3 m north in degrees of latitude
        action.goto_location(home.latitude_deg + target, home.longitude_deg, home.absolute_altitude_m + 1.5, 0.0)
        log["arrived"] = wait(lambda: abs(ned()[0] - 3.0) < 0.1 and abs(ned()[1]) < 0.1 and abs(ned()[2] - 1.5) < 0.1)
        action.return_to_launch()
        log["rtl_mode"] = wait(lambda: telemetry.flight_mode() == FlightMode.RETURN_TO_LAUNCH, 3.0)
        log["landed"] = wait(lambda: not telemetry.armed(), 30.0)
        log["end"] = ned()
        m.destroy()
    finally:
        out = finish(proc)
    assert log["took_off"] and log["arrived"] and log["rtl_mode"] and log["landed"], (log, out)
    assert max(abs(v) for v in log["end"]) < 0.1, (log, out)  # on the pad
    assert "mode AUTO.TAKEOFF" in out and "mode AUTO.RTL" in out and "Landing detected, disarmed" in out
    assert "Traceback" not in out


def test_mavsdk_offboard_position_velocity_and_acceleration_setpoints():
    """MAVSDK's offboard plugin with PX4's SET_POSITION_TARGET_LOCAL_NED setpoints (before: ignored, the
    last rate setpoint kept flying while MAVSDK was told OK): a position held to 0.1 m, a velocity
    tracked to 0.1 m/s, an acceleration fed forward (the speed gained within 30 % of a t), a yaw turned."""
    import math

    import mavsdk
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.offboard.offboard import AccelerationNed, Offboard, PositionNedYaw, VelocityNedYaw
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    port = free_port()
    proc = vehicle(port, "--duration", "90")
    log = {}
    try:
        m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot"
        telemetry, action, offboard = Telemetry(system), Action(system), Offboard(system)

        def hold(send, seconds: float) -> None:  # a setpoint stream at 20 Hz, as MAVSDK users send one
            for _ in range(int(seconds * 20)):
                send()
                time.sleep(0.05)

        def pv():
            s = telemetry.position_velocity_ned()
            return (s.position.north_m, s.position.east_m, s.position.down_m), (
                s.velocity.north_m_s, s.velocity.east_m_s, s.velocity.down_m_s)  # fmt: skip

        deadline = time.monotonic() + 10.0
        while not telemetry.health_all_ok() and time.monotonic() < deadline:
            time.sleep(0.1)
        target = PositionNedYaw(1.0, -1.0, -1.5, 90.0)
        offboard.set_position_ned(target)
        offboard.start()
        action.arm()
        hold(lambda: offboard.set_position_ned(target), 8.0)
        log["position"], _ = pv()
        log["yaw"] = telemetry.heading().heading_deg
        velocity = VelocityNedYaw(0.5, 0.0, 0.0, 90.0)
        hold(lambda: offboard.set_velocity_ned(velocity), 3.0)
        _, log["velocity"] = pv()
        still = VelocityNedYaw(0.0, 0.0, 0.0, 90.0)
        hold(lambda: offboard.set_velocity_ned(still), 3.0)
        _, before = pv()
        push = AccelerationNed(0.0, 0.6, 0.0)
        hold(lambda: offboard.set_acceleration_ned(push), 1.0)
        _, after = pv()
        log["gained"] = after[1] - before[1]
        hold(lambda: offboard.set_velocity_ned(still), 2.0)
        offboard.stop()
        action.land()
        m.destroy()
    finally:
        out = finish(proc)
    assert math.dist(log["position"], (1.0, -1.0, -1.5)) < 0.1, (log, out)
    assert abs(log["yaw"] - 90.0) < 5.0, (log, out)
    assert abs(log["velocity"][0] - 0.5) < 0.1 and abs(log["velocity"][1]) < 0.1, (log, out)
    assert 0.7 * 0.6 < log["gained"] < 1.3 * 0.6, (log, out)
    assert "Traceback" not in out


def test_the_geofence_holds_and_the_end_of_the_world_terminates_loudly():
    """GF_MAX_HOR_DIST = 3 m: flown north at 1.5 m/s in OFFBOARD, the vehicle breaches it, says so
    (STATUSTEXT) and holds (GF_ACTION 2, AUTO.LOITER) at its last point inside. With GF_ACTION 1 (warning
    only) it flies on to the world's end (position_limit, 20 m): before, the world froze silently there
    (armed, commands still ACKed); now a flight termination, a STATUSTEXT and MAV_STATE_FLIGHT_TERMINATION."""
    port = free_port()
    proc = vehicle(port, "--duration", "60")
    gcs = Link(f"udpin:127.0.0.1:{port}", 255, 190)
    custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    velocity_only = 0b110111000111  # PX4's type mask: vx, vy, vz used; position, acceleration, yaw ignored
    texts, newest = [], {}

    def stream(north: float, up: float, seconds: float) -> None:  # setpoints at 20 Hz, reading all that comes
        for _ in range(int(seconds / 0.05)):
            values = (0, 0, 0, north, 0, -up, 0, 0, 0, 0, 0)
            gcs.send(gcs.mav.set_position_target_local_ned_encode(0, 1, 1, 1, velocity_only, *values))  # LOCAL_NED
            deadline = time.monotonic() + 0.05
            while (left := deadline - time.monotonic()) > 0:
                msg = gcs.recv(left)
                if msg is not None:
                    newest[msg.get_type()] = msg
                    if msg.get_type() == "STATUSTEXT":
                        texts.append(msg.text)

    def command(*args) -> None:
        gcs.send(gcs.mav.command_long_encode(1, 1, *args))

    offboard = (mavlink.MAV_CMD_DO_SET_MODE, 0, custom, PX4_MAIN["OFFBOARD"], 0, 0, 0, 0, 0)
    try:
        assert wait_for(gcs, "HEARTBEAT", 20.0) is not None
        gcs.send(gcs.mav.param_set_encode(1, 1, b"GF_MAX_HOR_DIST", 3.0, REAL32))
        assert decode(param(gcs, "GF_MAX_HOR_DIST").param_value, REAL32) == 3.0
        stream(0.0, 0.5, 0.2)
        command(*offboard)
        command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        stream(0.0, 0.5, 2.0)  # up 1 m
        stream(1.5, 0.0, 5.0)  # north into the fence
        held, north_held = newest["HEARTBEAT"], newest["LOCAL_POSITION_NED"].x
        gcs.send(gcs.mav.param_set_encode(1, 1, b"GF_ACTION", encode(1, INT32), INT32))
        stream(5.0, 0.0, 0.2)
        command(*offboard)
        stream(5.0, 0.0, 8.0)  # north to the end of the world
        last = newest["HEARTBEAT"]
    finally:
        gcs.close()
        out = finish(proc)
    breaches = [t for t in texts if t.startswith("Geofence exceeded")]
    assert breaches[:1] == ["Geofence exceeded, holding position"], (texts, out)
    assert held.custom_mode == px4_loiter() and 2.7 < north_held <= 3.0, (north_held, out)
    assert "Geofence exceeded, warning" in texts and "Flight terminated: left the simulated world" in texts
    assert last.system_status == mavlink.MAV_STATE_FLIGHT_TERMINATION and not last.base_mode & 128, out
    assert "Traceback" not in out


def px4_loiter() -> int:
    from wpcanode.robots.quadrotor.px4.mavlink import px4_mode

    return px4_mode("AUTO", "LOITER")


def _north_east(lat0: float, lon0: float, north: float, east: float) -> tuple[int, int]:
    """lat, lon (1e-7 deg) of a point north / east of (lat0, lon0), by the tangent plane."""
    from wpcanode.robots.quadrotor.px4.frames import ned_to_geodetic

    lat, lon, _ = ned_to_geodetic((lat0, lon0, 0.0), (north, east, 0.0))
    return round(lat * 1e7), round(lon * 1e7)


def test_mavsdk_uploads_downloads_and_flies_a_mission():
    """MAVSDK's mission_raw as a user plans with PX4 (before: MISSION_COUNT and the rest unanswered):
    upload take-off, two waypoints and a landing (relative altitudes), download them back unchanged,
    arm, start: every item reached in order (MISSION_ITEM_REACHED), the landing at its point, disarmed."""
    import mavsdk
    from mavsdk.plugins.action.action import Action
    from mavsdk.plugins.mission_raw.mission_raw import MissionItem, MissionRaw
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    port = free_port()
    proc = vehicle(port, "--duration", "90")
    log = {}
    rel, f = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mavlink
    lat0, lon0 = 47.397742, 8.545594
    points = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.5, 1.0)]
    commands = [f.MAV_CMD_NAV_TAKEOFF, f.MAV_CMD_NAV_WAYPOINT, f.MAV_CMD_NAV_WAYPOINT, f.MAV_CMD_NAV_LAND]
    items = [MissionItem(i, rel, c, int(i == 0), 1, 0.0, 0.0, 0.0, float("nan"), *_north_east(lat0, lon0, n, e),
                         1.5 if c != f.MAV_CMD_NAV_LAND else 0.0, 0)
             for i, (c, (n, e)) in enumerate(zip(commands, points))]  # fmt: skip
    try:
        m = mavsdk.Mavsdk(mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK found no autopilot"
        mission, action, telemetry = MissionRaw(system), Action(system), Telemetry(system)
        deadline = time.monotonic() + 10.0
        while not telemetry.health_all_ok() and time.monotonic() < deadline:
            time.sleep(0.1)
        mission.upload_mission(items)
        back = mission.download_mission()
        action.arm()
        mission.start_mission()
        deadline, seen = time.monotonic() + 60.0, []
        while time.monotonic() < deadline and not (mission.is_mission_finished() and not telemetry.armed()):
            progress = mission.mission_progress()
            seen += [progress.current] if not seen or seen[-1] != progress.current else []
            time.sleep(0.1)
        log["finished"], log["armed"], log["progress"] = mission.is_mission_finished(), telemetry.armed(), seen
        p = telemetry.position_velocity_ned().position
        log["end"] = (p.north_m, p.east_m, p.down_m)
        m.destroy()
    finally:
        out = finish(proc)
    assert [(i.command, i.x, i.y, i.z, i.frame) for i in back] == [(i.command, i.x, i.y, i.z, i.frame) for i in items]
    assert log["finished"] and not log["armed"], (log, out)
    assert log["progress"][-1] == len(items) and log["progress"] == sorted(log["progress"]), (log, out)
    assert abs(log["end"][0] - 0.5) < 0.15 and abs(log["end"][1] - 1.0) < 0.15 and abs(log["end"][2]) < 0.05, log
    assert "mode AUTO.MISSION" in out and "Landing detected, disarmed" in out and "Traceback" not in out


def test_the_mission_protocol_answers_what_it_cannot_fly():
    """Over pymavlink: fence and rally lists downloaded as empty, cleared, their upload refused as
    unsupported; an item of a command the vehicle does not fly, one outside the arena, and a silent
    uploader each end the upload with PX4's MISSION_ACK result and keep the old mission; AUTO.MISSION
    with no mission refused."""
    port = free_port()
    proc = vehicle(port, "--duration", "40")
    gcs = Link(f"udpin:127.0.0.1:{port}", 255, 190)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    lat, lon = _north_east(47.397742, 8.545594, 1.0, 0.0)

    def ack(timeout: float = 3.0):
        return wait_for(gcs, "MISSION_ACK", timeout)

    def upload_one(command, x, y, z):
        gcs.send(gcs.mav.mission_count_encode(1, 1, 1, 0))
        assert wait_for(gcs, "MISSION_REQUEST_INT") is not None
        gcs.send(gcs.mav.mission_item_int_encode(1, 1, 0, rel, command, 1, 1, 0, 0, 0, 0, x, y, z, 0))
        return ack().type

    try:
        assert wait_for(gcs, "HEARTBEAT", 20.0) is not None
        results = {}
        for name, kind in (("fence", mavlink.MAV_MISSION_TYPE_FENCE), ("rally", mavlink.MAV_MISSION_TYPE_RALLY)):
            gcs.send(gcs.mav.mission_request_list_encode(1, 1, kind))
            results[f"{name} count"] = wait_for(gcs, "MISSION_COUNT").count
            gcs.send(gcs.mav.mission_clear_all_encode(1, 1, kind))
            results[f"{name} clear"] = ack().type
            gcs.send(gcs.mav.mission_count_encode(1, 1, 2, kind))
            results[f"{name} upload"] = ack().type
        results["waypoint"] = upload_one(mavlink.MAV_CMD_NAV_WAYPOINT, lat, lon, 1.0)
        results["camera item"] = upload_one(mavlink.MAV_CMD_DO_DIGICAM_CONTROL, lat, lon, 1.0)
        far_lat, far_lon = _north_east(47.397742, 8.545594, 50.0, 0.0)
        results["outside the arena"] = upload_one(mavlink.MAV_CMD_NAV_WAYPOINT, far_lat, far_lon, 1.0)
        gcs.send(gcs.mav.mission_count_encode(1, 1, 3, 0))  # then silence
        asked = [wait_for(gcs, "MISSION_REQUEST_INT", 1.0) for _ in range(3)]
        results["silent uploader"] = ack(5.0).type
        gcs.send(gcs.mav.mission_request_list_encode(1, 1, 0))
        results["kept"] = wait_for(gcs, "MISSION_COUNT").count
        gcs.send(gcs.mav.mission_clear_all_encode(1, 1, 0))
        results["clear"] = ack().type
        custom = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        gcs.send(
            gcs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, custom, PX4_MAIN["AUTO"], 4, 0, 0, 0, 0)
        )
        results["AUTO.MISSION"] = wait_for(gcs, "COMMAND_ACK", 3.0, lambda m: m.command == 176).result
    finally:
        gcs.close()
        out = finish(proc)
    a = mavlink
    assert results == {
        "fence count": 0, "fence clear": a.MAV_MISSION_ACCEPTED, "fence upload": a.MAV_MISSION_UNSUPPORTED,
        "rally count": 0, "rally clear": a.MAV_MISSION_ACCEPTED, "rally upload": a.MAV_MISSION_UNSUPPORTED,
        "waypoint": a.MAV_MISSION_ACCEPTED, "camera item": a.MAV_MISSION_UNSUPPORTED,
        "outside the arena": a.MAV_MISSION_DENIED, "silent uploader": a.MAV_MISSION_OPERATION_CANCELLED,
        "kept": 1, "clear": a.MAV_MISSION_ACCEPTED, "AUTO.MISSION": a.MAV_RESULT_TEMPORARILY_REJECTED,
    }, (results, out)  # fmt: skip
    assert all(r is not None and r.seq == 0 for r in asked)  # the request repeated while nothing came
    assert "Traceback" not in out
