"""DATT's L1 adaptive wind estimate (kernels/quadrotor/l1.py) against a plain numpy transcription of
its equations (shared/REFERENCE.md sec. 3), step by step on random states and commands, and against
the physics: hovering under the PID in a constant wind, the estimate converges to the wind force."""

from __future__ import annotations

import numpy as np
import pytest

from wpcanode.core.config import ConfigError
from wpcanode.robots.quadrotor.env import QuadrotorEnv, rest_states
from wpcanode.robots.quadrotor.l1 import L1WindEstimator
from wpcanode.robots.quadrotor.pid import CascadedPID
from wpcanode.robots.quadrotor.tasks import Task


def rotate(q, v):
    """v rotated by unit quaternions q (xyzw), rows."""
    u, w = q[:, :3], q[:, 3:4]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def test_l1_update_matches_its_equations(scene, device):
    e, gain, alpha = 6, -0.5, 0.9
    env = QuadrotorEnv(scene, e, wind="none", device=device)
    env.reset(3)
    est = L1WindEstimator(env, gain, alpha)
    est.reset()
    rng = np.random.default_rng(0)
    mass, g, dt = scene.vehicle.mass, 9.81, env.dt
    v_hat, d_t, d_hat = env.x.numpy()[:, 3:6].astype(np.float64), np.zeros((e, 3)), np.zeros((e, 3))
    for _ in range(5):
        x = env.x.numpy().copy()
        x[:, 3:6] = rng.normal(size=(e, 3))
        q = rng.normal(size=(e, 4))
        x[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
        cmd = np.zeros((e, 4), np.float32)
        cmd[:, 0] = rng.uniform(2.0, 20.0, e)
        env.x.assign(x)
        env.last_command.assign(cmd)
        est.update()
        v = x[:, 3:6].astype(np.float64)
        f = rotate(x[:, 6:10].astype(np.float64), np.stack([0 * cmd[:, 0], 0 * cmd[:, 0], cmd[:, 0] / mass], 1))
        a_hat = np.array([0.0, 0.0, -g]) + f - d_t + gain * (v_hat - v)
        v_hat = v_hat + a_hat * dt
        phi = (np.exp(gain * dt) - 1.0) / gain
        d_t = np.exp(gain * dt) / phi * (v_hat - v)
        d_hat = -(1.0 - alpha) * d_t + alpha * d_hat
        np.testing.assert_allclose(est.v_hat.numpy(), v_hat, rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(est.d_hat.numpy(), d_hat, rtol=1e-3, atol=1e-3 * np.abs(d_hat).max())


def test_l1_estimate_converges_to_a_constant_wind(scene, device):
    """DATT's settings (A = -0.01, alpha = 0.99); the PID holds the vehicle at the centre in a
    constant 1.2 N wind along x and 0.5 N along y: after 12 s the estimate is within 10 % of it."""
    env = QuadrotorEnv(scene, 2, wind="constant:1.2,0.5,0", device=device, max_steps=10_000)
    task = Task(scene, "goal", 2, env.device)
    centre = np.array(scene.task.centre, np.float32)
    env.reset(0, initial_state=rest_states(2, np.tile(centre, (2, 1))))
    task.reset()
    pid = CascadedPID(env, task)
    pid.reset()
    est = L1WindEstimator(env)
    est.reset()
    for _ in range(int(12.0 / env.dt)):
        task.write_reference(env.step_count)
        env.step(pid())
        est.update()
    force = est.force()
    np.testing.assert_allclose(force, np.tile([1.2, 0.5, 0.0], (2, 1)), atol=0.12)


def test_l1_settings_are_checked(scene):
    env = QuadrotorEnv(scene, 1, device="cpu")
    with pytest.raises(ConfigError, match="expected gain < 0 and alpha in"):
        L1WindEstimator(env, gain=0.1)
