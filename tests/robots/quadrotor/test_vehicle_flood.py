"""tools/vehicle_flood.py: under a flood of valid COMMAND_LONG the vehicle keeps streaming telemetry
(it once answered every queued packet before stepping: 0 Hz of ATTITUDE_QUATERNION at 10 000 packets/s)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

TOOL = Path(__file__).resolve().parents[3] / "tools" / "vehicle_flood.py"
spec = importlib.util.spec_from_file_location("vehicle_flood", TOOL)
flood = importlib.util.module_from_spec(spec)
spec.loader.exec_module(flood)


def test_telemetry_keeps_streaming_under_a_command_flood():
    r = flood.measure(rate=10000, senders=2, seconds=3.0)
    assert r["sent"] > 20000
    assert r["rates_before_hz"]["ATTITUDE_QUATERNION"] > 40
    # a loose bound for a loaded CI machine (the benchmark's figure: 50 Hz, docs/results/vehicle_flood.json)
    assert r["rates_during_hz"]["ATTITUDE_QUATERNION"] >= 20, r
    assert r["rates_during_hz"]["HEARTBEAT"] > 0 and r["acks_during_per_s"] > 100, r
