"""What the MAVLink tests share: a free loopback port, the PX4-like vehicle as a subprocess, its
output after Ctrl-C, a .tlog's message counts, and the kernels compiled once per module."""

from __future__ import annotations

import contextlib
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import Counter

import pytest

from wpcanode.robots.quadrotor.px4.mavlink import mavutil
from wpcanode.robots.quadrotor.scene import load_scene


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def vehicle(port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "wpcanode.cli",
            "vehicle",
            "--connect",
            f"udpout:127.0.0.1:{port}",
            "--device",
            "cpu",
            *args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def finish(proc: subprocess.Popen, timeout: float = 30.0, interrupt: bool = True) -> str:
    """The process's output after it ends: interrupted (Ctrl-C) after a moment if ``interrupt``."""
    if interrupt:
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return out


def read_tlog(path) -> Counter:
    log = mavutil.mavlink_connection(str(path))
    counts = Counter()
    while (msg := log.recv_match()) is not None:
        counts[msg.get_type()] += 1
        if msg.get_type() == "COMMAND_LONG":
            counts[f"COMMAND_LONG:{msg.command}"] += 1
    return counts


@pytest.fixture(scope="module", autouse=True)
def warm_kernels():
    """Compile the vehicle's and the planner's kernels in this process first, so the subprocesses
    load them from the cache instead of compiling while the other side waits."""
    import warp as wp

    from wpcanode.planning.controllers import OracleMPPI
    from wpcanode.robots.quadrotor.env import QuadrotorEnv, rest_states
    from wpcanode.robots.quadrotor.pid import CascadedPID
    from wpcanode.robots.quadrotor.tasks import Task

    scene = load_scene()
    env = QuadrotorEnv(scene, 1, device="cpu")
    env.reset(0, initial_state=rest_states(1))
    task = Task(scene, "goal", 1, "cpu")
    task.write_reference(env.step_count)
    env.step(CascadedPID(env, task)())
    env.step(OracleMPPI(env, task)())
    wp.synchronize()


@contextlib.contextmanager
def fake_autopilot(port: int, system: int, autopilot: int, ack_result: int | None = None):
    """A real pymavlink peer in a thread, sending a quadrotor HEARTBEAT of ``autopilot`` from
    ``system``/1 to ``port`` every 0.1 s and answering every COMMAND_LONG with ``ack_result`` (if given)."""
    stop = threading.Event()

    def run():
        peer = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=system, source_component=1)
        while not stop.is_set():
            peer.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_QUADROTOR, autopilot, 0, 0, 0)
            msg = peer.recv_match(type="COMMAND_LONG", blocking=True, timeout=0.1)
            if msg is not None and ack_result is not None:
                peer.mav.command_ack_send(msg.command, ack_result)
        peer.close()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield
    finally:
        stop.set()
        th.join()
