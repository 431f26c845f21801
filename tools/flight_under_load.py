#!/usr/bin/env python3
"""Hover flights of `wpcanode fly` (oracle planner) against `wpcanode vehicle` over loopback UDP, under
CPU load (N busy processes beside the pair) and link faults (drops both ways, latency, real time or
lock-step): how each flight ended, whether an engage the vehicle carried out was recognised, and how
often a completed flight misses the hover test's bound (final RMSE < 0.04 m, max error < 0.08 m).
JSON with every flight's summary.

    python tools/flight_under_load.py --flights 10 --busy 1 --json load.json
    python tools/flight_under_load.py --flights 10 --busy 0 --drop 0.1 --bridge-drop 0.1 --latency 0.02 \
        [--lockstep] --json faulted.json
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
    from wpcanode.robots.quadrotor.px4.mavlink import Faults, LinkError
    from wpcanode.robots.quadrotor.scene import load_scene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", type=int, default=10)
    ap.add_argument("--busy", type=int, default=1, help="busy-looping processes beside the pair")
    ap.add_argument("--drop", type=float, default=0.0, help="the vehicle's packet drop probability (in and out)")
    ap.add_argument("--latency", type=float, default=0.0, help="s the vehicle delays every packet it sends")
    ap.add_argument("--bridge-drop", type=float, default=0.0, help="the bridge's packet drop probability (in and out)")
    ap.add_argument("--lockstep", action="store_true", help="a lock-step vehicle (one step per setpoint)")
    ap.add_argument("--no-delay-prediction", action="store_true", help="the bridge plans on samples as they arrive")
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    flights = []
    try:
        for i in range(args.flights):
            port = free_port()
            vehicle = subprocess.Popen(
                [sys.executable, "-m", "wpcanode.cli", "vehicle", "--connect", f"udpout:127.0.0.1:{port}",
                 "--device", "cpu", "--duration", "60" if args.lockstep else "14", "--drop", str(args.drop),
                 "--latency", str(args.latency), "--seed", str(i + 3),
                 *(["--speed", "lockstep"] if args.lockstep else [])],
                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            )  # fmt: skip
            options = FlyOptions(
                goal=(0.2, -0.1, 1.0),
                duration=6.0,
                heartbeat_timeout=20.0,
                lockstep=args.lockstep,
                predict_delay=not args.no_delay_prediction,
            )
            try:
                s = run_fly(load_scene(), f"udpin:127.0.0.1:{port}", "oracle", options, tlog=None,
                            log=lambda *_: None, faults=Faults(drop=args.bridge_drop, seed=i))  # fmt: skip
            except LinkError as err:  # before arming was asked for: nothing to land
                s = {"outcome": "not_engaged", "reason": str(err)}
            finally:
                time.sleep(0.5)
                vehicle.terminate()
                log, _ = vehicle.communicate(timeout=30)
            s["vehicle_armed"] = ": armed" in log
            s["engage_recognised"] = not (s["vehicle_armed"] and s["outcome"] == "not_engaged")
            completed = s["outcome"] == "completed"
            s["missed"] = completed and not (
                s.get("rmse_final_m", 1.0) < 0.04 and s.get("max_error_final_m", 1.0) < 0.08
            )
            flights.append(s)
            print(
                {k: s.get(k) for k in ("outcome", "rmse_final_m", "max_error_final_m", "reason", "engage_recognised")}
            )
    finally:
        for p in busy:
            p.kill()
    outcomes = {o: sum(f["outcome"] == o for f in flights) for o in sorted({f["outcome"] for f in flights})}
    result = {
        "command": " ".join(["python", *sys.argv]),
        "busy_processes": args.busy,
        "drop": args.drop,
        "latency_s": args.latency,
        "bridge_drop": args.bridge_drop,
        "lockstep": args.lockstep,
        "delay_prediction": not args.no_delay_prediction,
        "outcomes": outcomes,
        "engages_not_recognised": sum(not f["engage_recognised"] for f in flights),
        "completed_above_max_error": sum(
            f["outcome"] == "completed" and (f.get("max_error_final_m") or 0) > options.max_error for f in flights
        ),
        "missed": sum(f["missed"] for f in flights),
        "flights": flights,
    }
    write_json(args.json, result)
    print(f"{outcomes}; engages not recognised {result['engages_not_recognised']}; completed flights missing the "
          f"hover bound {result['missed']} -> {args.json}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
