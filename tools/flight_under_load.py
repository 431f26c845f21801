#!/usr/bin/env python3
"""Real-time hover flights of `wpcanode fly` (oracle planner) against `wpcanode vehicle` over loopback
UDP, with N busy processes beside the pair: how often a flight misses the hover test's bound (final
RMSE < 0.04 m, max error < 0.08 m) under CPU load. JSON with every flight's summary.

    python tools/flight_under_load.py --flights 10 --busy 1 --json load.json
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import time


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    from wpcanode.core.fileio import write_json
    from wpcanode.robots.quadrotor.px4.bridge import FlyOptions, run_fly
    from wpcanode.robots.quadrotor.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=10)
    ap.add_argument("--busy", type=int, default=1, help="busy-looping processes beside the pair")
    ap.add_argument("--drop", type=float, default=0.0, help="the vehicle's packet drop probability")
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    flights = []
    try:
        for _ in range(args.flights):
            port = free_port()
            vehicle = subprocess.Popen(
                [sys.executable, "-m", "wpcanode.cli", "vehicle", "--connect", f"udpout:127.0.0.1:{port}",
                 "--device", "cpu", "--duration", "12", "--drop", str(args.drop), "--seed", "3"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )  # fmt: skip
            try:
                s = run_fly(
                    load_scene(),
                    f"udpin:127.0.0.1:{port}",
                    "oracle",
                    FlyOptions(goal=(0.2, -0.1, 1.0), duration=6.0, heartbeat_timeout=20.0),
                    tlog=None,
                    log=lambda *_: None,
                )
            finally:
                time.sleep(0.5)
                vehicle.terminate()
                vehicle.wait(timeout=30)
            s["missed"] = not (s.get("rmse_final_m", 1.0) < 0.04 and s.get("max_error_final_m", 1.0) < 0.08)
            flights.append(s)
            print({k: s.get(k) for k in ("outcome", "rmse_final_m", "max_error_final_m", "plan_ms_mean", "missed")})
    finally:
        for p in busy:
            p.kill()
    missed = sum(f["missed"] for f in flights)
    write_json(args.json, {"busy_processes": args.busy, "drop": args.drop, "missed": missed, "flights": flights})
    print(f"{missed} of {len(flights)} flights missed the bound with {args.busy} busy process(es) -> {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
