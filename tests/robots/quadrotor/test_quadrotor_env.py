"""The vector environment: resets by mask and seed, termination, bad actions isolated per world,
graph capture equal to eager stepping, zero-copy torch views."""

import numpy as np
import pytest
import torch
import warp as wp
from conftest import hover_rows
from wpcanode.kernels import status as status_kernels

from wpcanode.core.config import ConfigError
from wpcanode.core.seeds import world_seeds
from wpcanode.robots.quadrotor.env import QuadrotorEnv


def random_actions(scene, n, steps, seed=0):
    lo, hi = scene.collect_action_bounds()
    return np.random.default_rng(seed).uniform(lo, hi, size=(steps, n, 4)).astype(np.float32)


def test_reset_mask_leaves_other_worlds_alone(scene, device):
    env = QuadrotorEnv(scene, 6, wind="fan", device=device, max_steps=100)
    env.reset(3)
    for u in random_actions(scene, 6, 5):
        env.step(u)
    before = env.x.numpy().copy()
    mask = np.array([1, 0, 1, 0, 0, 0])
    env.reset(9, mask=mask, initial_state=hover_rows(6, positions=[0.1, 0.2, 0.3]))
    after = env.x.numpy()
    np.testing.assert_array_equal(after[mask == 0], before[mask == 0])
    np.testing.assert_allclose(after[mask == 1], hover_rows(2, positions=[0.1, 0.2, 0.3]))
    np.testing.assert_array_equal(env.step_count.numpy(), [0, 5, 0, 5, 5, 5])


def test_seeds_depend_on_the_global_world_index_only(scene, device):
    """Worlds 4..7 of one env equal worlds 0..3 of an env whose world_offset is 4."""
    whole = QuadrotorEnv(scene, 8, wind="fan", device=device, max_steps=20)
    part = QuadrotorEnv(scene, 4, wind="fan", device=device, max_steps=20, world_offset=4)
    whole.reset(5)
    part.reset(5)
    actions = random_actions(scene, 8, 10)
    for u in actions:
        whole.step(u)
        part.step(u[4:])
    np.testing.assert_array_equal(whole.x.numpy()[4:], part.x.numpy())
    np.testing.assert_array_equal(world_seeds(5, np.arange(4, 8)), part.seed.numpy())


def test_time_limit_and_bounds_terminate_and_freeze(scene, device):
    env = QuadrotorEnv(scene, 2, device=device, max_steps=3)
    far = hover_rows(2, positions=[[0, 0, 0], [scene.simulation.position_limit - 1e-3, 0, 0]])
    far[1, 3] = 5.0  # flying out of the box
    env.reset(0, initial_state=far)
    for _ in range(5):
        env.step(env.hover_command())
    status = env.status.numpy()
    assert status[0] & int(status_kernels.STATUS_TIME_LIMIT) and status[0] & int(status_kernels.STATUS_TERMINATED)
    assert status[1] & int(status_kernels.STATUS_OUT_OF_BOUNDS) and not status[1] & int(
        status_kernels.STATUS_TIME_LIMIT
    )
    np.testing.assert_array_equal(env.step_count.numpy(), [3, 1])
    assert env.done().all()


def test_nan_action_is_held_and_flagged_in_that_world_only(scene, device):
    n = 4
    clean = QuadrotorEnv(scene, n, wind="sinusoid", device=device)
    dirty = QuadrotorEnv(scene, n, wind="sinusoid", device=device)
    clean.reset(1)
    dirty.reset(1)
    actions = random_actions(scene, n, 10)
    for k, u in enumerate(actions):
        clean.step(u)
        bad = u.copy()
        if k == 4:
            bad[2, 1] = np.nan
            bad[3, 0] = 1e6  # far out of range: clamped
        dirty.step(wp.array(bad, dtype=float, device=device))  # device input: no host check
    np.testing.assert_array_equal(dirty.x.numpy()[:2], clean.x.numpy()[:2])
    status = dirty.status.numpy()
    assert status[2] & int(status_kernels.STATUS_NONFINITE_ACTION) and not status[2] & int(
        status_kernels.STATUS_TERMINATED
    )
    assert status[3] & int(status_kernels.STATUS_ACTION_CLAMPED)
    assert status[0] == 0 and status[1] == 0
    assert np.isfinite(dirty.x.numpy()).all()


def test_nonfinite_state_is_flagged_and_held(scene, device):
    env = QuadrotorEnv(scene, 2, device=device)
    env.reset(0, initial_state=hover_rows(2))
    x = env.x.numpy().copy()
    x[1, 10] = np.inf  # a body rate
    env.x.assign(x)
    held = env.x.numpy().copy()
    env.step(env.hover_command())
    assert env.status.numpy()[1] & int(status_kernels.STATUS_NONFINITE_STATE)
    np.testing.assert_array_equal(env.x.numpy()[1], held[1])
    assert env.status.numpy()[0] == 0


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.full((3, 4), np.nan), r"actions\[0, 0\] = nan: expected a finite number"),
        (np.tile([30.0, 0, 0, 0], (3, 1)), r"actions\[0, 0\] = 30: expected thrust in \[0, 24\] N"),
        (np.tile([9.81, 0, 0, 5.0], (3, 1)), r"actions\[0, 3\] = 5: expected wz in \[-3, 3\] rad/s"),
        (np.zeros((2, 4)), r"actions: expected shape \(3, 4\)"),
    ],
)
def test_host_actions_are_checked(scene, bad, match):
    env = QuadrotorEnv(scene, 3, device="cpu")
    env.reset(0)
    with pytest.raises(ConfigError, match=match):
        env.step(bad)


@pytest.mark.parametrize("n", [0, -3, 2.5, True])
def test_bad_world_counts(scene, n):
    with pytest.raises(ConfigError, match="num_worlds"):
        QuadrotorEnv(scene, n, device="cpu")


def test_graph_capture_matches_eager(scene, device):
    n, steps = 16, 20
    eager = QuadrotorEnv(scene, n, wind="fan", device=device)
    graphed = QuadrotorEnv(scene, n, wind="fan", device=device)
    eager.reset(2)
    graphed.reset(2)
    cmd = wp.array(eager.hover_command(), dtype=float, device=device)
    graph = graphed.capture_step(cmd)  # steps once eagerly, and once while capturing (not run)
    eager.step(cmd)
    for _ in range(steps):
        wp.capture_launch(graph)
        eager.step(cmd)
    np.testing.assert_array_equal(graphed.x.numpy(), eager.x.numpy())
    np.testing.assert_array_equal(graphed.privileged.numpy(), eager.privileged.numpy())
    np.testing.assert_array_equal(graphed.step_count.numpy(), steps + 1)


def test_torch_views_are_zero_copy(scene, device):
    env = QuadrotorEnv(scene, 3, wind="constant:0.5", device=device)
    env.reset(0, initial_state=hover_rows(3))
    x = env.torch_state()
    e = env.torch_privileged()
    assert x.shape == (3, 13) and e.shape == (3, 3)
    x[1, 2] = 7.0
    assert env.x.numpy()[1, 2] == 7.0
    env.step(torch.tensor(env.hover_command(), device=x.device))
    assert float(x[0, 0]) == pytest.approx(env.x.numpy()[0, 0]) and float(x[0, 0]) > 0
    assert float(e[0, 0]) == pytest.approx(0.5)


def test_the_ground_plane_holds_a_body_and_lets_it_take_off(scene, device):
    """QuadrotorEnv.ground: world 0 with zero thrust rests on a plane at z = 0.5 (position on it, velocity
    and rates zero), world 1 above it falls onto it; hover-plus thrust lifts off; with the default
    (-inf, no ground) the same steps fall through where the plane was."""
    env = QuadrotorEnv(scene, 2, device=device)
    env.ground = 0.5
    env.reset(0, initial_state=hover_rows(2, [[0.0, 0.0, 0.5], [1.0, 0.0, 1.0]]))
    for _ in range(100):  # 2 s with the motors off
        env.step(np.zeros((2, 4), np.float32))
    x = env.x.numpy()
    np.testing.assert_allclose(x[:, 2], 0.5, atol=1e-6)
    np.testing.assert_allclose(x[:, 3:6], 0.0, atol=1e-6)
    assert np.all(env.status.numpy() & status_kernels.FAILED == 0)
    for _ in range(50):  # 1 s at 1.5 x hover thrust
        env.step(np.tile([1.5 * scene.vehicle.hover_thrust, 0.0, 0.0, 0.0], (2, 1)).astype(np.float32))
    assert np.all(env.x.numpy()[:, 2] > 0.7)
    free = QuadrotorEnv(scene, 1, device=device)
    free.reset(0, initial_state=hover_rows(1, [[0.0, 0.0, 0.5]]))
    for _ in range(10):
        free.step(np.zeros((1, 4), np.float32))
    assert free.x.numpy()[0, 2] < 0.4 and free.x.numpy()[0, 5] < -1.5  # through where the plane was, falling
