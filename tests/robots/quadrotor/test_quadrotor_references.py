"""The Warp world against two independent implementations: a plain torch version of the same
step, and the same vehicle as a Newton free rigid body stepped in lockstep."""

import numpy as np
import pytest
import torch
import warp as wp

from wpcanode.robots.quadrotor.env import QuadrotorEnv
from wpcanode.robots.quadrotor.newton_reference import NewtonQuadrotor
from wpcanode.robots.quadrotor.pid import CascadedPID
from wpcanode.robots.quadrotor.scene import load_scene
from wpcanode.robots.quadrotor.tasks import Task
from wpcanode.robots.quadrotor.torch_reference import TorchQuadrotor


@pytest.mark.parametrize("vehicle", ["generic-1kg", "crazyflie"])
def test_warp_matches_plain_torch(vehicle, device):
    scene = load_scene(vehicle=vehicle)
    n = 64
    wind = f"constant:{0.15 * scene.vehicle.hover_thrust},0,{-0.05 * scene.vehicle.hover_thrust}"
    env = QuadrotorEnv(scene, n, wind=wind, device=device, max_steps=1000)
    env.reset(3)
    ref = TorchQuadrotor(scene.vehicle, scene.simulation.dt, scene.simulation.substeps, dtype=torch.float64)
    as_t = lambda a: torch.tensor(a.numpy(), dtype=torch.float64)  # noqa: E731
    x13 = as_t(env.x)
    x, w, s, integral = x13[:, :10], x13[:, 10:13], as_t(env.motor_speed), torch.zeros(n, 3, dtype=torch.float64)
    lo, hi = scene.collect_action_bounds()
    rng = np.random.default_rng(0)
    for _ in range(50):
        u = rng.uniform(lo, hi, size=(n, 4)).astype(np.float32)
        wind = as_t(env.privileged)
        env.step(u)
        x, w, s, integral = ref.step(x, w, s, integral, torch.tensor(u, dtype=torch.float64), wind)
    assert (env.status.numpy() == 0).all()  # no world terminated or clamped
    # float32 kernel against a float64 reference after 500 substeps of random flight
    scale = np.abs(x.numpy()).max()
    np.testing.assert_allclose(env.x.numpy()[:, :10], x.numpy(), atol=2e-5 * scale)
    np.testing.assert_allclose(env.x.numpy()[:, 10:13], w.numpy(), atol=1e-4)
    np.testing.assert_allclose(env.motor_speed.numpy(), s.numpy(), rtol=1e-5)
    np.testing.assert_allclose(env.rate_integral.numpy(), integral.numpy(), atol=1e-5)


def quat_angle(a, b):
    return 2 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=1)), 0, 1))


@pytest.mark.parametrize("task", ["goal", "circle"])
def test_newton_lockstep_agrees_over_seconds(task, device):
    """Our closed loop flies 3 s (PID + PI rate loop + motors, sinusoid wind, 2 ms physics steps);
    Newton integrates the same vehicle from the same motor speeds and wind, open loop, and stays
    within millimetres of us."""
    scene = load_scene(overrides=["simulation.dt=0.002", "simulation.substeps=1", "task.duration=3.0"])
    n = 8
    env = QuadrotorEnv(scene, n, wind="sinusoid", device=device)
    tasks = Task(scene, task, n, device)
    pid = CascadedPID(env, tasks)
    env.reset(0, initial_state=tasks.episode_starts(1))
    newton_quad = NewtonQuadrotor(env)
    newton_quad.sync_from_env()
    wind = wp.zeros((n, 3), dtype=float, device=device)
    travelled = 0.0
    for _ in range(env.max_steps):
        tasks.write_reference(env.step_count)
        wp.copy(wind, env.privileged)
        before = env.x.numpy()[:, :3].copy()
        env.step(pid())
        newton_quad.step(wind)
        travelled += np.linalg.norm(env.x.numpy()[:, :3] - before, axis=1).max()
    ours, theirs = env.x.numpy(), newton_quad.model_state()
    assert travelled > 0.5  # it really flew
    assert np.abs(ours[:, :3] - theirs[:, :3]).max() < 5e-3
    assert np.abs(ours[:, 3:6] - theirs[:, 3:6]).max() < 5e-3
    assert quat_angle(ours[:, 6:10], theirs[:, 6:]).max() < 5e-3
    np.testing.assert_allclose(ours[:, 10:13], newton_quad.body_rates(), atol=2e-3)
