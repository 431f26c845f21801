"""The PX4 offboard bridge (``wpcanode fly``): the wpcanode planner flying a PX4-style autopilot over
MAVLink 2 with SET_ATTITUDE_TARGET body-rate + normalised-thrust setpoints (type_mask 128).

Threads: one receiver (telemetry, heartbeats, acks into ``Telemetry`` under a lock), one sender
(the latest setpoint at a steady rate, the companion HEARTBEAT at 1 Hz, TIMESYNC), and the caller's
thread, which plans at the control rate. Frames change once, where telemetry enters and where the
setpoint leaves (wpcanode.frames).

The planner runs on a one-world mirror of the engine's quadrotor whose state is overwritten from
telemetry every control step: ``oracle`` plans through the nominal simulator (no wind knowledge),
a Phase 2 checkpoint with the learned model and z~ = h(history) from the flight's own history.
"""

from __future__ import annotations

import dataclasses
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from ....core.config import ConfigError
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
    px4_mode_name,
)


class OffboardLost(Exception):
    """The vehicle left OFFBOARD during the flight (the bridge never re-engages on its own)."""


@dataclass(frozen=True)
class FlyOptions:
    task: str = "hover"  # hover | circle (about the goal)
    goal: tuple[float, float, float] = (0.0, 0.0, 1.0)  # ENU, m
    duration: float = 10.0  # s of planned flight before the exit action
    rate: float = 50.0  # Hz of the setpoint stream
    stale_after: float = 0.25  # s without attitude or position telemetry before holding
    heartbeat_timeout: float = 5.0  # s to find the autopilot, and the longest gap between its heartbeats
    ack_timeout: float = 1.0  # s per command attempt
    retries: int = 3
    prestream: float = 1.0  # s of setpoints before OFFBOARD is asked for (PX4 needs a live stream)
    on_exit: str = "land"  # land | disarm: after the flight, on Ctrl-C
    max_thrust: float | None = None  # N at normalised thrust 1 (default: the vehicle file's motors' total)
    system: int | None = None  # our system id (default: the autopilot's); our component is 191
    final_window: float = 2.0  # s at the end of the flight the RMSE is taken over
    lockstep: bool = False  # one setpoint per new attitude message, no repeating stream (a lock-step vehicle)
    approach_speed: float = 0.5  # m/s: the goal (circle centre) moves from the engage position to --goal at this speed

    def __post_init__(self):
        if self.task not in ("hover", "circle"):
            raise ConfigError(f"--task {self.task!r}: expected hover or circle")
        if self.on_exit not in ("land", "disarm"):
            raise ConfigError(f"--on-exit {self.on_exit!r}: expected land or disarm")
        for name in ("duration", "rate", "stale_after", "heartbeat_timeout", "ack_timeout", "approach_speed"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} = {getattr(self, name)}: expected a positive number")


@dataclass
class Telemetry:
    """The latest telemetry in the engine's frames, with local receive times (time.monotonic)."""

    position: np.ndarray | None = None  # ENU
    velocity: np.ndarray | None = None  # ENU
    attitude: np.ndarray | None = None  # [x, y, z, w] FLU -> ENU
    body_rate: np.ndarray | None = None  # FLU
    position_time: float = -math.inf
    attitude_time: float = -math.inf
    heartbeat_time: float = -math.inf
    custom_mode: int = 0
    armed: bool = False
    acks: dict = field(default_factory=dict)  # command id -> (result, receive time)
    status_texts: list = field(default_factory=list)
    rtt_s: float | None = None
    lock: threading.Lock = field(default_factory=threading.Lock)

    def fresh(self, now: float, stale_after: float) -> bool:
        return now - self.position_time <= stale_after and now - self.attitude_time <= stale_after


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
        self._sent_at = -math.inf
        self._flying = False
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
            if self.controller.phase != 2:
                raise ConfigError(
                    f"--model {model}: a Phase 1 checkpoint plans with privileged wind information that a vehicle "
                    "does not report; expected a Phase 2 checkpoint or 'oracle'"
                )
        self.controller.reset()

    def plan(self, step: int) -> np.ndarray:
        """One planner step from the latest telemetry: the command [T, wx, wy, wz] (FLU)."""
        t = self.telemetry
        with t.lock:
            x = np.concatenate([t.position, t.velocity, t.attitude, t.body_rate]).astype(np.float32)
        env = self.env
        env.x.assign(x[None])
        env.motor_speed.assign(
            np.full((1, 4), self.scene.vehicle.motor_speed(self._setpoint[0]), np.float32)
        )  # from the last command
        env.step_count.assign(np.array([step], np.int32))
        return self.controller().numpy()[0].astype(np.float64)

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
            if msg is not None and (msg.get_srcSystem(), msg.get_srcComponent()) == self.autopilot:
                self._on_message(msg)

    def _on_message(self, msg) -> None:
        t, now, kind = self.telemetry, time.monotonic(), msg.get_type()
        with t.lock:
            if kind == "HEARTBEAT":
                t.heartbeat_time, t.custom_mode = now, msg.custom_mode
                t.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            elif kind == "ATTITUDE_QUATERNION":
                t.attitude = frames.attitude_ned_frd_to_enu_flu([msg.q1, msg.q2, msg.q3, msg.q4])
                t.body_rate = frames.body_vector_frd_to_flu([msg.rollspeed, msg.pitchspeed, msg.yawspeed])
                t.attitude_time = now
            elif kind == "LOCAL_POSITION_NED":
                t.position = frames.world_vector_ned_to_enu([msg.x, msg.y, msg.z])
                t.velocity = frames.world_vector_ned_to_enu([msg.vx, msg.vy, msg.vz])
                t.position_time = now
            elif kind == "ODOMETRY" and msg.frame_id == mavlink.MAV_FRAME_LOCAL_NED:
                v = np.array([msg.vx, msg.vy, msg.vz])
                if msg.child_frame_id == mavlink.MAV_FRAME_BODY_FRD:  # PX4: velocity in the body frame
                    v = frames.quat_wxyz_to_matrix(msg.q) @ v
                elif msg.child_frame_id != mavlink.MAV_FRAME_LOCAL_NED:
                    return
                t.position = frames.world_vector_ned_to_enu([msg.x, msg.y, msg.z])
                t.velocity = frames.world_vector_ned_to_enu(v)
                t.position_time = now
            elif kind == "COMMAND_ACK":
                t.acks[msg.command] = (msg.result, now)
            elif kind == "STATUSTEXT":
                t.status_texts.append(msg.text)
            elif kind == "TIMESYNC" and msg.tc1 != 0:
                t.rtt_s = (time.monotonic_ns() - msg.ts1) * 1e-9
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
            if self._streaming.is_set() and not (self.options.lockstep and self._flying):
                self.send_setpoint()  # lock-step: only until the flight loop sends one per step
            tick += period
            time.sleep(max(tick - time.monotonic(), 0.0))

    def send_setpoint(self) -> None:
        """SET_ATTITUDE_TARGET of the latest command: body rates FRD + normalised thrust (type_mask 128)."""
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
    def command(self, command: int, *params: float, what: str) -> None:
        """COMMAND_LONG with retries until ACCEPTED; a refusal or silence after the last try raises."""
        p = [*params, *[0.0] * (7 - len(params))]
        result = None
        for attempt in range(self.options.retries):
            sent = time.monotonic()
            self.link.send(self.link.mav.command_long_encode(*self.autopilot, command, attempt, *p))
            deadline = sent + self.options.ack_timeout
            while time.monotonic() < deadline:
                with self.telemetry.lock:
                    ack = self.telemetry.acks.get(command)
                if ack and ack[1] >= sent:
                    result = ack[0]
                    break
                time.sleep(0.01)
            if result == mavlink.MAV_RESULT_ACCEPTED:
                return
            if result is not None and result != mavlink.MAV_RESULT_TEMPORARILY_REJECTED:
                break
        name = mavlink.enums["MAV_RESULT"][result].name if result is not None else "no COMMAND_ACK"
        raise LinkError(f"{what}: {name} after {attempt + 1} attempt(s)")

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
        )
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, what="arm")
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
        """Plan at the control rate for ``duration`` s; returns the flight's summary."""
        o, t, dt = self.options, self.telemetry, self.env.dt
        steps, errors, stale_events, was_stale = int(round(o.duration / dt)), [], 0, False
        plan_s = []
        with t.lock:
            p0 = t.position.copy()
        goal = np.asarray(o.goal, np.float64)
        ramp_steps = np.linalg.norm(goal - p0) / (o.approach_speed * dt)
        start = time.monotonic()
        self._flying = True
        for k in range(steps):
            if o.lockstep:
                self._await_attitude(time.monotonic() + 0.1)
            self.task.set_centre(p0 + (goal - p0) * min(1.0, k / ramp_steps if ramp_steps > 0 else 1.0))
            now = time.monotonic()
            with t.lock:
                mode, armed, beat = t.custom_mode, t.armed, t.heartbeat_time
            if now - beat > o.heartbeat_timeout:
                raise LinkError(f"autopilot heartbeat lost for {now - beat:.1f} s: stopping")
            if not (is_offboard(mode) and armed):
                raise OffboardLost(
                    f"the vehicle left OFFBOARD (now {px4_mode_name(mode)}{'' if armed else ', disarmed'}) "
                    f"{now - start:.1f} s into the flight; not re-engaging"
                )
            if t.fresh(now, o.stale_after):
                if was_stale:
                    self.log("fly: telemetry back, planning again")
                was_stale = False
                t0 = time.perf_counter()
                self._setpoint = self.plan(k)
                plan_s.append(time.perf_counter() - t0)
                with t.lock:
                    p = t.position.copy()
                errors.append((k * dt, float(np.linalg.norm(p - self.reference(k)))))
            else:
                if not was_stale:
                    stale_events += 1
                    self.log(f"fly: telemetry stale (> {o.stale_after:g} s): holding level at hover thrust")
                was_stale = True
                self._setpoint = self.hover.copy()
            if o.lockstep:
                self._sent_at = time.monotonic()
                self.send_setpoint()
            else:
                time.sleep(max(start + (k + 1) * dt - time.monotonic(), 0.0))
        final = [e for tt, e in errors if tt >= o.duration - o.final_window]
        with t.lock:
            position = None if t.position is None else t.position.tolist()
            rtt = t.rtt_s
        return {
            "task": o.task,
            "goal": list(o.goal),
            "duration_s": o.duration,
            "flight_wall_s": time.monotonic() - start,
            "planned_steps": len(errors),
            "stale_events": stale_events,
            "rmse_final_m": float(np.sqrt(np.mean(np.square(final)))) if final else None,
            "max_error_final_m": float(np.max(final)) if final else None,
            "final_position": position,
            "plan_ms_mean": 1e3 * float(np.mean(plan_s)) if plan_s else None,
            "timesync_rtt_ms": None if rtt is None else 1e3 * rtt,
        }

    def _await_attitude(self, deadline: float) -> None:
        """Lock-step: wait for the attitude the vehicle sends after stepping on our last setpoint (or
        until ``deadline``: then the last setpoint was lost, and is sent again by the caller)."""
        while time.monotonic() < deadline:
            with self.telemetry.lock:
                if self.telemetry.attitude_time > self._sent_at:
                    return
            time.sleep(0.0005)

    def finish(self) -> None:
        """The exit action (land, or disarm by force), then stop the threads."""
        try:
            if self.options.on_exit == "land":
                self.command(mavlink.MAV_CMD_NAV_LAND, what="land")
                self.log("fly: landing")
            else:
                self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 21196.0, what="disarm")
                self.log("fly: disarmed")
        finally:
            self.close()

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
    offboard_lost or interrupted. LinkError (no/wrong peer, refused command) propagates after closing."""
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
        except KeyboardInterrupt:
            summary = {"outcome": "interrupted"}
            log("fly: interrupted")
        bridge.finish()
    except OffboardLost as err:
        log(f"fly: {err}")
        bridge.close()
        summary = {"outcome": "offboard_lost", "reason": str(err)}
    except BaseException:
        bridge.close()
        raise
    summary["tlog"] = tlog
    summary["status_texts"] = list(bridge.telemetry.status_texts)
    return summary
