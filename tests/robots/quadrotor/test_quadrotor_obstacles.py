"""Obstacles at test time (issue 13, the paper's barrier without retraining): scenes/quadrotor/obstacles.toml
puts a sphere on every start's straight line to the goal; the clearance metric against numpy over the
recorded flight, a collision fails the episode, and the oracle MPPI flies around what the PID flies into."""

from __future__ import annotations

import numpy as np
import pytest

from wpcanode.core.config import ConfigError
from wpcanode.evaluate import evaluate
from wpcanode.robots.quadrotor.scene import load_scene


@pytest.fixture(scope="module")
def obstacles():
    return load_scene("obstacles")


def test_the_scene_extends_the_default_one(obstacles):
    default = load_scene()
    assert obstacles.task.box_half_size == 0.6 and len(obstacles.task.obstacles) == 8
    assert obstacles.mppi.obstacle_lambda > 0 and default.mppi.obstacle_lambda == 0
    assert obstacles.winds == default.winds and obstacles.vehicle == default.vehicle  # the rest: the default's
    with pytest.raises(ConfigError, match=r"obstacles\[0\] = \[0.0, 0.0, 0.0, 0.0\]: expected .* radius > 0"):
        load_scene(overrides=["task.obstacles=[[0, 0, 0, 0]]"])


def test_clearance_matches_the_recorded_flight_and_a_collision_fails(obstacles):
    r, ro = evaluate(obstacles, "goal", "sinusoid", "pid", device="cpu", record=True)
    spheres = np.array(obstacles.task.obstacles)
    # the states the metric saw: after every step
    d = np.linalg.norm(ro.states[1:, :, None, :3] - spheres[None, None, :, :3], axis=-1) - spheres[:, 3]
    expected = d.min(axis=(0, 2)) - obstacles.task.vehicle_radius
    np.testing.assert_allclose(r["obstacle_clearance_episode_m"], expected, atol=1e-5)
    hit = int((expected < 0).sum())
    assert hit > 0 and r["failed_by"]["obstacle_clearance < 0"] == hit and r["failed_episodes"] >= hit
    assert r["obstacles_m"] == [list(o) for o in obstacles.task.obstacles]


def test_the_oracle_flies_around_the_spheres(obstacles):
    r, _ = evaluate(obstacles, "goal", "sinusoid", "mppi-oracle", device="cpu")  # K = 256 (with 128 one sticks)
    assert r["failed_by"]["obstacle_clearance < 0"] == 0 and min(r["obstacle_clearance_episode_m"]) > 0.05
    assert r["rmse_mean_m"] < 0.1  # and still reaches the goal
