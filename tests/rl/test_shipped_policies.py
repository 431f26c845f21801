"""The shipped quadrotor policies (scenes/quadrotor/models/datt and rma, trained at the paper's 25 M
environment steps; docs/baselines.md) through `wpcanode eval`: every goal-reaching episode in both
test winds ends within the paper's 0.2 m failure line (measured: DATT 0.14 / 0.11 m, RMA 0.08 / 0.10 m)."""

from __future__ import annotations

import json

import pytest

from wpcanode.cli import main
from wpcanode.robot import get_robot


@pytest.mark.parametrize("method", ["datt", "rma"])
@pytest.mark.parametrize("wind", ["sinusoid", "fan"])
def test_shipped_policy_holds_the_goal_in_the_test_winds(method, wind, tmp_path):
    model = get_robot("quadrotor").scenes_dir() / "models" / method
    meta = json.loads((model / "policy.json").read_text())
    assert meta["method"] == method and meta["env_steps"] >= 25_000_000
    report = tmp_path / "eval.json"
    assert main(["eval", "--task", "goal", "--wind", wind, "--controller", method, "--model", str(model),
                 "--device", "cpu", "--json", str(report)]) == 0  # fmt: skip
    r = json.loads(report.read_text())
    assert r["episodes"] == 8 and r["failed_episodes"] == 0
    assert max(r["rmse_episode_m"]) < 0.2
