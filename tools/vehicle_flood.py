#!/usr/bin/env python3
"""The PX4-like vehicle (`wpcanode vehicle`, real time) under a flood of valid COMMAND_LONG packets over
loopback UDP: the telemetry rates the ground station receives before and during the flood, from one or
several senders. JSON with the rates per message and what was sent.

    python tools/vehicle_flood.py --rate 10000 --senders 1 --seconds 5 --json flood.json
"""

from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter

STREAMS = ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "HEARTBEAT")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _flood(address, packet: bytes, rate: float, stop: threading.Event, sent: list) -> None:
    """Send ``packet`` to ``address`` at ``rate`` per second (bursts every millisecond) until ``stop``."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        t0, n = time.monotonic(), 0
        while not stop.is_set():
            due = int((time.monotonic() - t0) * rate)
            while n < due:
                try:
                    s.sendto(packet, address)
                except OSError:  # a full send buffer: the packet is lost, as on a real link
                    pass
                n += 1
            time.sleep(0.001)
        sent.append(n)


def measure(rate: float, senders: int, seconds: float, settle: float = 2.0, startup: float = 120.0) -> dict:
    """Telemetry rates (Hz) received in ``settle`` s before the flood and in the last ``seconds`` s of it."""
    from pymavlink.dialects.v20 import common as mavlink

    port = free_port()
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", port))
    gcs.settimeout(0.2)
    duration = startup + settle + seconds + 5
    log = tempfile.TemporaryFile("w+")  # the vehicle's output (a pipe nobody reads would block it)
    proc = subprocess.Popen(
        [sys.executable, "-m", "wpcanode.cli", "vehicle", "--connect", f"udpout:127.0.0.1:{port}", "--device", "cpu",
         "--duration", str(duration)],
        stdout=log, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    parser = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    parser.robust_parsing = True
    # a valid command the vehicle answers (disarm while disarmed: ACCEPTED), from a ground station
    packet = parser.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, *[0.0] * 6).pack(parser)
    counts = {"before": Counter(), "filling": Counter(), "during": Counter()}
    try:
        vehicle = None
        deadline = time.monotonic() + startup
        while vehicle is None and time.monotonic() < deadline:  # its first packet: the vehicle is up
            try:
                _, vehicle = gcs.recvfrom(65536)
            except TimeoutError:
                if proc.poll() is not None:
                    log.seek(0)
                    raise RuntimeError(f"the vehicle exited: {log.read()[-500:]}") from None
        if vehicle is None:
            raise RuntimeError(f"no packet from the vehicle in {startup} s")

        def listen(window: str, until: float) -> None:
            while time.monotonic() < until:
                try:
                    data, _ = gcs.recvfrom(65536)
                except TimeoutError:
                    continue
                for msg in parser.parse_buffer(data) or []:
                    counts[window][msg.get_type()] += 1

        listen("before", time.monotonic() + settle)
        stop, sent = threading.Event(), []
        threads = [
            threading.Thread(target=_flood, args=(vehicle, packet, rate / senders, stop, sent)) for _ in range(senders)
        ]
        for t in threads:
            t.start()
        listen("filling", time.monotonic() + 1.0)  # the flood fills the vehicle's socket first: not counted
        listen("during", time.monotonic() + seconds)
        stop.set()
        for t in threads:
            t.join()
    finally:
        gcs.close()
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
    return {
        "flood_rate_per_s": rate,
        "senders": senders,
        "sent": int(sum(sent)),
        "window_s": seconds,
        "rates_before_hz": {m: counts["before"][m] / settle for m in STREAMS},
        "rates_during_hz": {m: counts["during"][m] / seconds for m in STREAMS},
        "acks_during_per_s": counts["during"]["COMMAND_ACK"] / seconds,
    }


def main() -> int:
    from wpcanode.core.fileio import write_json

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=10000.0, help="COMMAND_LONG packets per second, all senders")
    ap.add_argument("--senders", default="1", help="comma-separated sender counts, one run each")
    ap.add_argument("--seconds", type=float, default=5.0, help="the measured window of the flood")
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    runs = []
    for n in (int(v) for v in args.senders.split(",")):
        r = measure(args.rate, n, args.seconds)
        print(r)
        runs.append(r)
    write_json(args.json, {"benchmark": "vehicle_flood", "command": " ".join(sys.argv), "runs": runs})
    return 0


if __name__ == "__main__":
    sys.exit(main())
