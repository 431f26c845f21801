"""The pre-roll (evaluate's physical start protocol, issue 13): before the episode the PID hovers the
vehicle at its start while the learned planner watches; a Phase 2 planner's history then holds those
observed (x, u) pairs instead of the training means, and the episode's clock and metrics start after."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wpcanode.core.config import ConfigError
from wpcanode.evaluate import evaluate, make_controller
from wpcanode.robot import get_robot

PHASE2 = str(Path(__file__).parents[3] / "scenes" / "quadrotor" / "models" / "phase2")


def test_the_hold_controller_hovers_at_each_start_and_fills_the_history(scene):
    robot = get_robot("quadrotor")
    env = robot.make_env(scene, 8, context="sinusoid", device="cpu")
    task = robot.make_task(scene, "goal", 8, "cpu")
    ctrl = make_controller("mppi", env, task, PHASE2)
    starts = task.episode_starts(1, 0)
    env.reset(0, initial_state=starts)
    ctrl.reset()
    hold = robot.control.hold_controller(env, starts)
    m = ctrl.model.config.history
    observed = []
    for _ in range(m):
        u = hold()
        ctrl.witness(u)
        observed.append(np.concatenate([ctrl.state.numpy(), u.numpy()], axis=1))
        env.step(u)
    x = env.x.numpy()
    assert np.abs(x[:, :3] - starts[:, :3]).max() < 0.1  # near the vertices, the PID still settling in the wind
    np.testing.assert_array_equal(ctrl.history.numpy(), np.stack(observed, axis=1))  # oldest first, no fill left


def test_pre_roll_starts_the_episode_after_it(scene):
    """The PID's goal episodes with a pre-roll begin hovering at their vertices: the whole-episode
    RMSE is the distance flown from there, like without it (the clock restarts), and the recording's
    first frame is the hover, not the state at rest."""
    plain, ro0 = evaluate(scene, "goal", "sinusoid", "pid", device="cpu", record=True)
    rolled, ro = evaluate(scene, "goal", "sinusoid", "pid", device="cpu", record=True, pre_roll=100)
    assert rolled["pre_roll_steps"] == 100 and rolled["failed_episodes"] == 0
    np.testing.assert_allclose(ro.states[0, :, :3], ro0.states[0, :, :3], atol=0.05)  # settled after 2 s
    assert np.abs(ro.states[0] - ro0.states[0]).max() > 1e-4  # a hovering state, not the rest state
    np.testing.assert_allclose(rolled["rmse_whole_episode_m"], plain["rmse_whole_episode_m"], rtol=0.2)
    assert rolled["rmse_mean_m"] < 0.05


def test_pre_roll_needs_a_hold_controller():
    from wpcanode.robots.sphero.scene import load_scene

    with pytest.raises(ConfigError, match="--pre-roll 5: the sphero robot has no hold controller"):
        evaluate(load_scene(), "goal", "cloth", "mppi-oracle", device="cpu", pre_roll=5)
    with pytest.raises(ConfigError, match="--pre-roll -1: expected an integer >= 0"):
        evaluate(load_scene(), "goal", "cloth", "mppi-oracle", device="cpu", pre_roll=-1)
