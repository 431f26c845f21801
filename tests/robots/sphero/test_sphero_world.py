"""The rolling robot's world: the Warp kernel against a plain torch implementation of the same
physics (float64), steady states and limits from the equations, the friction map and its boundary,
the rails, the camera's finite-difference velocity and noise, the tasks' metrics against numpy, the
oracle's rollout costs against stepping copies of the world, and one-line rejection of bad input."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
import warp as wp
from wpcanode.kernels import status as status_kernels

from wpcanode.core.config import ConfigError
from wpcanode.robots.sphero.env import SpheroEnv, states
from wpcanode.robots.sphero.floors import parse_floor
from wpcanode.robots.sphero.scene import load_scene
from wpcanode.robots.sphero.torch_reference import TorchSphero

QUIET = ["simulation.position_noise=0.0", "simulation.heading_noise=0.0"]  # the camera without noise: the true state


@pytest.fixture(scope="module")
def quiet():
    return load_scene(overrides=QUIET)


@pytest.mark.parametrize(
    "floor",
    [
        "cloth",
        "paper",
        "layout1",
        "layout2",
        "layout2:0.3,0.7",
        "patches:0.8;-0.5,-0.5,0,0.2,0.25;0.1,-0.3,0.6,0.4,1.5",
    ],
)
def test_warp_matches_plain_torch(floor, quiet, device):
    n = 64
    env = SpheroEnv(quiet, n, floor=floor, device=device, max_steps=1000)
    env.reset(5)
    ref = TorchSphero(quiet, parse_floor(floor, quiet).floors[0], dtype=torch.float64)
    pose = torch.tensor(env.pose.numpy(), dtype=torch.float64)
    p, v, heading = pose[:, :2], torch.tensor(env.velocity.numpy(), dtype=torch.float64), pose[:, 2]
    lo, hi = quiet.collect_action_bounds()
    rng = np.random.default_rng(0)
    for _ in range(40):
        u = rng.uniform(lo, hi, size=(n, 2)).astype(np.float32)
        env.step(u)
        p, v, heading = ref.step(p, v, heading, torch.tensor(u, dtype=torch.float64))
    assert (env.status.numpy() == 0).all()
    got = env.pose.numpy()
    np.testing.assert_allclose(got[:, :2], p.numpy(), atol=2e-4)  # 40 steps x 16 substeps of float32
    np.testing.assert_allclose(np.cos(got[:, 2] - heading.numpy()), 1.0, atol=1e-6)
    np.testing.assert_allclose(env.velocity.numpy(), v.numpy(), atol=2e-3)
    x = env.x.numpy()  # with a silent camera the observed state is the true one
    np.testing.assert_allclose(x[:, :2], got[:, :2], atol=1e-6)
    np.testing.assert_allclose(x[:, 2:4], np.stack([np.cos(got[:, 2]), np.sin(got[:, 2])], 1), atol=1e-6)


def drive(env, command, steps):
    for _ in range(steps):
        env.step(np.tile(np.asarray(command, np.float32), (env.num_worlds, 1)))
    return env.x.numpy()


def test_steady_speed_and_the_grip_limits(quiet):
    """Driving straight at u: the speed settles where the transmitted drive balances the drag,
    L tanh(k (u - v) / L) = drag v (L the motors' or the grip's limit, solved here by bisection); getting
    there is faster on cloth; the turn rate is the grip's on paper."""
    r, f = quiet.sphero, quiet.floor
    result = {}
    for floor, rel in (("cloth", f.cloth), ("paper", f.paper)):
        env = SpheroEnv(quiet, 1, floor=floor, device="cpu", max_steps=10_000)
        env.reset(0, initial_state=states([[-1.0, 0.0]], [0.0]))
        x = drive(env, [0.5, 0.0], 3)  # 0.2 s
        result[floor] = x[0, 4]
        x = drive(env, [0.5, 0.0], 35)  # 2.5 s in all: 1.1 m, short of the far rail
        limit = min(r.accel_max, rel * f.mu * 9.81)
        lo, hi = 0.0, 0.5
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if limit * math.tanh(r.speed_gain * (0.5 - mid) / limit) > r.drag * mid else (lo, mid)
        assert x[0, 4] == pytest.approx(lo, rel=1e-4) and abs(x[0, 5]) < 1e-6, floor
    grip_paper = f.paper * f.mu * 9.81
    assert result["cloth"] > result["paper"]
    assert result["paper"] < grip_paper * 0.2 + 1e-3  # never faster than the grip allows from rest
    for floor, grip in (("cloth", f.cloth * f.mu * 9.81), ("paper", grip_paper)):
        env = SpheroEnv(quiet, 1, floor=floor, device="cpu")
        env.reset(0, initial_state=states([[0.0, 0.0]], [0.0]))
        drive(env, [0.0, r.turn_max], 1)
        turned = env.pose.numpy()[0, 2]
        assert turned <= min(r.turn_rate_max, r.turn_per_grip * grip) * quiet.dt + 1e-5
        if floor == "paper":
            assert turned == pytest.approx(r.turn_per_grip * grip * quiet.dt, rel=1e-3)  # saturated all step long


def test_friction_follows_the_patches_and_changes_at_the_boundary(quiet):
    env = SpheroEnv(quiet, 1, floor="layout1", device="cpu", max_steps=10_000)
    x0, y0, x1, y1 = quiet.floor.layouts["layout1"][0]
    env.reset(0, initial_state=states([[x1 + 0.3, 0.0]], [math.pi]))  # on cloth, heading into the patch
    seen, xs = [], []
    for _ in range(20):  # about 0.5 m: into the patch, not out of it
        drive(env, [0.4, 0.0], 1)
        seen.append(env.privileged.numpy()[0, 0])
        xs.append(env.pose.numpy()[0, 0])
    seen, xs = np.array(seen), np.array(xs)
    expected = np.where((xs >= x0) & (xs <= x1), quiet.floor.paper, quiet.floor.cloth)
    np.testing.assert_array_equal(seen, expected.astype(np.float32))
    assert seen[0] == quiet.floor.cloth and seen[-1] == quiet.floor.paper


def test_rails_keep_the_robot_on_the_table(quiet):
    env = SpheroEnv(quiet, 2, floor="cloth", device="cpu", max_steps=10_000)
    env.reset(0, initial_state=states([[0.8, 0.0], [0.0, 0.3]], [0.0, math.pi / 2]))
    for _ in range(60):
        drive(env, [1.0, 0.0], 1)
        p = env.pose.numpy()
        assert np.all(np.abs(p[:, 0]) <= quiet.floor.length / 2 - quiet.sphero.radius + 1e-6)
        assert np.all(np.abs(p[:, 1]) <= quiet.floor.width / 2 - quiet.sphero.radius + 1e-6)
    assert env.status.numpy().tolist() == [0, 0]


def test_camera_velocity_is_the_last_frames_difference_and_noise_has_its_std(device):
    scene = load_scene()
    env = SpheroEnv(scene, 2000, floor="cloth", device=device, max_steps=10_000)
    env.reset(1, initial_state=states(np.zeros((2000, 2)), np.zeros(2000)))
    drive(env, [0.0, 0.0], 2)
    frames, x, pose = env.frame_positions.numpy(), env.x.numpy(), env.pose.numpy()
    np.testing.assert_allclose(
        x[:, 4:6], (frames[:, -1] - frames[:, -2]) / scene.simulation.frame_dt, rtol=1e-4, atol=1e-4
    )
    np.testing.assert_allclose(x[:, :2], frames[:, -1])
    noise = x[:, :2] - pose[:, :2]
    assert noise.std() == pytest.approx(scene.simulation.position_noise, rel=0.05)
    heading_error = np.arctan2(x[:, 3], x[:, 2]) - pose[:, 2]
    assert heading_error.std() == pytest.approx(scene.simulation.heading_noise, rel=0.05)


def test_train_floor_draws_one_texture_per_episode(quiet):
    env = SpheroEnv(quiet, 400, floor="train", device="cpu")
    env.reset(3)
    e = env.privileged.numpy()[:, 0]
    assert set(np.unique(e)) == {np.float32(quiet.floor.cloth), np.float32(quiet.floor.paper)}
    assert 0.35 < np.mean(e == quiet.floor.paper) < 0.65
    drive(env, [0.6, 0.3], 20)
    np.testing.assert_array_equal(env.privileged.numpy()[:, 0], e)  # no boundary on a uniform floor
    ranged = SpheroEnv(quiet, 400, floor="mu:0.2-1.0", device="cpu")
    ranged.reset(3)
    values = np.unique(ranged.privileged.numpy()[:, 0])
    assert len(values) == 17 and values.min() == pytest.approx(0.2) and values.max() == pytest.approx(1.0)


def test_task_metrics_match_numpy_over_the_camera_frames(device):
    """The device-side accumulators against numpy geometry over the recorded frames: the minimum
    distance to the goal, the mean distance to the circle and to the triangle's edges."""
    from wpcanode.robots.sphero.tasks import Task

    scene = load_scene(overrides=["task.duration=1.0"])
    t = scene.task
    for name in ("goal", "circle", "triangle"):
        task = Task(scene, name, 8, device)
        env = SpheroEnv(scene, 8, floor="layout2", device=device)
        env.reset(2, initial_state=task.episode_starts(1)[:8])
        task.reset()
        frames = []
        rng = np.random.default_rng(1)
        for _ in range(env.max_steps):
            env.step(rng.uniform([0.2, -0.5], [0.8, 0.5], size=(8, 2)).astype(np.float32))
            task.accumulate(env)
            frames.append(env.frame_positions.numpy().copy())
        p = np.concatenate(frames, axis=1)  # (E, steps * frames, 2)
        if name == "goal":
            expected = np.linalg.norm(p - np.array(t.goal), axis=-1).min(1)
        elif name == "circle":
            expected = np.abs(np.linalg.norm(p - np.array(t.path_centre), axis=-1) - t.path_radius).mean(1)
        else:
            a = t.path_phase + 2 * np.pi * np.arange(4) / 3
            v = np.array(t.path_centre) + t.path_radius * np.stack([np.cos(a), np.sin(a)], 1)
            d = []
            for i in range(3):
                ab = v[i + 1] - v[i]
                u = np.clip(((p - v[i]) @ ab) / (ab @ ab), 0, 1)
                d.append(np.linalg.norm(p - (v[i] + u[..., None] * ab), axis=-1))
            expected = np.min(d, axis=0).mean(1)
        got = next(iter(task.metrics().values()))
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-6)


def test_references_move_along_the_paths(quiet):
    from wpcanode.robots.sphero.tasks import Task

    t = quiet.task
    for name in ("circle", "triangle"):
        task = Task(quiet, name, 1, "cpu")
        rows = []
        for k in range(0, 200):
            task.write_reference(wp.array([k], dtype=wp.int32, device="cpu"))
            rows.append(task.reference.numpy()[0].copy())
        rows = np.array(rows)
        p, tangent = rows[:, :2], rows[:, 3:5]
        speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / quiet.dt
        corners = np.linalg.norm(np.diff(tangent, axis=0), axis=1) > 0.5  # the triangle's vertices
        np.testing.assert_allclose(speed[~corners[:]], t.path_speed, rtol=2e-2 if name == "circle" else 1e-4)
        np.testing.assert_allclose(np.linalg.norm(tangent, axis=1), 1.0, atol=1e-6)
        np.testing.assert_allclose(
            p[0],
            np.array(t.path_centre) + t.path_radius * np.array([np.cos(t.path_phase), np.sin(t.path_phase)]),
            atol=1e-6,
        )
        assert np.all(rows[:, 5] == 0) and np.all(rows[:, 2] == t.path_speed)
    goal = Task(quiet, "goal", 1, "cpu")
    goal.write_reference(wp.zeros(1, dtype=wp.int32, device="cpu"))
    np.testing.assert_array_equal(goal.reference.numpy()[0], [*t.goal, 0.0, 1.0, 0.0, 1.0])


def test_oracle_rollout_costs_match_stepping_the_world(quiet, device):
    """The oracle's fused rollout against driving copies of the world (camera silent) with the same
    clamped actions and computing the same cost in numpy (friction held at the start's: layout 1 boundary)."""
    from wpcanode.planning.mppi import MPPI
    from wpcanode.robot import get_robot
    from wpcanode.robots.sphero.oracle import oracle_dynamics

    robot = get_robot("sphero")
    e, k, h = 2, 3, 6
    x1 = quiet.floor.layouts["layout1"][0][2]
    start = states([[x1 + 0.05, 0.0], [0.3, 0.3]], [math.pi, 0.5], [[-0.3, 0.0], [0.2, 0.1]])
    env = SpheroEnv(quiet, e, floor="cloth", device=device)  # uniform: holding e_k is then exact
    env.reset(0, initial_state=start)
    cfg = replace(
        quiet.mppi.for_task("circle", learned=False),
        num_samples=k,
        horizon=h,
        terminal_scale=1.5,
        w_action=0.1,
        discount=0.85,
    )
    cost = robot.stage_cost(robot.layout)
    planner = MPPI(oracle_dynamics(env), cfg, cost, e, *quiet.action_bounds(), [0.0, 0.0])
    from wpcanode.robots.sphero.tasks import Task

    task = Task(quiet, "circle", e, device)
    task.write_horizon_reference(env.step_count, planner.reference)
    planner.sample()
    planner.evaluate(env.x, env.privileged, planner.reference)
    got = planner.cost.numpy()
    noise, nominal, last, ref = (
        planner.noise.numpy(),
        planner.nominal.numpy(),
        planner.last_action.numpy(),
        planner.reference.numpy(),
    )
    lo, hi = quiet.action_bounds()
    w = cfg.cost
    scale = 2 / (hi - lo)
    for s in range(k):
        copy = SpheroEnv(quiet, e, floor="cloth", device=device)
        copy.reset(0, initial_state=start)
        total, u_prev = np.zeros(e), last.copy()
        for step in range(h):
            u = np.clip(nominal[:, step] + noise[:, s, step], lo, hi).astype(np.float32)
            copy.step(u)
            pose, vel = copy.pose.numpy(), copy.velocity.numpy()
            d = ref[:, step, :2] - pose[:, :2]
            hd = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], 1)
            c = w["w_position"] * (d * d).sum(1) + w["w_heading"] * ((hd - ref[:, step, 3:5]) ** 2).sum(1)
            c += w["w_speed"] * (np.linalg.norm(vel, axis=1) - ref[:, step, 2]) ** 2
            c += cfg.w_action_rate * (((u - u_prev) * scale) ** 2).sum(1) + cfg.w_action * ((u * scale) ** 2).sum(1)
            total += c * cfg.discount**step * (1 + cfg.terminal_scale if step == h - 1 else 1)
            u_prev = u
        np.testing.assert_allclose(got[:, s], total, rtol=2e-4)


@pytest.mark.parametrize(
    "bad, match",
    [
        (np.full((3, 2), np.nan), r"actions\[0, 0\] = nan: expected a finite number"),
        (np.tile([2.0, 0.0], (3, 1)), r"actions\[0, 0\] = 2: expected forward in \[0, 1\] m/s"),
        (np.tile([0.5, -3.0], (3, 1)), r"actions\[0, 1\] = -3: expected turn in \[-1, 1\] rad"),
        (np.zeros((2, 2)), r"actions: expected shape \(3, 2\)"),
    ],
)
def test_host_actions_are_checked(quiet, bad, match):
    env = SpheroEnv(quiet, 3, device="cpu")
    env.reset(0)
    with pytest.raises(ConfigError, match=match):
        env.step(bad)


@pytest.mark.parametrize(
    "spec, match",
    [
        (
            "carpet",
            r"--floor 'carpet': unknown floor; expected cloth, paper, train, mu:X or a layout \(layout1, layout2\)",
        ),
        ("mu:-1", r"--floor 'mu:-1': expected mu:X or mu:LO-HI with relative frictions in \(0, 100\]"),
        ("mu:0.9-0.2", r"--floor 'mu:0.9-0.2': expected mu:X or mu:LO-HI"),
        ("layout2:0.3,0.4,0.5", r"expected 1 or 2 relative frictions"),
        ("layout1:0", r"relative frictions in \(0, 100\]"),
        ("patches:1;0,0,1", r"expected patches:BASE;X0,Y0,X1,Y1,MU"),
        ("patches:1;0.5,0,0.1,1,0.3", r"X0 < X1 and Y0 < Y1"),
        ("patches:x;0,0,1,1,0.3", r"relative frictions"),
    ],
)
def test_bad_floors_are_one_line(quiet, spec, match):
    with pytest.raises(ConfigError, match=match):
        SpheroEnv(quiet, 2, floor=spec, device="cpu")


def test_bad_initial_state_and_scene_values(quiet):
    env = SpheroEnv(quiet, 1, device="cpu")
    with pytest.raises(ConfigError, match="initial_state: expected a heading"):
        env.reset(0, initial_state=np.zeros((1, 6), np.float32))
    with pytest.raises(ConfigError, match="task.path_radius = 0.9: the paths reach"):
        load_scene(overrides=["task.path_radius=0.9"])
    with pytest.raises(
        ConfigError, match=r"layouts.bad\[0\] = \[0.5, 0.0, 0.1, 0.2\]: expected \[x_min, y_min, x_max, y_max\]"
    ):
        load_scene(overrides=["floor.layouts.bad=[[0.5, 0.0, 0.1, 0.2]]"])
    with pytest.raises(ConfigError, match=r"sphero.toml.sphero.turn_max = -1.0: expected a positive number"):
        load_scene(overrides=["sphero.turn_max=-1.0"])
    with pytest.raises(
        ConfigError, match=r"sphero.toml.mppi.tasks.spiral: unknown task; expected one of goal, circle, triangle"
    ):
        load_scene(overrides=["mppi.tasks.spiral.w_speed=1.0"])
    env.reset(0)
    assert env.status.numpy()[0] == 0 and not (env.status.numpy()[0] & int(status_kernels.STATUS_TERMINATED))
