"""tools/lab/tracking_errors.py: the circle's radius / phase / height decomposition and the goal offset
recover what a synthetic flight was built with, and the PID (which tracks the circle to 0.03 m) flies
the reference's radius in phase."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TOOL = Path(__file__).resolve().parents[3] / "tools" / "lab" / "tracking_errors.py"
spec = importlib.util.spec_from_file_location("tracking_errors", TOOL)
te = importlib.util.module_from_spec(spec)
spec.loader.exec_module(te)


def test_decomposition_recovers_a_synthetic_flight(scene):
    t = np.arange(251) * scene.dt
    w = 2 * np.pi / scene.task.circle_period
    centre = np.array([0.3, -0.2, 1.0])
    ref = centre + np.stack([0.5 * np.cos(w * t), 0.5 * np.sin(w * t), 0 * t], -1)
    flown = centre + np.stack([0.3 * np.cos(w * t + 0.4), 0.3 * np.sin(w * t + 0.4), 0.1 + 0 * t], -1)
    r = te.circle_shape(scene, flown[:, None], ref[:, None])  # one episode
    assert r["reference_radius_m"] == pytest.approx(0.5, abs=1e-6)
    assert r["flown_radius_m"] == pytest.approx(0.3, abs=1e-6)
    assert r["phase_lag_rad"] == pytest.approx(-0.4, abs=1e-6)  # ahead
    assert r["phase_lag_s"] == pytest.approx(-0.4 / w, abs=1e-6)
    assert r["height_error_m"] == pytest.approx(0.1, abs=1e-6)
    goal = np.broadcast_to(centre, ref.shape)
    g = te.goal_offsets(scene, goal[:, None] + [0.05, 0.0, -0.02], goal[:, None])
    np.testing.assert_allclose(g["mean_offset_xyz_m"], [0.05, 0.0, -0.02], atol=1e-9)
    np.testing.assert_allclose(g["std_over_time_xyz_m"], 0.0, atol=1e-9)


def test_pid_flies_the_circle_in_phase(tmp_path):
    out = tmp_path / "errors.json"
    run = subprocess.run([sys.executable, str(TOOL), "pid", "--json", str(out), "--device", "cpu"],
                         capture_output=True, text=True, timeout=600)  # fmt: skip
    assert run.returncode == 0, run.stderr
    r = json.loads(out.read_text())["results"]
    assert set(r) == {f"pid/{w}/{t}" for w in ("sinusoid", "fan") for t in ("goal", "circle")}
    for wind in ("sinusoid", "fan"):
        c = r[f"pid/{wind}/circle"]
        assert abs(c["flown_radius_m"] - 0.5) < 0.03 and abs(c["phase_lag_rad"]) < 0.05 and c["rmse_mean_m"] < 0.05
