"""tools/latent_step_response.py: the step-response numbers against a first-order lag with a known time
constant (time to 90 % = ceil(tau ln 10) steps, no overshoot), an overshooting response, changes too close
to the last one skipped, and a real run on the pushing robot's time-varying weight."""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

TOOL = Path(__file__).resolve().parents[2] / "tools" / "latent_step_response.py"
spec = importlib.util.spec_from_file_location("latent_step_response", TOOL)
sr = importlib.util.module_from_spec(spec)
spec.loader.exec_module(sr)


def lagged(steps: int, change: int, tau: float, g0, g1, overshoot: float = 0.0):
    """e steps from 0 to 1 at ``change``; g(e) its latent; z~ a first-order lag (time constant tau steps)
    of g, plus a decaying overshoot term."""
    e = np.where(np.arange(steps) >= change, 1.0, 0.0)[:, None]
    g = np.where(e > 0.5, np.asarray(g1, float), np.asarray(g0, float))
    k = np.maximum(np.arange(steps) - change + 1, 0)
    f = np.where(np.arange(steps) >= change, 1 - np.exp(-k / tau) + overshoot * k / tau * np.exp(1 - k / tau), 0.0)
    z = np.asarray(g0, float) + f[:, None] * (np.asarray(g1, float) - np.asarray(g0, float))
    return z, g, e, f


def test_a_first_order_lag_reaches_90_percent_in_tau_ln10_steps():
    tau, change = 7.0, 60
    z, g, e, _ = lagged(200, change, tau, [0.2, -1.0, 0.5], [1.0, 0.4, 0.1])
    (r,) = sr.responses(z, g, e, threshold=0.5, history=50, dt=0.02)
    assert r["step"] == change
    assert r["steps_to_90"] == math.ceil(tau * math.log(10)) - 1  # f at step change + j is 1 - exp(-(j + 1) / tau)
    assert r["seconds_to_90"] == r["steps_to_90"] * 0.02
    assert abs(r["overshoot"]) < 1e-6 and r["noise_before"] == 0.0  # approaches 1 from below


def test_an_overshoot_is_measured_and_changes_without_a_full_history_are_skipped():
    z, g, e, f = lagged(200, 60, 5.0, [0.0, 0.0], [1.0, 2.0], overshoot=0.3)
    (r,) = sr.responses(z, g, e, threshold=0.5, history=50, dt=0.02)
    assert r["overshoot"] == pytest.approx(f[60:].max() - 1.0, abs=1e-9) and r["overshoot"] > 0.05
    assert sr.responses(z, g, e, threshold=0.5, history=61, dt=0.02) == []  # 60 steps since the start: not settled


def test_the_tool_measures_the_pushing_robots_moving_weight(tmp_path):
    out = tmp_path / "push.json"
    subprocess.run([sys.executable, str(TOOL), "--robot", "push", "--model", "scenes/push/models/phase2", "--task",
                    "goal", "--context", "time_varying", "--set", "mppi.num_samples=32", "--json", str(out)],
                   check=True, cwd=TOOL.parents[1], capture_output=True)  # fmt: skip
    r = json.loads(out.read_text())
    assert r["changes"] == 16 and r["changes_reaching_90"] >= 12, r  # the weight moves once in each of 16 trials
    assert 1 <= r["median_steps_to_90"] <= 8  # pushes; the history is 8
