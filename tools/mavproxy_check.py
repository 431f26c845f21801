#!/usr/bin/env python3
"""MAVProxy, scripted, against `wpcanode vehicle` over loopback UDP (issue 38): parameters fetched with
the right count, a set echoed, the mission list answered, arm, take-off, return to launch; JSON out.

MAVProxy is not a test dependency (MAVProxy 1.8.75 requires vtk and opencv-python); the scripted
console needs only its core, so a venv of its own does:

    python3 -m venv /tmp/mp && /tmp/mp/bin/pip install mavproxy --no-deps && \\
        /tmp/mp/bin/pip install pymavlink defusedxml pyserial numpy pynmeagps
    python tools/mavproxy_check.py --mavproxy /tmp/mp/bin/mavproxy.py --out docs/results/mavproxy_check.json

MAVProxy reads NAV_TAKEOFF's altitude as given (param7): PX4, and this vehicle, take it as AMSL, so
the take-off is asked at the pad's altitude AMSL plus 1.5 m. Modes are switched with `long DO_SET_MODE`:
MAVProxy 1.8.75's own `mode NAME` fails for every PX4 autopilot before anything is sent (its cmd_mode
passes pymavlink 2.4.50's px4_map entry, a tuple, to set_mode, whose PX4 branch sends it as param1:
"required argument is not a float")."""

from __future__ import annotations

import argparse
import re
import socket
import subprocess
import sys
import tempfile
import time

from wpcanode.core.fileio import write_json


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parameter_count() -> int:
    """How many parameters the vehicle serves (its own list, on a link nobody reads)."""
    from wpcanode.robots.quadrotor.px4.mavlink import Link
    from wpcanode.robots.quadrotor.px4.px4sim import SimulatedVehicle
    from wpcanode.robots.quadrotor.scene import load_scene

    link = Link(f"udpout:127.0.0.1:{free_port()}", 1, 1)
    try:
        return len(SimulatedVehicle(load_scene(), link, log=lambda *_: None).params.parameters)
    finally:
        link.close()


def version(mavproxy: str) -> str | None:
    text = subprocess.run([mavproxy, "--version"], capture_output=True, text=True, timeout=60).stdout
    return next(iter(re.findall(r"MAVProxy Version: (\S+)", text)), None)


# (seconds to wait before, console line): the script MAVProxy is fed on stdin
SCRIPT = [
    (8.0, "param fetch"),
    (4.0, "param set MPC_LAND_SPEED 1.1"),
    (2.0, "param show MPC_LAND_SPEED"),
    (0.5, "wp list"),
    (3.0, "arm throttle"),
    (2.0, "takeoff 489.5"),  # the pad at PX4 SITL's home, 488 m AMSL, + 1.5 m
    (6.0, "long DO_SET_MODE 1 3"),  # POSCTL (custom mode flag, PX4 main mode 3)
    (2.0, "long DO_SET_MODE 1 4 3"),  # AUTO.LOITER (main mode 4, sub mode 3)
    (2.0, "long NAV_RETURN_TO_LAUNCH"),
    (16.0, ""),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mavproxy", default="mavproxy.py", help="the mavproxy.py to run")
    ap.add_argument("--out", required=True, help="JSON file to write")
    args = ap.parse_args()
    port = free_port()
    expected = parameter_count()
    vehicle = subprocess.Popen(
        [sys.executable, "-m", "wpcanode.cli", "vehicle", "--connect", f"udpout:127.0.0.1:{port}", "--device", "cpu",
         "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    time.sleep(4.0)  # the vehicle's kernels from the cache
    with tempfile.TemporaryDirectory() as logs:  # MAVProxy writes its .tlog and .parm where it runs
        console = subprocess.Popen(
            [args.mavproxy, f"--master=udpin:127.0.0.1:{port}", "--source-system=255", "--nowait"], cwd=logs,
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        t0 = time.monotonic()
        for wait, line in SCRIPT:
            time.sleep(wait)
            console.stdin.write(line + "\n")
            console.stdin.flush()
        console.stdin.write("exit\n")
        console.stdin.close()
        out = console.stdout.read()
        console.wait(timeout=30)
    vehicle.terminate()
    vehicle_log, _ = vehicle.communicate(timeout=30)
    received = [int(n) for n in re.findall(r"Received (\d+) parameters", out)]
    shown = re.findall(r"MPC_LAND_SPEED\s+([0-9.]+)", out)
    checks = {
        "param fetch: every parameter, the right count": bool(received) and received[-1] == expected,
        "param set echoed (MPC_LAND_SPEED 1.1)": bool(shown) and abs(float(shown[-1]) - 1.1) < 1e-6,
        "wp list answered (0 items)": "Requesting 0 waypoints" in out,
        "armed": "ARMED" in out,
        "takeoff accepted, AUTO.TAKEOFF then AUTO.LOITER": "NAV_TAKEOFF: ACCEPTED" in out
        and "Mode TAKEOFF" in out
        and "Mode LOITER" in out,  # fmt: skip
        "modes switched: POSCTL, then AUTO.LOITER": out.count("DO_SET_MODE: ACCEPTED") == 2
        and "mode POSCTL" in vehicle_log.split("AUTO.TAKEOFF", 1)[-1]
        and "mode AUTO.LOITER" in vehicle_log.split("mode POSCTL", 1)[-1],  # fmt: skip
        "return to launch: AUTO.RTL, landed and disarmed": "NAV_RETURN_TO_LAUNCH: ACCEPTED" in out
        and "Mode RTL" in out
        and "DISARMED" in out,  # fmt: skip
    }
    result = {
        "what": "MAVProxy's console scripted against wpcanode vehicle over loopback UDP",
        "command": " ".join(["python", *sys.argv]),
        "mavproxy_version": version(args.mavproxy),
        "parameters_served": expected,
        "parameters_received": received,
        "checks": checks,
        "passed": all(checks.values()),
        "script": [line for _, line in SCRIPT if line],
        "wall_s": time.monotonic() - t0,
        "console": [line for line in out.splitlines() if line and not re.match(r"^\d+: |^Unloading", line)],
        "vehicle": vehicle_log.splitlines(),
    }
    write_json(args.out, result)
    for name, ok in checks.items():
        print(f"{'ok  ' if ok else 'FAIL'} {name}")
    return 0 if result["passed"] else 1


if __name__ == "__main__":
    sys.exit(main())
