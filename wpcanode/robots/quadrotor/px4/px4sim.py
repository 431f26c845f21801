"""A PX4-like vehicle on the wire around the Warp quadrotor world (``wpcanode vehicle``): what the
bridge is tested against, since no PX4 can be installed here.

It speaks as a PX4 quadrotor (HEARTBEAT with PX4's base/custom mode, COMMAND_ACK for arm/disarm,
mode changes (DO_SET_MODE and SET_MODE), land, take-off, return to launch, reposition,
REQUEST_MESSAGE and SET_MESSAGE_INTERVAL, as COMMAND_LONG or COMMAND_INT; TIMESYNC; PX4's parameter
protocol over its real settings: px4/params.py), streams telemetry at PX4's default rates in NED/FRD
and about a geodetic home (EXTENDED_SYS_STATE's landed state, SYS_STATUS health among them), and
follows in OFFBOARD SET_ATTITUDE_TARGET body-rate + normalised-thrust setpoints and
SET_POSITION_TARGET_LOCAL_NED position / velocity / acceleration (+ yaw) ones, the last kind received.
As PX4 does, it refuses OFFBOARD unless setpoints are live and leaves OFFBOARD when they stop for
COM_OF_LOSS_T (failsafe: COM_OBL_RC_ACT, hold position by default). Outside OFFBOARD
an armed vehicle holds its position with the cascaded PID (a PX4 position controller stand-in); a
disarmed one has its motors off. It starts on a pad, a ground plane at its start height that it
rests on and takes off from. Time is simulated: ``speed`` sim seconds per wall second, or
lock-step (``lockstep``): one control step per setpoint received, as fast as the bridge plans
(in OFFBOARD it waits up to LOCKSTEP_WAIT s of wall time for each), and real-time steps while none
arrive (before engaging, after a loss).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from ....core.config import real_number
from ....kernels import status as status_kernels
from ....kernels.quadrotor import tasks as task_kernels
from ..env import QuadrotorEnv, rest_states
from ..pid import CascadedPID
from ..scene import QuadrotorScene
from . import frames
from .mavlink import (
    PX4_AUTO_SUB,
    PX4_MAIN,
    Faults,
    Link,
    LinkError,
    ThrustMap,
    is_offboard,
    mavlink,
    px4_mode,
    px4_mode_name,
)
from .missions import MissionServer, enu_point
from .params import INT32, REAL32, Parameter, ParameterServer

# PX4's default stream rates on the offboard link (Hz).
DEFAULT_RATES = {
    "HEARTBEAT": 1.0,
    "ATTITUDE_QUATERNION": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ODOMETRY": 30.0,
    "ATTITUDE_TARGET": 10.0,
    "TIMESYNC": 1.0,
    "EXTENDED_SYS_STATE": 5.0,
    "SYS_STATUS": 5.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_RAW_INT": 10.0,  # PX4: at each GPS fix (unlimited); a 10 Hz receiver here
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "MISSION_CURRENT": 1.0,  # and at each change
}
# What SYS_STATUS reports present, enabled and healthy: the simulated vehicle's sensors are the true state
# (a perfect IMU, magnetometer, barometer and GPS), its pre-arm checks pass (what MAVSDK reads as armable),
# and its geofence (healthy unless breached: what MAVProxy reads)
SENSORS = (
    mavlink.MAV_SYS_STATUS_GEOFENCE
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | mavlink.MAV_SYS_STATUS_SENSOR_GPS
    | mavlink.MAV_SYS_STATUS_PREARM_CHECK
)
HOME = (47.397742, 8.545594, 488.0)  # lat, lon (deg), alt (m AMSL) of the local origin: PX4 SITL's default
PX4_VERSION = (1, 15, 0)  # the PX4 release whose behaviour this vehicle follows, in AUTOPILOT_VERSION
CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_FLIGHT_TERMINATION
)
REQUESTABLE = (*DEFAULT_RATES, "AUTOPILOT_VERSION")  # what MAV_CMD_REQUEST_MESSAGE can ask for
FORCE_DISARM = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that disarms in the air
LAND_SPEED = 0.7  # m/s, PX4's MPC_LAND_SPEED default
ON_GROUND = 0.02  # m above the pad: landed (with the speed below ON_GROUND_SPEED)
ON_GROUND_SPEED = 0.1  # m/s
# COM_OBL_RC_ACT, what PX4 does when offboard setpoints stop: the values implemented here (PX4's default is
# 0, Position; here 5, Hold, the vehicle's behaviour before the parameter existed: it has no RC to fly by)
OFFBOARD_LOSS_ACTIONS = {0: ("POSCTL", None), 4: ("AUTO", "LAND"), 5: ("AUTO", "LOITER")}
NAV_REACHED = 0.1  # m: a take-off altitude or a return point counts as reached this close
WAYPOINT_RADIUS = 0.2  # m: a mission waypoint's acceptance radius when its param2 gives none
FTP_NAK, FTP_UNKNOWN_COMMAND = 129, 7  # MAVLink FTP's NAK opcode and its "unknown command" error
TAKEOFF_ALT = 2.5  # m above the pad: PX4's MIS_TAKEOFF_ALT default
RTL_RETURN_ALT = 5.0  # m: PX4's RTL_RETURN_ALT is 60 m; here the arena is position_limit (20 m) across
FENCE = 0.8  # GF_MAX_HOR_DIST and GF_MAX_VER_DIST default: this share of the world's position_limit (PX4: 0, off;
# here the world ends at position_limit, so the fence is on)
# GF_ACTION, what a fence breach does (PX4's values; default 2, Hold, as PX4's)
FENCE_ACTIONS = {
    1: ("warning", None),
    2: ("holding position", ("AUTO", "LOITER")),
    3: ("returning", ("AUTO", "RTL")),
    5: ("landing", ("AUTO", "LAND")),
}
MAX_RATE = 1000.0  # Hz: the fastest stream SET_MESSAGE_INTERVAL may ask for
LOCKSTEP_WAIT = 2.0  # s of wall time a lock-step vehicle in OFFBOARD waits for the next setpoint (a planner
# slowed down by a loaded machine: 0.5 s was stepped past under four busy processes on two cores)
FLUSH_SLICE = 0.002  # s: a lock-step wait looks at its delayed packets at least this often
INPUT_BUDGET = 0.5  # the share of a real-time step's wall time the vehicle spends on incoming packets
# (the rest steps the world and streams): 10 000 COMMAND_LONG a second once took all of it, telemetry fell to ~1 Hz
# Telemetry faults (--telemetry-fault KIND@T, from sim second T): stop (every stream but HEARTBEAT
# stops), nan (attitude, position and odometry carry NaN), jump (position 110 m off), identity
# (the HEARTBEAT claims an ArduPilot rover).
TELEMETRY_FAULTS = ("stop", "nan", "jump", "identity")


def telemetry_fault(text: str | None) -> tuple[str, float] | None:
    if text is None:
        return None
    kind, _, at = text.partition("@")
    try:
        t = float(at)
    except ValueError:
        t = math.nan
    if kind not in TELEMETRY_FAULTS or not 0 <= t < 1e6:
        raise LinkError(f"--telemetry-fault {text!r}: expected KIND@SECONDS, KIND one of {', '.join(TELEMETRY_FAULTS)}")
    return kind, t


@dataclass(frozen=True)
class VehicleOptions:
    wind: str = "none"
    speed: float = 1.0  # sim seconds per wall second
    lockstep: bool = False  # one step per setpoint (real time while none arrive)
    offboard_loss_timeout: float = 1.0  # COM_OF_LOSS_T, s
    start: tuple[float, float, float] = (0.0, 0.0, 0.0)  # ENU, m
    home: tuple[float, float, float] = HOME  # lat, lon (deg), alt (m AMSL) of the local origin
    duration: float | None = None  # sim seconds before the vehicle stops (None: until stopped)
    telemetry_fault: tuple[str, float] | None = None  # (kind, sim second): TELEMETRY_FAULTS
    max_thrust: float | None = None  # N at normalised thrust 1 (default: the vehicle's motors' total)
    system: int = 1
    component: int = 1

    def __post_init__(self):
        for name in ("speed", "offboard_loss_timeout", "duration", "max_thrust", "system", "component"):
            v = getattr(self, name)
            optional = name in ("duration", "max_thrust")
            if (v is not None or not optional) and not real_number(v, finite=False):  # the range checks follow
                raise LinkError(f"{name} = {v!r}: expected a number")
        for name in ("system", "component"):
            if not isinstance(getattr(self, name), int):
                raise LinkError(f"{name} = {getattr(self, name)!r}: expected a MAVLink id from 1 to 255")
        if not 0 < self.speed <= 1000:
            raise LinkError(f"--speed {self.speed}: expected a positive factor up to 1000 (1 = real time)")
        if not 0 < self.offboard_loss_timeout <= 60:
            raise LinkError(f"--offboard-loss-timeout {self.offboard_loss_timeout}: expected seconds in (0, 60]")
        if self.duration is not None and not 0 < self.duration <= 86400:
            raise LinkError(f"--duration {self.duration}: expected sim seconds in (0, 86400]")
        if self.max_thrust is not None and not 0 < self.max_thrust < 1e6:
            raise LinkError(f"--max-thrust {self.max_thrust}: expected a positive thrust in N below 1e6")
        lat, lon, alt = self.home
        if not all(real_number(v) for v in self.home) or not (
            abs(lat) <= 89 and abs(lon) <= 180 and -500 <= alt <= 9000
        ):
            raise LinkError(f"--home {self.home}: expected lat (|lat| <= 89), lon (|lon| <= 180) in deg, alt in m AMSL")
        for name in ("system", "component"):
            if not 1 <= getattr(self, name) <= 255:
                raise LinkError(f"{name} = {getattr(self, name)}: expected a MAVLink id from 1 to 255")


@dataclass
class _Command:
    """A command as COMMAND_LONG carries it: what a COMMAND_INT or a SET_MODE is answered as."""

    command: int
    params: tuple[float, ...]
    source: object  # the message it came in: its sender gets the COMMAND_ACK

    def __getattr__(self, name):
        if name.startswith("param") and name[5:].isdigit():
            return self.params[int(name[5:]) - 1]
        raise AttributeError(name)

    def get_srcSystem(self):
        return self.source.get_srcSystem()

    def get_srcComponent(self):
        return self.source.get_srcComponent()

    @staticmethod
    def of_int(msg, home_alt: float) -> _Command:
        """x, y in degrees for a global frame (INT32_MAX: unused, NaN), z in m AMSL (relative frames: above
        home); in a local frame x, y as given."""
        f = mavlink
        global_frames = (f.MAV_FRAME_GLOBAL, f.MAV_FRAME_GLOBAL_INT, f.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                         f.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)  # fmt: skip
        scale = 1e-7 if msg.frame in global_frames else 1.0
        x, y = (math.nan if v == 2**31 - 1 else v * scale for v in (msg.x, msg.y))
        relative = msg.frame in (f.MAV_FRAME_GLOBAL_RELATIVE_ALT, f.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
        z = msg.z + home_alt if relative else msg.z
        return _Command(msg.command, (msg.param1, msg.param2, msg.param3, msg.param4, x, y, z), msg)

    @staticmethod
    def of_set_mode(msg) -> _Command:
        main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
        return _Command(mavlink.MAV_CMD_DO_SET_MODE, (msg.base_mode, main, sub, 0.0, 0.0, 0.0, 0.0), msg)


class _HoldReference:
    """The cascaded PID's reference (1, 12) [p, v, a, jerk]: a position to hold."""

    def __init__(self, device):
        self.reference = wp.zeros((1, task_kernels.REFERENCE_WIDTH), dtype=float, device=device)

    def hold(self, position) -> None:
        self.track(position, np.zeros(3), np.zeros(3))

    def track(self, position, velocity, acceleration) -> None:
        """A moving reference: position, velocity and acceleration feed-forward (ENU)."""
        row = np.zeros((1, task_kernels.REFERENCE_WIDTH), np.float32)
        row[0, :3], row[0, 3:6], row[0, 6:9] = position, velocity, acceleration
        self.reference.assign(row)


class SimulatedVehicle:
    def __init__(
        self, scene: QuadrotorScene, link: Link, options: VehicleOptions | None = None, device: str = "cpu", log=print
    ):
        options = options or VehicleOptions()
        self.scene, self.link, self.options, self.log = scene, link, options, log
        self.env = QuadrotorEnv(scene, 1, wind=options.wind, device=device, max_steps=2**30)
        self.env.ground = options.start[2]  # the pad it starts on
        self.env.reset(0, initial_state=rest_states(1, [options.start]))
        self.hold_ref = _HoldReference(self.env.device)
        self.hold_ref.hold(options.start)
        self.pid = CascadedPID(self.env, self.hold_ref)
        self.command = wp.zeros((1, 4), dtype=float, device=self.env.device)
        self.thrust_map = ThrustMap(options.max_thrust or scene.vehicle.max_thrust)
        self.armed, self.mode = False, px4_mode("POSCTL")
        self.setpoint: np.ndarray | None = None  # [T N, wx, wy, wz FLU]
        self.target: tuple | None = None  # SET_POSITION_TARGET_LOCAL_NED: (p, v, a NED, used (9,) bool, yaw)
        self.setpoint_kind = "rates"  # which of the two the vehicle follows in OFFBOARD: the last one received
        self.setpoint_time = -math.inf  # sim time of the last setpoint
        self.rates = dict(DEFAULT_RATES)
        self.next_due = {name: 0.0 for name in self.rates}
        self.t = 0.0  # sim seconds
        self._state = self._read_state()
        self._new_setpoint = False
        self.fault: str | None = None  # the telemetry fault in effect now
        self.offboard_loss_timeout, self.offboard_loss_action = options.offboard_loss_timeout, 5
        self.land_speed, self.takeoff_alt, self.rtl_return_alt = LAND_SPEED, TAKEOFF_ALT, RTL_RETURN_ALT
        limit = scene.simulation.position_limit
        self.fence_horizontal, self.fence_vertical, self.fence_action = FENCE * limit, FENCE * limit, 2
        self.fence_breached = self.terminated = False
        self.inside = np.asarray(options.start, float)  # the last position inside the fence
        self.nav_target, self.rtl_phase, self.land_xy = np.asarray(options.start, float), "climb", np.zeros(2)
        self.params = ParameterServer(self._parameters(), link.mav, link.send, self._event)
        pad_amsl = options.home[2] + options.start[2]
        self.missions = MissionServer(
            link.mav, link.send, self._event,
            lambda relative, lat, lon, alt: enu_point(options.home, scene.simulation.position_limit, options.start[2],
                                                      relative, lat, lon, alt, pad_amsl),
        )  # fmt: skip
        self.leg: tuple | None = None  # the mission item being flown: (index, where it began, reached at)

    def _parameters(self) -> list[Parameter]:
        """The vehicle's settings under PX4's names; each set changes what it names."""
        mg, limit = self.scene.vehicle.mass * self.scene.vehicle.gravity, self.scene.simulation.position_limit
        gains, full = self.pid.gains, self.thrust_map.max_thrust

        def setter(name):
            return lambda value: setattr(self, name, value)

        return [
            # the hover thrust the position controller assumes (normalised): its mass estimate
            Parameter(
                "MPC_THR_HOVER",
                REAL32,
                0.05,
                0.95,
                lambda: gains.mass_scale * mg / full,
                lambda v: setattr(gains, "mass_scale", v * full / mg),
            ),  # fmt: skip
            Parameter("MPC_LAND_SPEED", REAL32, 0.1, 5.0, lambda: self.land_speed, setter("land_speed")),
            Parameter("MIS_TAKEOFF_ALT", REAL32, 0.5, 15.0, lambda: self.takeoff_alt, setter("takeoff_alt")),
            Parameter("RTL_RETURN_ALT", REAL32, 0.5, 15.0, lambda: self.rtl_return_alt, setter("rtl_return_alt")),
            Parameter(
                "MPC_XY_VEL_MAX", REAL32, 0.1, 20.0, lambda: gains.speed_max, lambda v: setattr(gains, "speed_max", v)
            ),  # fmt: skip
            Parameter(
                "COM_OF_LOSS_T", REAL32, 0.01, 60.0, lambda: self.offboard_loss_timeout, setter("offboard_loss_timeout")
            ),  # fmt: skip
            Parameter(
                "COM_OBL_RC_ACT",
                INT32,
                0,
                7,
                lambda: self.offboard_loss_action,
                setter("offboard_loss_action"),
                allowed=tuple(OFFBOARD_LOSS_ACTIONS),
            ),  # fmt: skip
            Parameter(
                "GF_ACTION",
                INT32,
                0,
                5,
                lambda: self.fence_action,
                setter("fence_action"),
                allowed=tuple(FENCE_ACTIONS),
            ),  # fmt: skip
            Parameter("GF_MAX_HOR_DIST", REAL32, 1.0, limit, lambda: self.fence_horizontal, setter("fence_horizontal")),
            Parameter("GF_MAX_VER_DIST", REAL32, 1.0, limit, lambda: self.fence_vertical, setter("fence_vertical")),
        ]

    # -- the loop --------------------------------------------------------------------------------
    def run(self) -> None:
        dt, wall0, tick = self.env.dt, time.monotonic(), 0
        try:
            while self.options.duration is None or self.t < self.options.duration:
                if self.options.lockstep:
                    # In OFFBOARD a slow planner is waited for, not stepped past in real time
                    # (which made lock-step flights depend on the machine's load).
                    flying = self.armed and is_offboard(self.mode) and self._setpoints_live()
                    self._await_setpoint(time.monotonic() + (LOCKSTEP_WAIT if flying else dt))
                else:  # INPUT_BUDGET of the step at most: a flood waits in the socket, telemetry keeps its rate
                    budget_end = time.monotonic() + INPUT_BUDGET * dt / self.options.speed
                    while time.monotonic() < budget_end and (msg := self.link.recv(0.0)) is not None:
                        self._handle(msg)
                self._supervise()
                self.env.step(self._command())  # disarmed: motors off, it rests on (or falls to) the pad
                self._state = self._read_state()
                self._stream()
                self.link.flush()
                tick += 1
                self.t = tick * dt
                delay = wall0 + self.t / self.options.speed - time.monotonic()
                if delay > 0 and not self.options.lockstep:
                    time.sleep(delay)
        finally:
            self.link.close()

    def _await_setpoint(self, deadline: float) -> None:
        """Lock-step: handle messages until a new setpoint arrives or the wall-clock deadline passes."""
        self._new_setpoint = False
        while not self._new_setpoint:
            self.link.flush()  # delayed packets (--latency) go out on time while it waits, not once per step
            left = deadline - time.monotonic()
            msg = self.link.recv(min(left, FLUSH_SLICE)) if left > 0 else self.link.recv(0.0)
            if msg is None:
                if left <= 0:
                    return
                continue
            self._handle(msg)

    def _event(self, text: str, severity: int = mavlink.MAV_SEVERITY_INFO) -> None:
        self.log(f"vehicle t={self.t:7.2f}s: {text}")
        self.link.send(self.link.mav.statustext_encode(severity, text.encode()[:50]))

    def _read_state(self):
        x = self.env.x.numpy()[0].copy()
        return x[:10], x[10:13]

    def _setpoints_live(self) -> bool:
        return self.t - self.setpoint_time <= self.offboard_loss_timeout

    def on_ground(self) -> bool:
        x = self._state[0]
        return x[2] <= self.env.ground + ON_GROUND and float(np.linalg.norm(x[3:6])) < ON_GROUND_SPEED

    def _supervise(self) -> None:
        """PX4's offboard loss failsafe, and the AUTO modes' navigation: take-off to its altitude
        (then hold), return to launch (climb to RTL_RETURN_ALT, fly over the pad, land), land."""
        if self.armed and is_offboard(self.mode) and not self._setpoints_live():
            main, sub = OFFBOARD_LOSS_ACTIONS[self.offboard_loss_action]
            self._set_mode(px4_mode(main, sub))
            action = "landing" if sub == "LAND" else "holding position"
            self._event(f"Failsafe: offboard setpoints lost, {action}", mavlink.MAV_SEVERITY_CRITICAL)
        self.missions.tick(self.t)
        if not self.armed:
            return
        p = self._state[0][:3]
        self._fence(p)
        if not self.armed:
            return
        if self.mode == px4_mode("AUTO", "TAKEOFF") and abs(p[2] - self.nav_target[2]) < NAV_REACHED:
            self._set_mode(px4_mode("AUTO", "LOITER"))  # PX4 holds where the take-off ends
            self.hold_ref.hold(self.nav_target)
        elif self.mode == px4_mode("AUTO", "RTL"):
            pad = np.asarray(self.options.start, float)
            if self.rtl_phase == "climb" and p[2] >= self.nav_target[2] - NAV_REACHED:
                self.rtl_phase, self.nav_target = "return", np.array([pad[0], pad[1], self.nav_target[2]])
                self.hold_ref.hold(self.nav_target)
            elif self.rtl_phase == "return" and np.hypot(*(p[:2] - pad[:2])) < NAV_REACHED:
                self.rtl_phase, self.land_xy = "land", pad[:2].copy()
            elif self.rtl_phase == "land":
                self._descend(p)
        elif self.mode == px4_mode("AUTO", "LAND"):
            self._descend(p)
        elif self.mode == px4_mode("AUTO", "MISSION"):
            self._fly_mission(p)

    def _fly_mission(self, p) -> None:
        """AUTO.MISSION: each item in turn with the position controller; MISSION_ITEM_REACHED and
        MISSION_CURRENT as each is done; after the last, it holds there (NAV_LAND: landed and disarmed;
        NAV_RETURN_TO_LAUNCH: AUTO.RTL)."""
        m = self.missions
        if m.current >= len(m.items):
            return
        if self.leg is None or self.leg[0] != m.current:
            self.leg = (m.current, p.copy(), None)
        index, start, reached = self.leg
        item = m.items[index]
        target = np.where(np.isnan(item.point), start, item.point)
        if item.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._item_done()
            self._set_mode(px4_mode("AUTO", "RTL"))
            return
        if item.command == mavlink.MAV_CMD_NAV_LAND:  # over the point first, then down, then disarmed
            if reached is None and np.hypot(*(p[:2] - target[:2])) > NAV_REACHED:
                self.hold_ref.hold([target[0], target[1], p[2]])
            else:
                self.leg, self.land_xy = (index, start, reached or self.t), target[:2]
                self._descend(p)
                if not self.armed:
                    self._item_done()
            return
        self.hold_ref.hold(target)
        close = abs(p[2] - target[2]) < NAV_REACHED if item.command == mavlink.MAV_CMD_NAV_TAKEOFF else (
            np.linalg.norm(p - target) < (item.radius or WAYPOINT_RADIUS))  # fmt: skip
        if close and reached is None:
            self.leg = (index, start, self.t)
        elif reached is not None and self.t - reached >= item.hold_s:
            self._item_done()

    def _item_done(self) -> None:
        m = self.missions
        self.link.send(self.link.mav.mission_item_reached_encode(m.current))
        m.current += 1
        self.link.send(m.current_message())

    def _fence(self, p) -> None:
        """PX4's geofence about the pad (GF_MAX_HOR_DIST, GF_MAX_VER_DIST; GF_ACTION on the breach), and the
        world's own end: past position_limit the world stops, which the vehicle reports as a flight
        termination (motors off, a STATUSTEXT, MAV_STATE_FLIGHT_TERMINATION), never a silent freeze."""
        if self.env.status.numpy()[0] & status_kernels.STATUS_OUT_OF_BOUNDS:
            self.armed, self.terminated = False, True
            self._event("Flight terminated: left the simulated world", mavlink.MAV_SEVERITY_EMERGENCY)
            return
        pad = np.asarray(self.options.start, float)
        outside = np.hypot(*(p[:2] - pad[:2])) > self.fence_horizontal or p[2] - pad[2] > self.fence_vertical
        if outside and not self.fence_breached:
            what, mode = FENCE_ACTIONS[self.fence_action]
            self._event(f"Geofence exceeded, {what}", mavlink.MAV_SEVERITY_CRITICAL)
            if mode is not None:
                self._set_mode(px4_mode(*mode))
            if mode == ("AUTO", "LOITER"):
                self.hold_ref.hold(self.inside)  # back to its last point inside, as PX4 holds
        if not outside:
            self.inside = p.copy()
        self.fence_breached = outside

    def _descend(self, p) -> None:
        """Down at MPC_LAND_SPEED over land_xy; on the pad, disarm."""
        if p[2] <= self.env.ground + ON_GROUND:
            self.armed = False
            self._event("Landing detected, disarmed")
        else:
            target = max(p[2] - self.land_speed * 0.5, self.env.ground)
            self.hold_ref.hold([self.land_xy[0], self.land_xy[1], target])

    def _set_mode(self, mode: int) -> None:
        if mode != self.mode:
            self.mode = mode
            p = self._state[0][:3]
            self.hold_ref.hold(p)  # every non-offboard mode starts by holding here
            if mode == px4_mode("AUTO", "LAND"):
                self.land_xy = p[:2].copy()
            if mode == px4_mode("AUTO", "MISSION"):
                self.leg = None  # the current item starts again from here
            if mode == px4_mode("AUTO", "RTL"):
                self.rtl_phase = "climb"
                self.nav_target = np.array([p[0], p[1], max(p[2], self.env.ground + self.rtl_return_alt)])
                self.hold_ref.hold(self.nav_target)
            self._event(f"mode {px4_mode_name(mode)}")

    def _take_off(self, altitude_amsl: float) -> int:
        """NAV_TAKEOFF: up to ``altitude_amsl`` (NaN: MIS_TAKEOFF_ALT above the pad) in AUTO.TAKEOFF."""
        if not self.armed:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # PX4: arm first
        p = self._state[0][:3]
        pad_amsl = self.options.home[2] + self.options.start[2]
        height = self.takeoff_alt if not math.isfinite(altitude_amsl) else altitude_amsl - pad_amsl
        if not 0 < height < self.scene.simulation.position_limit:
            return mavlink.MAV_RESULT_DENIED
        self._set_mode(px4_mode("AUTO", "TAKEOFF"))
        self.nav_target = np.array([p[0], p[1], self.env.ground + height])
        self.hold_ref.hold(self.nav_target)
        return mavlink.MAV_RESULT_ACCEPTED

    def _reposition(self, lat: float, lon: float, alt: float) -> int:
        """DO_REPOSITION: hold at (lat, lon deg, alt m AMSL), NaN keeping that coordinate, in AUTO.LOITER."""
        if not self.armed:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        p = self._state[0][:3]
        here = frames.ned_to_geodetic(self.options.home, frames.world_vector_enu_to_ned(p))
        lat, lon, alt = (v if math.isfinite(v) else h for v, h in zip((lat, lon, alt), here))
        if not (abs(lat) <= 90 and abs(lon) <= 180):
            return mavlink.MAV_RESULT_DENIED
        target = frames.world_vector_ned_to_enu(frames.geodetic_to_ned(self.options.home, lat, lon, alt))
        if np.linalg.norm(target) >= self.scene.simulation.position_limit or target[2] < self.env.ground:
            self._event("Reposition outside the arena or below the pad: refused", mavlink.MAV_SEVERITY_WARNING)
            return mavlink.MAV_RESULT_DENIED
        self._set_mode(px4_mode("AUTO", "LOITER"))
        self.hold_ref.hold(target)
        return mavlink.MAV_RESULT_ACCEPTED

    def _command(self) -> wp.array:
        if not self.armed:
            self.command.zero_()
            return self.command
        if is_offboard(self.mode) and self.setpoint_kind == "rates" and self.setpoint is not None:
            self.command.assign(self.setpoint[None].astype(np.float32))
            return self.command
        if is_offboard(self.mode) and self.setpoint_kind == "target" and self.target is not None:
            self._track_target()
        return self.pid()

    def _track_target(self) -> None:
        """A position target as PX4's position controller flies it, per axis: a given position is held
        (a given velocity and acceleration feed forward), a velocity alone is tracked from where the
        vehicle is, an acceleration alone is fed forward at its velocity; a given yaw turns the heading."""
        p_sp, v_sp, a_sp, used, yaw = self.target
        x = self._state[0]
        p_now, v_now = frames.world_vector_enu_to_ned(x[:3]), frames.world_vector_enu_to_ned(x[3:6])
        has_p, has_v, has_a = used[:3], used[3:6], used[6:9]
        p_ref = np.where(has_p, p_sp, p_now)
        v_ref = np.where(has_v, v_sp, np.where(has_p, 0.0, v_now))
        a_ref = np.where(has_a, a_sp, 0.0)
        to_enu = frames.world_vector_ned_to_enu
        self.hold_ref.track(to_enu(p_ref), to_enu(v_ref), to_enu(a_ref))
        if yaw is not None:
            self.pid.gains.yaw = math.pi / 2 - yaw  # NED heading (from north, clockwise) -> ENU (from east)

    # -- incoming --------------------------------------------------------------------------------
    def _handle(self, msg) -> None:
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            if msg.target_system not in (0, self.options.system):
                return
            if (
                not msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                or msg.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
            ):
                return  # only body rates + thrust are followed (type_mask 128)
            rates = frames.body_vector_frd_to_flu([msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate])
            if not np.all(np.isfinite(rates)) or not math.isfinite(msg.thrust):
                return
            self.setpoint = np.array([self.thrust_map.newtons(msg.thrust), *rates])
            self.setpoint_kind, self.setpoint_time, self._new_setpoint = "rates", self.t, True
        elif kind == "SET_POSITION_TARGET_LOCAL_NED":
            target = self._position_target(msg)
            if target is not None:
                self.target = target
                self.setpoint_kind, self.setpoint_time, self._new_setpoint = "target", self.t, True
        elif kind in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system in (0, self.options.system) and msg.target_component in (0, self.options.component):
                self._command_long(msg if kind == "COMMAND_LONG" else _Command.of_int(msg, self.options.home[2]))
        elif kind == "SET_MODE":  # as PX4: the same as DO_SET_MODE, acknowledged as it
            if msg.target_system == self.options.system:
                self._command_long(_Command.of_set_mode(msg))
        elif kind.startswith("MISSION_"):
            if getattr(msg, "target_system", self.options.system) in (0, self.options.system):
                self.missions.handle(msg, self.t)
        elif kind == "FILE_TRANSFER_PROTOCOL" and msg.target_system in (0, self.options.system):
            self.link.send(self._ftp_nak(msg))
        elif kind in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            if msg.target_system in (0, self.options.system):
                self.params.handle(msg)
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self.link.send(self.link.mav.timesync_encode(time.monotonic_ns(), msg.ts1))

    def _ftp_nak(self, msg):
        """MAVLink FTP is not served: every request is answered NAK UnknownCommand at once (PX4 serves it;
        MAVProxy and QGroundControl then fetch parameters with PARAM_REQUEST_LIST instead of timing out)."""
        request = bytes(msg.payload)
        seq = (int.from_bytes(request[0:2], "little") + 1) & 0xFFFF
        reply = bytearray(251)
        reply[0:2], reply[2] = seq.to_bytes(2, "little"), request[2]  # sequence, session
        reply[3], reply[4], reply[5] = FTP_NAK, 1, request[3]  # opcode, data size, the request's opcode
        reply[12] = FTP_UNKNOWN_COMMAND
        return self.link.mav.file_transfer_protocol_encode(0, msg.get_srcSystem(), msg.get_srcComponent(), reply)

    def _position_target(self, msg) -> tuple | None:
        """SET_POSITION_TARGET_LOCAL_NED under PX4's type-mask rules, or None for one not followed: another
        system, a frame other than LOCAL_NED, force setpoints, nothing given, a non-finite value used."""
        mask = msg.type_mask
        if msg.target_system not in (0, self.options.system) or msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return None
        if mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET:
            return None
        values = np.array([msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz, msg.afx, msg.afy, msg.afz], np.float64)
        used = np.array([not mask & (1 << i) for i in range(9)])
        if not used.any() or not np.all(np.isfinite(values[used])):
            return None
        yaw = msg.yaw if not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE and math.isfinite(msg.yaw) else None
        return values[:3], values[3:6], values[6:9], used, yaw

    def _ack(self, msg, result: int) -> None:
        self.link.send(
            self.link.mav.command_ack_encode(msg.command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())
        )

    def _mode(self, msg) -> int | None:
        """DO_SET_MODE's PX4 custom mode, or None for anything PX4 does not have (as PX4 checks:
        custom mode flag set, a real main mode, AUTO with one of its sub-modes, others with none;
        NaN marks an unused sub-mode, MAVLink's convention)."""
        base, main, sub = msg.param1, msg.param2, 0.0 if math.isnan(msg.param3) else msg.param3
        if not all(math.isfinite(v) and v == int(v) and 0 <= v <= 255 for v in (base, main, sub)):
            return None
        base, main, sub = int(base), int(main), int(sub)
        if not base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or main not in PX4_MAIN.values():
            return None
        if (main == PX4_MAIN["AUTO"]) != (sub != 0) or (sub and sub not in PX4_AUTO_SUB.values()):
            return None
        return (main << 16) | (sub << 24)

    def _command_long(self, msg) -> None:
        c, ok, rejected = msg.command, mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        if c == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            if msg.param1 == 1.0:
                if not self.armed:
                    self.armed = True
                    self.hold_ref.hold(self._state[0][:3])
                    self.pid.reset()
                    self._event("armed")
                self._ack(msg, ok)
            elif msg.param1 != 0.0:
                self._ack(msg, mavlink.MAV_RESULT_DENIED)  # neither arm (1) nor disarm (0): NaN, inf, 0.5
            elif not self.on_ground() and msg.param2 != FORCE_DISARM:
                self._ack(msg, mavlink.MAV_RESULT_DENIED)  # PX4 refuses to disarm in the air unless forced
            else:
                if self.armed:  # an event for the change only, as PX4 (a disarmed vehicle just acknowledges)
                    self.armed = False
                    self._event("disarmed")
                self._ack(msg, ok)
        elif c == mavlink.MAV_CMD_DO_SET_MODE:
            mode = self._mode(msg)
            if mode is None:
                self._ack(msg, mavlink.MAV_RESULT_DENIED)
            elif is_offboard(mode) and not self._setpoints_live():
                self._ack(msg, rejected)  # PX4: no offboard without a live setpoint stream
                self._event("Offboard refused: no setpoint stream", mavlink.MAV_SEVERITY_WARNING)
            elif mode == px4_mode("AUTO", "TAKEOFF"):
                self._ack(msg, self._take_off(math.nan))  # to MIS_TAKEOFF_ALT, as NAV_TAKEOFF
            elif mode == px4_mode("AUTO", "MISSION") and self.missions.current >= len(self.missions.items):
                self._ack(msg, rejected)  # PX4 without a mission, or with its last item done
                self._event("Mission: no mission to fly", mavlink.MAV_SEVERITY_WARNING)
            else:
                self._set_mode(mode)
                self._ack(msg, ok)
        elif c == mavlink.MAV_CMD_NAV_LAND:
            self._set_mode(px4_mode("AUTO", "LAND"))
            self._ack(msg, ok)
        elif c == mavlink.MAV_CMD_MISSION_START:
            first = int(msg.param1) if math.isfinite(msg.param1) and 0 <= msg.param1 < len(self.missions.items) else 0
            if not self.missions.items:
                self._ack(msg, rejected)
            else:
                self.missions.current, self.leg = first, None
                self._set_mode(px4_mode("AUTO", "MISSION"))
                self._ack(msg, ok)
        elif c == mavlink.MAV_CMD_NAV_TAKEOFF:
            self._ack(msg, self._take_off(msg.param7))
        elif c == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            if self.armed:
                self._set_mode(px4_mode("AUTO", "RTL"))
            self._ack(msg, ok if self.armed else rejected)
        elif c == mavlink.MAV_CMD_DO_REPOSITION:
            self._ack(msg, self._reposition(msg.param5, msg.param6, msg.param7))
        elif c in (mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                   mavlink.MAV_CMD_GET_HOME_POSITION):  # fmt: skip
            name = self._requested(msg)
            self._ack(msg, ok if name else mavlink.MAV_RESULT_DENIED)
            if name:
                self.link.send(self._message(name))
        elif c == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_id, us = msg.param1, msg.param2  # us: -1 stop, 0 default, > 0 the interval
            known = math.isfinite(msg_id) and msg_id == int(msg_id) and int(msg_id) in mavlink.mavlink_map
            name = mavlink.mavlink_map[int(msg_id)].msgname if known else None
            if name not in self.rates or not (us in (-1.0, 0.0) or 1e6 / MAX_RATE <= us < 1e9):
                self._ack(msg, mavlink.MAV_RESULT_DENIED)
            else:
                self.rates[name] = DEFAULT_RATES[name] if us == 0 else (0.0 if us < 0 else 1e6 / us)
                self._ack(msg, ok)
        else:
            self._ack(msg, mavlink.MAV_RESULT_UNSUPPORTED)

    @staticmethod
    def _requested(msg) -> str | None:
        """The message a request command asks for (None: none this vehicle sends)."""
        if msg.command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            return "AUTOPILOT_VERSION" if msg.param1 == 1 else None
        if msg.command == mavlink.MAV_CMD_GET_HOME_POSITION:
            return "HOME_POSITION"
        known = math.isfinite(msg.param1) and msg.param1 == int(msg.param1) and int(msg.param1) in mavlink.mavlink_map
        name = mavlink.mavlink_map[int(msg.param1)].msgname if known else None
        return name if name in REQUESTABLE else None

    # -- outgoing --------------------------------------------------------------------------------
    def _stream(self) -> None:
        fault = self.options.telemetry_fault
        self.fault = fault[0] if fault is not None and self.t >= fault[1] else None
        for name, rate in self.rates.items():
            if rate <= 0 or self.t < self.next_due[name] or (self.fault == "stop" and name != "HEARTBEAT"):
                continue
            self.next_due[name] = max(self.next_due[name] + 1.0 / rate, self.t)
            self.link.send(self._message(name))

    def _message(self, name: str):
        mav, ms, (x, w) = self.link.mav, int(self.t * 1000), self._state
        p, v = frames.world_vector_enu_to_ned(x[:3]), frames.world_vector_enu_to_ned(x[3:6])
        q = frames.attitude_enu_flu_to_ned_frd(x[6:10])
        rate = frames.body_vector_flu_to_frd(w)
        if self.fault == "nan":
            p, q = np.full(3, math.nan), np.full(4, math.nan)
        elif self.fault == "jump":
            p = p + np.array([110.0, 0.0, 0.0])
        if name == "HEARTBEAT":
            base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
            status = mavlink.MAV_STATE_ACTIVE if self.armed else mavlink.MAV_STATE_STANDBY
            status = mavlink.MAV_STATE_FLIGHT_TERMINATION if self.terminated else status
            if self.fault == "identity":
                kind, autopilot = mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
            else:
                kind, autopilot = mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4
            return mav.heartbeat_encode(kind, autopilot, base, self.mode, status)
        if name == "ATTITUDE_QUATERNION":
            return mav.attitude_quaternion_encode(ms, *q, *rate, [0.0] * 4)
        if name == "LOCAL_POSITION_NED":
            return mav.local_position_ned_encode(ms, *p, *v)
        if name == "ODOMETRY":  # PX4: pose in LOCAL_NED, velocity in BODY_FRD
            v_body = frames.quat_wxyz_to_matrix(q).T @ v
            nan21 = [math.nan] * 21
            return mav.odometry_encode(
                int(self.t * 1e6),
                mavlink.MAV_FRAME_LOCAL_NED,
                mavlink.MAV_FRAME_BODY_FRD,
                *p,
                list(q),
                *v_body,
                *rate,
                nan21,
                nan21,
                0,
                mavlink.MAV_ESTIMATOR_TYPE_VIO,
                100,
            )
        if name == "ATTITUDE_TARGET":
            sp = self.setpoint if self.setpoint is not None else np.zeros(4)
            r = frames.body_vector_flu_to_frd(sp[1:])
            return mav.attitude_target_encode(
                ms,
                mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                [1.0, 0.0, 0.0, 0.0],
                *r,
                self.thrust_map.normalised(sp[0]),
            )
        if name == "TIMESYNC":
            return mav.timesync_encode(0, time.monotonic_ns())
        if name in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "HOME_POSITION"):
            return self._geodetic(name, ms, p, v, q)
        if name == "SYS_STATUS":  # no battery is simulated: voltage, current and charge "unknown"
            health = SENSORS & ~mavlink.MAV_SYS_STATUS_GEOFENCE if self.fence_breached else SENSORS
            return mav.sys_status_encode(SENSORS, SENSORS, health, 0, 65535, -1, -1, 0, 0, 0, 0, 0, 0)
        if name == "BATTERY_STATUS":
            return mav.battery_status_encode(0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO,
                                             32767, [65535] * 10, -1, -1, -1, -1)  # fmt: skip
        if name == "AUTOPILOT_VERSION":
            major, minor, patch = PX4_VERSION
            version = (major << 24) | (minor << 16) | (patch << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
            return mav.autopilot_version_encode(CAPABILITIES, version, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                self.options.system)  # fmt: skip
        if name == "MISSION_CURRENT":
            return self.missions.current_message()
        if name == "EXTENDED_SYS_STATE":
            if self.on_ground():
                landed = mavlink.MAV_LANDED_STATE_ON_GROUND
            elif self.mode == px4_mode("AUTO", "LAND"):
                landed = mavlink.MAV_LANDED_STATE_LANDING
            else:
                landed = mavlink.MAV_LANDED_STATE_IN_AIR
            return mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, landed)
        raise KeyError(name)

    def _geodetic(self, name: str, ms: int, p, v, q):
        """GLOBAL_POSITION_INT, GPS_RAW_INT (a perfect 3-D fix of the true state) and HOME_POSITION (the
        pad), on the tangent plane about ``home`` (frames.ned_to_geodetic)."""
        mav, home = self.link.mav, self.options.home
        if name == "HOME_POSITION":
            pad = frames.world_vector_enu_to_ned(self.options.start)
            lat, lon, alt = frames.ned_to_geodetic(home, pad)
            return mav.home_position_encode(round(lat * 1e7), round(lon * 1e7), round(alt * 1e3), *pad,
                                            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(self.t * 1e6))  # fmt: skip
        if not np.all(np.isfinite(p)):  # the nan telemetry fault: no fix
            lat = lon = alt = 0.0
        else:
            lat, lon, alt = frames.ned_to_geodetic(home, p)
        pad_alt = home[2] - frames.world_vector_enu_to_ned(self.options.start)[2]
        yaw = math.degrees(math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))) % 360
        cm = [round(float(c) * 100) for c in v]
        if name == "GLOBAL_POSITION_INT":
            above_pad = round((alt - pad_alt) * 1e3)
            heading = round(yaw * 100) % 36000 if math.isfinite(yaw) else 65535  # unknown (the nan fault)
            return mav.global_position_int_encode(ms, round(lat * 1e7), round(lon * 1e7), round(alt * 1e3),
                                                  above_pad, *cm, heading)  # fmt: skip
        ground = math.hypot(v[0], v[1])
        course = math.degrees(math.atan2(v[1], v[0])) % 360 if ground > 0.01 else 0.0
        return mav.gps_raw_int_encode(int(self.t * 1e6), mavlink.GPS_FIX_TYPE_3D_FIX, round(lat * 1e7),
                                      round(lon * 1e7), round(alt * 1e3), 100, 100, round(ground * 100),
                                      round(course * 100) % 36000, 12)  # fmt: skip


def run_vehicle(
    scene: QuadrotorScene,
    url: str,
    options: VehicleOptions,
    faults: Faults | None = None,
    key: bytes | None = None,
    tlog: str | None = None,
    device: str = "cpu",
    log=print,
) -> SimulatedVehicle:
    """Run the simulated vehicle until its duration ends or Ctrl-C; returns it (its final state)."""
    link = Link(url, options.system, options.component, tlog=tlog, key=key, faults=faults or Faults())
    vehicle = SimulatedVehicle(scene, link, options, device, log)
    pace = "lock-step" if options.lockstep else f"speed x{options.speed:g}"
    log(f"vehicle: PX4-like quadrotor {options.system}/{options.component} on {url}, wind {options.wind}, {pace}")
    try:
        vehicle.run()
    except KeyboardInterrupt:
        log("vehicle: stopped")
    return vehicle
