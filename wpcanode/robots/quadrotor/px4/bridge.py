"""The PX4 offboard bridge (``wpcanode fly``): the wpcanode planner flying a PX4-style autopilot over
MAVLink 2 with SET_ATTITUDE_TARGET body-rate + normalised-thrust setpoints (type_mask 128).

Threads: one receiver (telemetry, heartbeats, acks into ``Telemetry`` under a lock), one sender
(the latest setpoint at a steady rate, the companion HEARTBEAT at 1 Hz, TIMESYNC), and the caller's
thread, which plans at the control rate. Frames change once, where telemetry enters and where the
setpoint leaves (wpcanode.frames).

The planner runs on a one-world mirror of the engine's quadrotor whose state is overwritten from
telemetry every control step: ``oracle`` plans through the nominal simulator (no wind knowledge),
a Phase 2 checkpoint with the learned model and z~ = h(history) from the flight's own history.

The link's delay: a setpoint planned on a sample the vehicle took some time ago reaches it later
still, and MPPI does not model that delay (a 40 ms one-way latency made hover flights swing past
1 m). In real time the bridge first carries the sample forward through the nominal simulator with
the setpoints it sent since: as many control steps as the loop's delay (the TIMESYNC round trip,
the sample's age on arrival here and the planning time) spans. Inbound plus outbound is the round
trip whatever their split, so no clock synchronisation is needed, and the setpoints the vehicle
applies over that span are the last ones sent.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass, field

import numpy as np

from ....core.config import ConfigError, real_number
from ..env import QuadrotorEnv, rest_states
from ..scene import QuadrotorScene
from ..tasks import Task
from . import frames
from .mavlink import (
    MULTICOPTER_TYPES,
    ONBOARD_COMPONENT,
    PX4_MAIN,
    Link,
    LinkError,
    ThrustMap,
    is_offboard,
    mavlink,
    px4_mode,
    px4_mode_name,
)


class OffboardLost(Exception):
    """The vehicle left OFFBOARD during the flight (the bridge never re-engages on its own)."""


class FlightAborted(Exception):
    """The bridge ended the flight itself (telemetry invalid or stale past ``abort_after``, the
    autopilot's identity changed, an error after arming): it lands the vehicle and says why."""


# Bounds of plausible telemetry: outside them a sample is rejected (and counted), never planned on.
MAX_BODY_RATE = 50.0  # rad/s; gyros saturate near 35 (2000 deg/s)
MAX_SPEED = 100.0  # m/s
MAX_POSITION = 1e5  # m from the local origin
UNIT_QUATERNION_TOLERANCE = 0.01  # | |q| - 1 |
MAX_DURATION = 86400.0  # s: one flight at most a day, so every time is finite and fits the step counter
LOCKSTEP_STALE = 1.0  # s of wall time without an attitude from a lock-step vehicle before holding
MAX_AHEAD = 10  # control steps at most that a sample is carried forward (beyond, the nominal model is no guide)
RTT_SAMPLES = 9  # TIMESYNC round trips the delay is the median of
PLAN_SAMPLES = 25  # planning times the delay is the median of
CONFIRM_GRACE = 2.5  # s a command's effect is still looked for in the HEARTBEAT after its last attempt (1 Hz)


@dataclass(frozen=True)
class FlyOptions:
    task: str = "hover"  # hover | circle (about the goal)
    goal: tuple[float, float, float] = (0.0, 0.0, 1.0)  # ENU, m
    duration: float = 10.0  # s of planned flight before the exit action
    rate: float = 50.0  # Hz of the setpoint stream
    stale_after: float = 0.25  # s without valid attitude or position telemetry before holding
    abort_after: float = 1.0  # s of holding (telemetry stale or invalid) before the flight is aborted: LAND
    max_jump_speed: float = 20.0  # m/s: a position sample further than this x the time since the last + 1 m is rejected
    heartbeat_timeout: float = 5.0  # s to find the autopilot, and the longest gap between its heartbeats
    ack_timeout: float = 1.0  # s per command attempt
    retries: int = 3
    prestream: float = 1.0  # s of setpoints before OFFBOARD is asked for (PX4 needs a live stream)
    on_exit: str = "land"  # land | disarm: after the flight, on Ctrl-C
    land_timeout: float = 30.0  # s to wait for the vehicle to report disarmed after an aborted flight's LAND
    max_thrust: float | None = None  # N at normalised thrust 1 (default: the vehicle file's motors' total)
    system: int | None = None  # our system id (default: the autopilot's); our component is 191
    final_window: float = 2.0  # s at the end of the flight the RMSE is taken over
    lockstep: bool = False  # a lock-step vehicle: plan at the pace of its attitude messages, no repeating stream
    approach_speed: float = 0.5  # m/s: the goal (circle centre) moves from the engage position to --goal at this speed
    max_error: float = 1.0  # m: a tracking error above it aborts the flight (LAND), never "completed"
    max_sink: float = 0.5  # m: sinking more than this below the engage position (towards the ground) aborts it
    predict_delay: bool = True  # real time: carry each sample forward over the loop's delay before planning

    def __post_init__(self):
        if self.task not in ("hover", "circle"):
            raise ConfigError(f"--task {self.task!r}: expected hover or circle")
        if self.on_exit not in ("land", "disarm"):
            raise ConfigError(f"--on-exit {self.on_exit!r}: expected land or disarm")
        limits = {  # name: (largest value, unit); every one must be positive and finite
            "duration": (MAX_DURATION, "s"),
            "rate": (1000.0, "Hz"),
            "stale_after": (60.0, "s"),
            "abort_after": (600.0, "s"),
            "max_jump_speed": (1000.0, "m/s"),
            "heartbeat_timeout": (3600.0, "s"),
            "ack_timeout": (60.0, "s"),
            "prestream": (60.0, "s"),
            "land_timeout": (3600.0, "s"),
            "final_window": (MAX_DURATION, "s"),
            "approach_speed": (100.0, "m/s"),
            "max_error": (MAX_POSITION, "m"),
            "max_sink": (MAX_POSITION, "m"),
        }
        for name, (largest, unit) in limits.items():
            value = getattr(self, name)
            if not (real_number(value) and 0 < value <= largest):
                raise ConfigError(f"{name} = {value}: expected a positive number of {unit} up to {largest:g}")
        thrust = self.max_thrust
        if thrust is not None and not (real_number(thrust) and 0 < thrust < 1e6):
            raise ConfigError(f"max_thrust = {self.max_thrust}: expected a positive thrust in N below 1e6")
        if not isinstance(self.predict_delay, bool):
            raise ConfigError(f"predict_delay = {self.predict_delay!r}: expected true or false")
        if not (real_number(self.retries) and isinstance(self.retries, int) and 1 <= self.retries <= 100):
            raise ConfigError(f"retries = {self.retries}: expected a whole number from 1 to 100")
        if self.system is not None and not (
            real_number(self.system) and isinstance(self.system, int) and 1 <= self.system <= 255
        ):
            raise ConfigError(f"system = {self.system}: expected a MAVLink system id from 1 to 255")
        if len(self.goal) != 3 or not all(real_number(g) and abs(g) < MAX_POSITION for g in self.goal):
            raise ConfigError(f"goal = {self.goal}: expected x,y,z in m, finite and within {MAX_POSITION:g}")


@dataclass
class Telemetry:
    """The latest valid telemetry in the engine's frames, with local receive times (time.monotonic)."""

    position: np.ndarray | None = None  # ENU
    velocity: np.ndarray | None = None  # ENU
    attitude: np.ndarray | None = None  # [x, y, z, w] FLU -> ENU
    body_rate: np.ndarray | None = None  # FLU
    position_time: float = -math.inf
    attitude_time: float = -math.inf
    position_stamp: float = -math.inf  # the vehicle's own time of the sample (s since its boot)
    attitude_stamp: float = -math.inf
    heartbeat_time: float = -math.inf
    custom_mode: int = 0
    armed: bool = False
    acks: dict = field(default_factory=dict)  # command id -> (result, receive time)
    status_texts: list = field(default_factory=list)
    rtt_s: deque = field(default_factory=lambda: deque(maxlen=RTT_SAMPLES))  # TIMESYNC round trips, s
    rejected: Counter = field(default_factory=Counter)  # reason -> samples not used
    last_rejected: str | None = None
    foreign_messages: int = 0  # from other system/component ids on the autopilot's address
    abort: str | None = None  # why the flight must end now (the autopilot's identity changed)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def fresh(self, now: float, stale_after: float, lockstep: bool) -> bool:
        """Both streams younger than ``stale_after``: in wall time, or for a lock-step vehicle (whose
        clock runs at the planner's pace, not the wall's) the position in the vehicle's own time
        against the attitude the vehicle just answered with."""
        if lockstep:
            behind = self.attitude_stamp - self.position_stamp
            return now - self.attitude_time <= LOCKSTEP_STALE and behind <= stale_after
        return now - self.position_time <= stale_after and now - self.attitude_time <= stale_after

    def reject(self, reason: str) -> None:
        self.rejected[reason.split(":")[0]] += 1
        self.last_rejected = reason


def _unit_quaternion(q) -> bool:
    return _finite(q, 1.1) and abs(float(np.linalg.norm(q)) - 1.0) <= UNIT_QUATERNION_TOLERANCE


def _finite(values, bound: float) -> bool:
    v = np.asarray(values, np.float64)
    return bool(np.all(np.isfinite(v)) and np.all(np.abs(v) <= bound))


class Bridge:
    def __init__(
        self,
        scene: QuadrotorScene,
        link: Link,
        model: str,
        options: FlyOptions | None = None,
        device: str = "cpu",
        log=print,
    ):
        options = options or FlyOptions()
        self.scene, self.link, self.options, self.log = scene, link, options, log
        self.telemetry = Telemetry()
        self.thrust_map = ThrustMap(options.max_thrust or scene.vehicle.max_thrust)
        self.hover = np.array([scene.vehicle.hover_thrust, 0.0, 0.0, 0.0])
        self._setpoint = self.hover.copy()  # [T N, wx, wy, wz FLU]; the sender repeats the latest
        self._streaming = threading.Event()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self.autopilot: tuple[int, int] | None = None
        self.boot = time.monotonic()
        self._sent_at = -math.inf  # when the last setpoint left
        self._sent = deque(maxlen=MAX_AHEAD + 1)  # the setpoint of each of the last flight steps, oldest first
        self._plan_times: list[float] = []  # s each plan() call of the flight took
        self.ahead: list[int] = []  # control steps each planned sample was carried forward
        self._planned_on = -math.inf  # the receive time of the attitude the last step used
        self._lockstep_wait = 0.1  # s: how long a lock-step flight waits for the vehicle's answer (4x its mean)
        self._flying = False
        self.arm_sent = False
        self._planner(model, device)

    # -- planner ---------------------------------------------------------------------------------
    def _planner(self, model: str, device: str) -> None:
        from ....planning.controllers import LearnedMPPI, OracleMPPI

        o = self.options
        scene = dataclasses.replace(
            self.scene, task=dataclasses.replace(self.scene.task, centre=tuple(float(g) for g in o.goal))
        )
        self.env = QuadrotorEnv(scene, 1, wind="none", device=device, max_steps=2**30)
        self.env.reset(0, initial_state=rest_states(1))
        self.task = Task(scene, "goal" if o.task == "hover" else "circle", 1, self.env.device)
        if model == "oracle":
            self.controller = OracleMPPI(self.env, self.task)
        else:
            self.controller = LearnedMPPI(self.env, self.task, model)
            if not self.controller.from_history:
                raise ConfigError(
                    f"--model {model}: a Phase 1 checkpoint plans with privileged wind information that a vehicle "
                    "does not report; expected a Phase 2 (or CaDM / meta) checkpoint or 'oracle'"
                )
        # one control step at rest, then forgotten: every kernel is compiled or loaded here, on the ground, not in the
        # first control step of a flight (a cold kernel cache takes seconds on the CPU device)
        self.controller()
        self.controller.reset()

    def delay_steps(self, now: float) -> int:
        """Control steps between the latest sample and the moment a setpoint sent now takes effect:
        the median TIMESYNC round trip + the sample's age here + the planning time, in whole steps
        (0 in lock-step, before a round trip, a sample and a setpoint, or with predict_delay off)."""
        if self.options.lockstep or not self.options.predict_delay:
            return 0
        with self.telemetry.lock:
            rtts, received = list(self.telemetry.rtt_s), self.telemetry.attitude_time
        if not rtts or not self._sent or not math.isfinite(received):
            return 0
        planning = float(np.median(self._plan_times[-PLAN_SAMPLES:])) if self._plan_times else 0.0
        delay = float(np.median(rtts)) + max(now - received, 0.0) + planning
        return min(int(delay / self.env.dt), MAX_AHEAD, len(self._sent) - 1)

    def carry_forward(self, ahead: int) -> None:
        """The planner mirror's state: the latest sample stepped ``ahead`` control steps through the
        nominal simulator with the last ``ahead`` setpoints sent, its motors spun up by the one before."""
        t = self.telemetry
        with t.lock:
            x = np.concatenate([t.position, t.velocity, t.attitude, t.body_rate]).astype(np.float32)
        sent = list(self._sent)[len(self._sent) - ahead - 1 :] or [self._setpoint]
        self.env.x.assign(x[None])
        self.env.motor_speed.assign(np.full((1, 4), self.scene.vehicle.motor_speed(sent[0][0]), np.float32))
        for u in sent[1:]:
            self.env.step(u[None].astype(np.float32))

    def plan(self, step: int) -> np.ndarray:
        """One planner step from the latest telemetry: the command [T, wx, wy, wz] (FLU). The sample
        is first carried ``delay_steps`` forward through the nominal simulator with the setpoints sent
        over that span (the motors from the one before it)."""
        t0 = time.perf_counter()
        ahead = self.delay_steps(time.monotonic())
        self.carry_forward(ahead)
        self.env.step_count.assign(np.array([step], np.int32))
        self.ahead.append(ahead)
        command = self.controller().numpy()[0].astype(np.float64)
        self._plan_times.append(time.perf_counter() - t0)
        return command

    def reference(self, step: int) -> np.ndarray:
        self.env.step_count.assign(np.array([step], np.int32))
        self.task.write_reference(self.env.step_count)
        return self.task.reference.numpy()[0, :3].copy()

    # -- connection --------------------------------------------------------------------------------
    def connect(self) -> None:
        """Find the autopilot (a PX4 multicopter HEARTBEAT) within heartbeat_timeout, take its system
        id with component 191, and start the receiver and sender threads."""
        deadline = time.monotonic() + self.options.heartbeat_timeout
        while True:
            left = deadline - time.monotonic()
            msg = self.link.recv(left) if left > 0 else None
            if msg is None:
                raise LinkError(
                    f"no autopilot HEARTBEAT on {self.link.url} within {self.options.heartbeat_timeout:g} s: "
                    "is the vehicle sending to this address and port?"
                )
            if msg.get_type() != "HEARTBEAT" or msg.type in (mavlink.MAV_TYPE_GCS, mavlink.MAV_TYPE_ONBOARD_CONTROLLER):
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            if msg.autopilot != mavlink.MAV_AUTOPILOT_PX4 or msg.type not in MULTICOPTER_TYPES:
                raise LinkError(
                    f"peer {src[0]}/{src[1]} is not a PX4 multicopter (autopilot {msg.autopilot}, type {msg.type}): "
                    "expected MAV_AUTOPILOT_PX4 (12) and a multirotor type"
                )
            if src[1] == ONBOARD_COMPONENT:
                raise LinkError(
                    f"the autopilot uses component {ONBOARD_COMPONENT}, the bridge's own: expected any other"
                )
            break
        self.autopilot = src
        self.link.lock_peer()  # from now on only the autopilot's address is heard and answered
        self.link.set_ids(self.options.system or src[0], ONBOARD_COMPONENT)
        self._on_message(msg)
        self.log(f"fly: autopilot {src[0]}/{src[1]} ({px4_mode_name(msg.custom_mode)}) on {self.link.url}")
        for fn in (self._receive, self._send):
            th = threading.Thread(target=fn, daemon=True)
            th.start()
            self._threads.append(th)

    def _receive(self) -> None:
        while not self._stop.is_set():
            msg = self.link.recv(0.05)
            if msg is None:
                continue
            if (msg.get_srcSystem(), msg.get_srcComponent()) == self.autopilot:
                self._on_message(msg)
            else:
                with self.telemetry.lock:
                    self.telemetry.foreign_messages += 1

    def _position(self, t: Telemetry, now: float, stamp: float, p_ned, v_ned) -> None:
        """A position/velocity sample (NED), kept if finite, in bounds and no jump from the last kept one."""
        if not (_finite(p_ned, MAX_POSITION) and _finite(v_ned, MAX_SPEED)):
            return t.reject(f"position: not finite or out of bounds ({list(p_ned)}, {list(v_ned)})")
        p = frames.world_vector_ned_to_enu(p_ned)
        if t.position is not None:
            jump, gap = float(np.linalg.norm(p - t.position)), now - t.position_time
            if jump > self.options.max_jump_speed * gap + 1.0:
                return t.reject(f"position jump: {jump:.1f} m in {gap:.3f} s")
        t.position, t.velocity, t.position_time = p, frames.world_vector_ned_to_enu(v_ned), now
        t.position_stamp = stamp

    def _on_message(self, msg) -> None:
        t, now, kind = self.telemetry, time.monotonic(), msg.get_type()
        with t.lock:
            if kind == "HEARTBEAT":
                if msg.autopilot != mavlink.MAV_AUTOPILOT_PX4 or msg.type not in MULTICOPTER_TYPES:
                    t.abort = (
                        f"the autopilot's HEARTBEAT changed to autopilot {msg.autopilot}, type {msg.type} "
                        "(expected PX4 and a multirotor): not the vehicle this flight engaged"
                    )
                    return
                t.heartbeat_time, t.custom_mode = now, msg.custom_mode
                t.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "ATTITUDE_QUATERNION":
                q, w = [msg.q1, msg.q2, msg.q3, msg.q4], [msg.rollspeed, msg.pitchspeed, msg.yawspeed]
                if not _unit_quaternion(q):
                    return t.reject(f"attitude: not a unit quaternion ({q})")
                if not _finite(w, MAX_BODY_RATE):
                    return t.reject(f"body rate: not finite or above {MAX_BODY_RATE:g} rad/s ({w})")
                t.attitude = frames.attitude_ned_frd_to_enu_flu(q)
                t.body_rate = frames.body_vector_frd_to_flu(w)
                t.attitude_time, t.attitude_stamp = now, msg.time_boot_ms * 1e-3
            elif kind == "LOCAL_POSITION_NED":
                self._position(t, now, msg.time_boot_ms * 1e-3, [msg.x, msg.y, msg.z], [msg.vx, msg.vy, msg.vz])
            elif kind == "ODOMETRY" and msg.frame_id == mavlink.MAV_FRAME_LOCAL_NED:
                v = np.array([msg.vx, msg.vy, msg.vz])
                if msg.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:  # PX4: velocity in the body frame
                    if not _unit_quaternion(msg.q):
                        return t.reject(f"odometry: attitude not a unit quaternion ({list(msg.q)})")
                    v = frames.quat_wxyz_to_matrix(msg.q) @ v
                elif msg.child_frame_id != mavlink.MAV_FRAME_LOCAL_NED:
                    return
                self._position(t, now, msg.time_usec * 1e-6, [msg.x, msg.y, msg.z], v)
            elif kind == "COMMAND_ACK":
                t.acks[msg.command] = (msg.result, now)
            elif kind == "STATUSTEXT":
                t.status_texts.append(msg.text)
            elif kind == "TIMESYNC" and msg.tc1 != 0:
                t.rtt_s.append((time.monotonic_ns() - msg.ts1) * 1e-9)
        if kind == "TIMESYNC" and msg.tc1 == 0:  # the autopilot's request: answer with our clock
            self.link.send(self.link.mav.timesync_encode(time.monotonic_ns(), msg.ts1))

    def _send(self) -> None:
        period, next_second, tick = 1.0 / self.options.rate, 0.0, time.monotonic()
        mav = self.link.mav
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_second:  # 1 Hz: our HEARTBEAT and a TIMESYNC request
                self.link.send(
                    mav.heartbeat_encode(
                        mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                        mavlink.MAV_AUTOPILOT_INVALID,
                        0,
                        0,
                        mavlink.MAV_STATE_ACTIVE,
                    )
                )
                self.link.send(mav.timesync_encode(0, time.monotonic_ns()))
                next_second = now + 1.0
            if self._streaming.is_set() and not self._flying:
                self.send_setpoint()  # in flight the flight loop sends each setpoint the moment it is planned
            elif self._flying and not self.options.lockstep and now - self._sent_at > 2.5 * period:
                self.send_setpoint()  # a keep-alive if the flight loop falls behind (PX4's offboard loss timer)
            tick += period
            time.sleep(max(tick - time.monotonic(), 0.0))

    def send_setpoint(self) -> None:
        """SET_ATTITUDE_TARGET of the latest command: body rates FRD + normalised thrust (type_mask 128)."""
        self._sent_at = time.monotonic()
        sp = self._setpoint
        rates = frames.body_vector_flu_to_frd(sp[1:])
        self.link.send(
            self.link.mav.set_attitude_target_encode(
                int((time.monotonic() - self.boot) * 1000) & 0xFFFFFFFF,
                *self.autopilot,
                mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                [1.0, 0.0, 0.0, 0.0],
                *rates,
                self.thrust_map.normalised(sp[0]),
            )
        )

    # -- commands --------------------------------------------------------------------------------
    def command(self, command: int, *params: float, what: str, confirmed=None) -> None:
        """COMMAND_LONG with retries until ACCEPTED (IN_PROGRESS waits on within the attempt,
        TEMPORARILY_REJECTED and silence try again); any other result, known or not, raises. With
        ``confirmed`` (a predicate on the telemetry: the vehicle's HEARTBEAT shows the command done), a
        lost ACK does not fail the command once the vehicle shows it carried it out."""
        p = [*params, *[0.0] * (7 - len(params))]
        result = None

        def done() -> bool:
            if confirmed is not None and confirmed():
                self.log(f"fly: {what}: no COMMAND_ACK, the vehicle's heartbeat shows it done")
                return True
            return False

        for attempt in range(self.options.retries):
            sent = time.monotonic()
            self.link.send(self.link.mav.command_long_encode(*self.autopilot, command, attempt, *p))
            deadline, result = sent + self.options.ack_timeout, None
            while time.monotonic() < deadline:
                with self.telemetry.lock:
                    ack = self.telemetry.acks.get(command)
                if ack and ack[1] >= sent and ack[0] != mavlink.MAV_RESULT_IN_PROGRESS:
                    result = ack[0]
                    break
                if result is None and done():
                    return
                time.sleep(0.01)
            if result == mavlink.MAV_RESULT_ACCEPTED:
                return
            if result is not None and result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                break
        if result is None and confirmed is not None:  # every ACK lost: the next heartbeats may still show it
            deadline = time.monotonic() + CONFIRM_GRACE
            while time.monotonic() < deadline:
                if done():
                    return
                time.sleep(0.01)
        if result is None:
            name = "no COMMAND_ACK"
        elif result in mavlink.enums["MAV_RESULT"]:
            name = mavlink.enums["MAV_RESULT"][result].name
        else:
            name = f"unknown MAV_RESULT {result}"
        raise LinkError(f"{what}: {name} after {attempt + 1} attempt(s)")

    def _seen(self, check):
        """A predicate for ``command(confirmed=...)``: ``check(telemetry)`` under the lock."""

        def seen() -> bool:
            with self.telemetry.lock:
                return check(self.telemetry)

        return seen

    def land(self) -> None:
        """NAV_LAND, done once the vehicle's HEARTBEAT shows AUTO.LAND or it disarmed (on the ground)."""
        landing = px4_mode("AUTO", "LAND")
        self.command(mavlink.MAV_CMD_NAV_LAND, what="land",
                     confirmed=self._seen(lambda t: t.custom_mode == landing or not t.armed))  # fmt: skip

    def engage(self) -> None:
        """Stream setpoints, switch to OFFBOARD, arm, and confirm both from the vehicle's heartbeat."""
        self._setpoint = self.hover.copy()
        self._streaming.set()
        time.sleep(self.options.prestream)
        self.command(
            mavlink.MAV_CMD_DO_SET_MODE,
            mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            PX4_MAIN["OFFBOARD"],
            what="OFFBOARD mode",
            confirmed=self._seen(lambda t: is_offboard(t.custom_mode)),
        )
        self.arm_sent = True  # from here on, whatever happens, the flight ends with the vehicle landed
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, what="arm", confirmed=self._seen(lambda t: t.armed))
        deadline = time.monotonic() + self.options.heartbeat_timeout
        while time.monotonic() < deadline:
            with self.telemetry.lock:
                engaged = (
                    self.telemetry.armed
                    and is_offboard(self.telemetry.custom_mode)
                    and self.telemetry.attitude is not None
                )
            if engaged:
                self.log("fly: OFFBOARD and armed")
                return
            time.sleep(0.02)
        raise LinkError(
            f"the vehicle's heartbeat did not confirm OFFBOARD + armed within {self.options.heartbeat_timeout:g} s"
        )

    def fly(self) -> dict:
        """Plan at the control rate for ``duration`` s; returns the flight's summary. Raises
        FlightAborted (telemetry invalid or stale for ``abort_after`` s, the autopilot's identity
        changed) and OffboardLost."""
        o, t, dt = self.options, self.telemetry, self.env.dt
        steps, errors, stale_events, stale_since = int(round(o.duration / dt)), [], 0, None
        with t.lock:
            p0 = t.position.copy()
        lowest = float(p0[2])
        goal = np.asarray(o.goal, np.float64)
        ramp_steps = np.linalg.norm(goal - p0) / (o.approach_speed * dt)
        start = time.monotonic()
        self._flying = True
        for k in range(steps):
            # Plan on the newest attitude: wait for one newer than the last plan used (lock-step: the
            # vehicle's answer to our setpoint; real time: until this step's slot ends), then send
            # the setpoint at once. Planning at a fixed phase of the wall clock and leaving the send
            # to a repeating stream added up to two periods of delay, which the planner does not
            # model: under CPU load that delay made real-time flights oscillate (issue 16).
            if o.lockstep:
                self._await_attitude(time.monotonic() + self._lockstep_wait)
            else:  # never ahead of the wall clock by more than half a step, never waiting past the slot
                time.sleep(max(start + (k - 0.5) * dt - time.monotonic(), 0.0))
                self._await_attitude(start + (k + 1) * dt)
            with t.lock:
                if o.lockstep and t.attitude_time > self._planned_on:  # the vehicle's answer time, smoothed
                    answer = min(t.attitude_time - self._sent_at, 0.1)
                    self._lockstep_wait = min(max(0.9 * self._lockstep_wait + 0.1 * 4 * answer, 0.01), 0.1)
                self._planned_on = t.attitude_time
            self.task.set_centre(p0 + (goal - p0) * min(1.0, k / ramp_steps if ramp_steps > 0 else 1.0))
            now = time.monotonic()
            with t.lock:
                mode, armed, beat, abort = t.custom_mode, t.armed, t.heartbeat_time, t.abort
            if abort:
                raise FlightAborted(abort)
            if now - beat > o.heartbeat_timeout:
                raise FlightAborted(f"autopilot heartbeat lost for {now - beat:.1f} s")
            if not (is_offboard(mode) and armed):
                raise OffboardLost(
                    f"the vehicle left OFFBOARD (now {px4_mode_name(mode)}{'' if armed else ', disarmed'}) "
                    f"{now - start:.1f} s into the flight; not re-engaging"
                )
            if t.fresh(now, o.stale_after, o.lockstep):
                if stale_since is not None:
                    self.log("fly: telemetry back, planning again")
                stale_since = None
                self._setpoint = self.plan(k)
                with t.lock:
                    p = t.position.copy()
                errors.append((k * dt, float(np.linalg.norm(p - self.reference(k)))))
                lowest = min(lowest, float(p[2]))
                if errors[-1][1] > o.max_error:
                    raise FlightAborted(f"tracking error {errors[-1][1]:.2f} m above --max-error {o.max_error:g} m "
                                        f"{k * dt:.2f} s into the flight")  # fmt: skip
                if p[2] < p0[2] - o.max_sink:
                    raise FlightAborted(f"{p0[2] - p[2]:.2f} m below the engage height, past --max-sink "
                                        f"{o.max_sink:g} m, {k * dt:.2f} s into the flight")  # fmt: skip
            else:
                if stale_since is None:
                    stale_events, stale_since = stale_events + 1, now
                    with t.lock:
                        why = f" (last rejected: {t.last_rejected})" if t.last_rejected else ""
                    self.log(f"fly: telemetry stale or invalid (> {o.stale_after:g} s){why}: holding level")
                elif now - stale_since > o.abort_after:
                    with t.lock:
                        why = f"; last rejected: {t.last_rejected}" if t.last_rejected else ""
                    raise FlightAborted(f"no valid telemetry for {now - stale_since + o.stale_after:.2f} s{why}")
                self._setpoint = self.hover.copy()
            self._sent.append(self._setpoint.copy())
            self.send_setpoint()
        final = [e for tt, e in errors if tt >= o.duration - o.final_window]
        with t.lock:
            position = None if t.position is None else t.position.tolist()
            rtt = float(np.median(t.rtt_s)) if t.rtt_s else None
        return {
            "task": o.task,
            "goal": list(o.goal),
            "duration_s": o.duration,
            "flight_wall_s": time.monotonic() - start,
            "planned_steps": len(errors),
            "stale_events": stale_events,
            "rmse_final_m": float(np.sqrt(np.mean(np.square(final)))) if final else None,
            "max_error_final_m": float(np.max(final)) if final else None,
            "max_error_m": max((e for _, e in errors), default=None),
            "engage_z_m": float(p0[2]),
            "lowest_z_m": lowest,
            "final_position": position,
            "plan_ms_mean": 1e3 * float(np.mean(self._plan_times)) if self._plan_times else None,
            "timesync_rtt_ms": None if rtt is None else 1e3 * rtt,  # the median of the last RTT_SAMPLES
            "delay_steps_mean": float(np.mean(self.ahead)) if self.ahead else None,
        }

    def _await_attitude(self, deadline: float) -> None:
        """Wait for an attitude message newer than the last one planned on, or until ``deadline``
        (then the caller plans on what it has, or holds if that is stale)."""
        while time.monotonic() < deadline:
            with self.telemetry.lock:
                if self.telemetry.attitude_time > self._planned_on:
                    return
            time.sleep(0.0005)

    def finish(self) -> None:
        """The exit action (land, or disarm by force)."""
        if self.options.on_exit == "land":
            self.land()
            self.log("fly: landing")
        else:
            self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0, what="disarm",
                         confirmed=self._seen(lambda t: not t.armed))  # fmt: skip
            self.log("fly: disarmed")

    def land_and_wait(self, reason: str) -> str:
        """The abort: say why (STATUSTEXT, in the .tlog too), stop the setpoints, LAND, and wait for
        the vehicle to report itself disarmed on the ground. Never raises; returns what happened."""
        self.log(f"fly: aborting: {reason}")
        self._streaming.clear()
        self._flying = False
        try:
            text = f"wpcanode abort: {reason}"[:50].encode()
            self.link.send(self.link.mav.statustext_encode(mavlink.MAV_SEVERITY_CRITICAL, text))
            self.land()
        except Exception as err:  # noqa: BLE001 - the abort goes on: report, then wait for the vehicle
            self.log(f"fly: LAND not confirmed ({err})")
        self.log("fly: landing")
        with self.telemetry.lock:
            if self.telemetry.abort:  # the heartbeats are no longer the engaged vehicle's: nothing to wait on
                return "unconfirmed"
        deadline = time.monotonic() + self.options.land_timeout
        while time.monotonic() < deadline:
            with self.telemetry.lock:
                if not self.telemetry.armed:
                    self.log("fly: landed and disarmed")
                    return "landed"
            time.sleep(0.05)
        self.log(f"fly: still armed {self.options.land_timeout:g} s after LAND: the pilot must take over")
        return "still_armed"

    def close(self) -> None:
        self._streaming.clear()
        self._stop.set()
        for th in self._threads:
            th.join(timeout=1.0)
        self.link.close()


def run_fly(
    scene: QuadrotorScene,
    url: str,
    model: str,
    options: FlyOptions,
    tlog: str | None = None,
    key: bytes | None = None,
    device: str = "cpu",
    log=print,
    faults=None,
) -> dict:
    """connect -> engage -> fly -> land/disarm. Returns the summary with ``outcome``: completed,
    interrupted, offboard_lost (the vehicle's failsafe has it) or aborted (the bridge landed it:
    ``reason``, ``landing``). Once arming was asked for, any error ends in LAND before it propagates.
    LinkError before that (no or wrong peer, a refused mode) propagates after closing."""
    from .mavlink import Faults

    link = Link(url, options.system or 1, ONBOARD_COMPONENT, tlog=tlog, key=key, faults=faults or Faults())
    try:
        bridge = Bridge(scene, link, model, options, device, log)
    except BaseException:
        link.close()
        raise
    try:
        bridge.connect()
        try:
            bridge.engage()
            summary = bridge.fly() | {"outcome": "completed"}
            bridge.finish()
        except KeyboardInterrupt:
            log("fly: interrupted")
            summary = {"outcome": "interrupted"}
            bridge.finish()
        except OffboardLost as err:
            log(f"fly: {err}")
            summary = {"outcome": "offboard_lost", "reason": str(err)}
        except BaseException as err:
            if not bridge.arm_sent:
                raise
            reason = str(err) if isinstance(err, FlightAborted) else f"{type(err).__name__}: {err}"
            summary = {"outcome": "aborted", "reason": reason, "landing": bridge.land_and_wait(reason)}
            if not isinstance(err, (FlightAborted, LinkError)):
                raise
    finally:
        bridge.close()
    with bridge.telemetry.lock:
        summary["rejected_telemetry"] = dict(bridge.telemetry.rejected)
        summary["foreign_messages"] = bridge.telemetry.foreign_messages
    summary["foreign_datagrams"] = link.foreign_datagrams
    summary["tlog"] = tlog
    summary["status_texts"] = list(bridge.telemetry.status_texts)
    return summary
