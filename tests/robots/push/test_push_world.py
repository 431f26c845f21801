"""The pushing worlds on mujoco-warp against MuJoCo's own C stepping of single-world models compiled
with the weight moved (MuJoCo, not our kernels, computes those models' composite inertia): the
per-world centres of mass, the trajectories of a push sequence per offset, the time-varying weight,
the disturbance; the contact regularisation against mujoco_warp.set_const; the push primitive's
geometry; graph capture; the tasks' footprint metric against numpy; the oracle's rollout costs
against pushing copies of the world; one-line rejection of bad input."""

import math

import mujoco
import numpy as np
import pytest
import warp as wp
from wpcanode.kernels import status as status_kernels

from wpcanode.core.config import ConfigError
from wpcanode.robots.push.conditions import parse_condition
from wpcanode.robots.push.env import PushEnv, states
from wpcanode.robots.push.mujoco_reference import mujoco_model, push_sequence, pusher_paths
from wpcanode.robots.push.scene import load_scene

QUIET = ["camera.position_noise=0.0", "camera.heading_noise=0.0"]  # the camera without noise: the true pose
OFFSETS_CM = (0.0, 1.8, 3.6, 6.0, -2.5)  # the paper's training placements and test offsets
START = np.array([0.1, -0.05, 0.3])  # [x, y, yaw]
PUSHES = np.array([[0.04, 0.0, 0.0], [0.03, 0.4, 0.05], [0.02, -0.3, -0.06], [0.0, 0.1, 0.02]], np.float32)


@pytest.fixture(scope="module")
def quiet():
    return load_scene(overrides=QUIET)


def offsets_env(scene, device, conditions=None, max_steps=40):
    conditions = conditions or [f"com:{o}" for o in OFFSETS_CM]
    env = PushEnv(scene, len(conditions), conditions, device=device, max_steps=max_steps)
    env.reset(0, initial_state=states(np.tile(START[:2], (env.num_worlds, 1)), np.full(env.num_worlds, START[2])))
    return env


def run(env, actions) -> np.ndarray:
    """(E, P + 1, 3) true poses before and after every push of actions (P, 3), the same for every world."""
    poses = [env.pose.numpy().copy()]
    for u in actions:
        env.step(np.tile(u, (env.num_worlds, 1)))
        poses.append(env.pose.numpy().copy())
    return np.stack(poses, 1)


def test_per_world_inertia_matches_mujoco_compiling_the_moved_weight(quiet, device):
    env = offsets_env(quiet, device)
    b = quiet.model.box_body
    ipos, inertia = env.model.body_ipos.numpy()[:, b], env.model.body_inertia.numpy()[:, b]
    iquat = env.model.body_iquat.numpy()[:, b]
    for i, cm in enumerate(OFFSETS_CM):
        m = mujoco_model(quiet, cm / 100)
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, m.body_iquat[b])
        r = r.reshape(3, 3)
        full = r @ np.diag(m.body_inertia[b]) @ r.T  # MuJoCo's principal axes may be permuted
        np.testing.assert_allclose(ipos[i], m.body_ipos[b], atol=1e-7)
        np.testing.assert_allclose(np.diag(inertia[i]), full, rtol=1e-5, atol=1e-10)
        np.testing.assert_array_equal(iquat[i], [1, 0, 0, 0])
    # the Moderate offset (+6 cm) is the weight against the wall: the scene's limit
    assert quiet.max_offset == pytest.approx(0.06)


ACROSS = (("com:1.8/1.5", 0.018, 0.015), ("com:-4/-2.5", -0.04, -0.025), ("com:0/2", 0.0, 0.02))


def test_a_weight_across_the_axis_matches_mujoco(quiet, device):
    """The weight anywhere in the box's plane (com:X/A): the centre of mass, the full inertia tensor (products of
    inertia, principal axes turned about z) and the pushes against MuJoCo compiling the moved weight; e stays the
    long-axis position; a weight that moves along the axis keeps its offset across it; a weight outside the cavity
    is refused in one line."""
    specs = [spec for spec, _, _ in ACROSS] + ["com:-2>3@2/1"]
    env = offsets_env(quiet, device, specs)
    b = quiet.model.box_body
    ipos, inertia, iquat = (getattr(env.model, f).numpy()[:, b] for f in ("body_ipos", "body_inertia", "body_iquat"))

    def tensor(quat, moments):
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, np.asarray(quat, np.float64))
        r = r.reshape(3, 3)
        return r @ np.diag(moments) @ r.T

    for i, (_, d, a) in enumerate(ACROSS):
        m = mujoco_model(quiet, d, across=a)
        np.testing.assert_allclose(ipos[i], m.body_ipos[b], atol=1e-7)
        ref = tensor(m.body_iquat[b], m.body_inertia[b])
        assert abs(ref[0, 1]) > 1e-6 or d == 0.0  # a product of inertia where both offsets are non-zero
        np.testing.assert_allclose(tensor(iquat[i], inertia[i]), ref, rtol=1e-5, atol=1e-9)
    got = run(env, PUSHES)
    assert (env.status.numpy() == 0).all()
    for i, (_, d, a) in enumerate(ACROSS):
        ref = push_sequence(quiet, d, START, PUSHES, across=a)
        np.testing.assert_allclose(got[i, :, :2], ref[:, :2], atol=1e-5)
        np.testing.assert_allclose(np.cos(got[i, :, 2] - ref[:, 2]), 1.0, atol=1e-7)
    ref = push_sequence(quiet, [-0.02, -0.02, 0.03, 0.03], START, PUSHES, across=0.01)
    np.testing.assert_allclose(got[3, :, :2], ref[:, :2], atol=1e-5)
    np.testing.assert_allclose(env.privileged.numpy()[:, 0], [0.018, -0.04, 0.0, 0.03], atol=1e-7)
    # the offset across turns a centre push: the same push as the centred box's, a different path
    centred = push_sequence(quiet, 0.0, START, PUSHES)
    assert np.abs(got[2, 1:, :2] - centred[1:, :2]).max() > 1e-3
    with pytest.raises(ConfigError, match=r"--com 'com:1/3': across = 3.0 cm: expected within \+-2.50 cm"):
        parse_condition("com:1/3", quiet)
    with pytest.raises(ConfigError, match="--com 'com:1/x'"):
        parse_condition("com:1/x", quiet)


def test_contact_regularisation_matches_set_const(quiet, device):
    """body_invweight0 (what the contact solver's regularisation reads) as mujoco_warp.set_const
    computes it from the same inertial fields (the weight along the axis and across it)."""
    import mujoco_warp as mjw

    env = offsets_env(quiet, device, [f"com:{o}" for o in OFFSETS_CM] + [spec for spec, _, _ in ACROSS])
    ours = env.model.body_invweight0.numpy().copy()
    with wp.ScopedDevice(env.device):
        mjw.set_const(env.model, env.data)
    np.testing.assert_allclose(ours, env.model.body_invweight0.numpy(), rtol=1e-5)


def test_pushes_match_single_world_mujoco_c_per_offset(quiet, device):
    """A sequence of straight, angled and off-centre pushes of the five offsets at once against each
    offset's own MuJoCo C model: within 10 um and 0.01 deg after four pushes (float32 against float64)."""
    env = offsets_env(quiet, device)
    got = run(env, PUSHES)
    assert (env.status.numpy() == 0).all()
    for i, cm in enumerate(OFFSETS_CM):
        ref = push_sequence(quiet, cm / 100, START, PUSHES)
        np.testing.assert_allclose(got[i, :, :2], ref[:, :2], atol=1e-5)
        np.testing.assert_allclose(np.cos(got[i, :, 2] - ref[:, 2]), 1.0, atol=1e-7)
    # the offsets matter: a centre push turns the box away from the side its weight is on
    turn = np.degrees(got[:, 1, 2] - got[:, 0, 2])
    assert abs(turn[0]) < 0.1
    assert turn[1] < -3 and turn[2] < turn[1] and turn[3] < turn[2] and turn[4] > 3
    # the observed state is the true pose with a silent camera; e is the weight's position
    x = env.x.numpy()
    np.testing.assert_allclose(x[:, :2], got[:, -1, :2], atol=1e-6)
    np.testing.assert_allclose(env.privileged.numpy()[:, 0], np.array(OFFSETS_CM) / 100, atol=1e-7)


def test_the_table_is_isotropic(quiet, device):
    """The same push of the same box from any yaw moves it the same way in its own frame (the elliptic
    friction cone; a pyramidal one is anisotropic in the table's axes)."""
    yaws = np.array([0.0, 0.3, 0.785, 2.0, -1.2])
    env = PushEnv(quiet, 5, "training", device=device, max_steps=5)
    env.reset(0, initial_state=states(np.zeros((5, 2)), yaws))
    poses = run(env, PUSHES[:2])
    c, s = np.cos(yaws), np.sin(yaws)
    d = poses[:, -1, :2]
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], 1)
    np.testing.assert_allclose(local, np.tile(local[:1], (5, 1)), atol=2e-4)
    np.testing.assert_allclose(poses[:, -1, 2] - yaws, poses[0, -1, 2] - yaws[0], atol=2e-3)


def test_time_varying_weight_moves_at_its_push(device):
    """The weight starts centred and sits at its draw from `after` from push switch_step on: e, the
    inertial fields and the trajectory (against MuJoCo C with the model swapped between pushes)."""
    scene = load_scene(overrides=[*QUIET, "conditions.time_varying.switch_step=2"])
    env = offsets_env(scene, device, ["time_varying"] * 3)
    after = env.weight_after.numpy().copy()
    assert np.all((after >= 0.01) & (after <= 0.06)) and len(set(after.tolist())) == 3
    es = [env.privileged.numpy()[:, 0].copy()]
    poses = [env.pose.numpy().copy()]
    for u in PUSHES:
        env.step(np.tile(u, (3, 1)))
        es.append(env.privileged.numpy()[:, 0].copy())
        poses.append(env.pose.numpy().copy())
    es, poses = np.array(es), np.stack(poses, 1)
    np.testing.assert_array_equal(es[:2], 0.0)  # e_k is the weight push k applies
    np.testing.assert_allclose(es[2:], np.tile(after, (len(PUSHES) - 1, 1)), atol=1e-7)
    b = scene.model.box_body
    np.testing.assert_allclose(env.model.body_ipos.numpy()[:, b, 0], 0.5 / 0.7 * after, rtol=1e-5)
    for i in range(3):
        ref = push_sequence(scene, [0.0, 0.0, after[i], after[i]], START, PUSHES)
        np.testing.assert_allclose(poses[i, :, :2], ref[:, :2], atol=1e-5)


def test_a_weight_given_as_data_moves_at_its_push(quiet):
    """com:X>Y@K: e is X cm before push K and Y cm from it on, as the scene's time_varying condition with
    the same switch does."""
    env = offsets_env(quiet, "cpu", ["com:-2.5>4@2", "com:1>-3@1"])
    es = [env.privileged.numpy()[:, 0].copy()]
    for u in PUSHES[:3]:
        env.step(np.tile(u, (2, 1)))
        es.append(env.privileged.numpy()[:, 0].copy())
    np.testing.assert_allclose(np.array(es), [[-0.025, 0.01], [-0.025, -0.03], [0.04, -0.03], [0.04, -0.03]], atol=1e-7)


def test_disturbance_pushes_the_box_along_minus_y(quiet, device):
    """The disturbance condition's force after pushes 1, 5, 20 (here 1): against MuJoCo C with the
    same force, and against the same pushes without it (the box slides ~2-3 cm in -y)."""
    env = offsets_env(quiet, device, ["disturbance", "training"])
    got = run(env, PUSHES[:3])
    kicked = push_sequence(quiet, 0.036, START, PUSHES[:3], kicks=(1,))
    np.testing.assert_allclose(got[0, :, :2], kicked[:, :2], atol=1e-5)
    np.testing.assert_allclose(got[1, :2], got[0, :2], atol=1e-6)  # identical until the kick
    dy = got[0, 2, 1] - got[1, 2, 1]
    assert -0.04 < dy < -0.015
    assert (env.status.numpy() == 0).all()


def test_push_primitive_geometry(quiet):
    """The pusher's path: it starts gap + radius in front of the face at u_loc, leaves and ends at
    rest, and travels gap / cos(u_angle) + u_len along the direction u_angle from the face normal."""
    p = quiet.primitive
    a, b = quiet.model.half_size[:2]
    r = quiet.model.pusher_radius
    for yaw, u in ((0.0, (0.03, 0.0, 0.05)), (1.0, (0.02, 0.4, -0.06)), (-2.5, (0.0, -0.5, 0.0))):
        path = pusher_paths(quiet, np.array([[0.2, -0.1, yaw]]), np.array([u]))[0]
        c, s = math.cos(yaw), math.sin(yaw)
        local = (path[:, :2] - [0.2, -0.1]) @ np.array([[c, -s], [s, c]])  # into the box frame
        assert local[0, 1] == pytest.approx(-b - p.gap - r, abs=1e-6)  # distance to the face
        direction = np.array([math.sin(u[1]), math.cos(u[1])])
        travel = local[-1] - local[0]
        np.testing.assert_allclose(travel, (p.gap / math.cos(u[1]) + u[0]) * direction, atol=1e-6)
        at_face = local[0] + (p.gap / math.cos(u[1])) * direction  # where the pusher meets the face
        assert at_face[0] == pytest.approx(u[2], abs=1e-6) and at_face[1] == pytest.approx(-b - r, abs=1e-6)
        steps = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1)
        assert steps[0] < 0.01 * steps.max() and steps[-1] < 0.01 * steps.max()  # cosine profile: from and to rest
        np.testing.assert_allclose(path[:, 2], quiet.model.pusher_height)
        assert abs(u[2]) < a


def test_captured_step_matches_the_env_step(quiet, device):
    a, b = offsets_env(quiet, device), offsets_env(quiet, device)
    u = wp.array(np.tile(PUSHES[1], (a.num_worlds, 1)), dtype=float, device=a.device)
    run(a, [PUSHES[1]] * 3)
    graph = b.capture_step(u)  # one push eagerly, the capture records
    wp.capture_launch(graph)
    wp.capture_launch(graph)
    if device == "cpu":
        np.testing.assert_array_equal(a.pose.numpy(), b.pose.numpy())
    else:  # mujoco-warp's CUDA kernels sum with atomics: float32 rounding differs run to run (<= 4.2e-7 on an H100)
        np.testing.assert_allclose(a.pose.numpy(), b.pose.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(a.step_count.numpy(), b.step_count.numpy())


def test_reset_mask_leaves_other_worlds_alone(quiet, device):
    env = offsets_env(quiet, device)
    run(env, PUSHES[:1])
    before = env.pose.numpy().copy()
    mask = np.array([1, 0, 1, 0, 0])
    env.reset(7, mask=mask)
    after = env.pose.numpy()
    np.testing.assert_array_equal(after[mask == 0], before[mask == 0])
    assert np.all(np.abs(after[mask == 1, :2]) <= quiet.collect.start_range)  # random poses
    assert (env.step_count.numpy()[mask == 1] == 0).all() and (env.step_count.numpy()[mask == 0] == 1).all()
    qpos = env.data.qpos.numpy()
    np.testing.assert_allclose(qpos[mask == 1, 2], quiet.model.box_height)


def test_time_limit_clamping_and_nan_actions(quiet, device):
    env = offsets_env(quiet, device, ["centred"] * 3, max_steps=2)
    u = wp.array(np.array([[1.0, 0.0, 0.0], [np.nan, 0.0, 0.0], [0.02, 0.0, 0.0]], np.float32), device=env.device)
    env.step(u)
    status = env.status.numpy()
    assert (
        status[0] & status_kernels.STATUS_ACTION_CLAMPED
        and status[1] & status_kernels.STATUS_NONFINITE_ACTION
        and status[2] == 0
    )
    np.testing.assert_allclose(env.last_command.numpy()[0], [quiet.primitive.u_len[1], 0.0, 0.0])
    env.step(u)
    assert (env.status.numpy() & status_kernels.STATUS_TIME_LIMIT).all() and (env.step_count.numpy() == 2).all()
    frozen = env.pose.numpy().copy()
    env.step(u)  # terminated worlds stay put
    np.testing.assert_array_equal(env.pose.numpy(), frozen)


def test_train_condition_draws_the_three_placements(quiet):
    env = PushEnv(quiet, 60, "train", device="cpu")
    env.reset(1)
    e = env.privileged.numpy()[:, 0]
    values, counts = np.unique(np.round(e, 6), return_counts=True)
    np.testing.assert_allclose(values, [0.0, 0.018, 0.036])
    assert counts.min() >= 10
    env.reset(1)
    np.testing.assert_array_equal(env.privileged.numpy()[:, 0], e)  # the same seeds, the same draws


def test_footprint_clearance_against_numpy(device):
    from wpcanode.robots.push.tasks import Task

    scene = load_scene(overrides=[*QUIET, "task.obstacle=[0.0, 0.0, 0.02]"])
    rng = np.random.default_rng(3)
    n = 64
    env = PushEnv(scene, n, "centred", device=device)
    poses = np.c_[rng.uniform(-0.2, 0.2, (n, 2)), rng.uniform(-np.pi, np.pi, n)]
    env.reset(0, initial_state=states(poses[:, :2], poses[:, 2]))
    task = Task(scene, "obstacle", n, env.device)
    task.reset()
    env.step_count.fill_(1)  # as if after a push
    task.accumulate(env)
    got = task.metrics()["obstacle_clearance"]
    a, b = scene.model.half_size[:2]
    # numpy: the distance from the post's centre to the rectangle, by dense sampling of its boundary and inside
    u, v = np.meshgrid(np.linspace(-a, a, 401), np.linspace(-b, b, 201))
    pts = np.stack([u.ravel(), v.ravel()], 1)
    for i, (x, y, yaw) in enumerate(poses):
        c, s = math.cos(yaw), math.sin(yaw)
        world = pts @ np.array([[c, s], [-s, c]]) + [x, y]
        inside = abs(c * -x + s * -y) <= a and abs(-s * -x + c * -y) <= b
        if not inside:
            assert got[i] == pytest.approx(np.linalg.norm(world, axis=1).min() - 0.02, abs=6e-4)
        else:
            assert got[i] < -0.02
    dist = task.metrics()["min_goal_distance"]
    np.testing.assert_allclose(dist, np.linalg.norm(poses[:, :2] - scene.task.goal, axis=1), atol=1e-6)


def test_oracle_costs_match_pushing_copies(quiet, device):
    """The oracle's rollout cost of a sample = the cost of the poses its own pushes reach (zero noise:
    every sample pushes the nominal sequence)."""
    from wpcanode.planning.mppi import MPPI
    from wpcanode.robots.push.robot import ROBOT

    scene = load_scene(
        overrides=[
            *QUIET,
            "mppi.num_samples=2",
            "mppi.horizon=2",
            "mppi.noise_sigma=[1e-9,1e-9,1e-9]",
            "mppi.discount=0.7",
        ]
    )
    env = offsets_env(scene, device, ["com:3.6", "com:-2.5/2"])  # the true weight, across the axis too
    config = scene.mppi
    low, high = scene.action_bounds()
    nominal = ROBOT.nominal_action(scene)
    planner = MPPI(ROBOT.oracle_dynamics(env), config, ROBOT.stage_cost(ROBOT.layout), 2, low, high, nominal)
    task = ROBOT.make_task(scene, "goal", 2, env.device)
    task.write_horizon_reference(env.step_count, planner.reference)
    planner.noise.zero_()
    planner.dynamics.rollout_costs(planner, env.x, env.privileged, planner.reference)
    cost = planner.cost.numpy()
    poses = run(env, [nominal, nominal])
    d = np.linalg.norm(poses[:, 1:, :2] - scene.task.goal, axis=2)
    w = config.cost["w_position"]
    expected = w * d[:, 0] + config.discount * w * d[:, 1] * (1 + config.terminal_scale)
    np.testing.assert_allclose(cost, np.tile(expected[:, None], (1, 2)), rtol=1e-4)


@pytest.mark.parametrize(
    "spec, message",
    [
        ("windy", "unknown condition"),
        ("com:9", r"within \+-6.00 cm"),
        ("com:a", "expected one of"),
        ("com:3:1", "lo <= hi"),
        ("com:nan", "within"),
        ("com:1>2", "com:X>Y@K"),
        ("com:1>2@x", "com:X>Y@K"),
        ("com:1>9@3", r"within \+-6.00 cm"),
    ],
)
def test_bad_conditions_are_one_line_errors(quiet, spec, message):
    with pytest.raises(ConfigError, match=message) as err:
        parse_condition(spec, quiet)
    assert "\n" not in str(err.value)


def test_bad_input_is_one_line_errors(quiet):
    env = PushEnv(quiet, 2, "centred", device="cpu")
    for bad, message in (
        (np.array([[0.05, 0.0, 0.0]] * 2), r"actions\[0, 0\] = 0.05: expected u_len in \[0, 0.04\] m"),
        (np.zeros((3, 3)), r"expected shape \(2, 3\)"),
        (np.array([[0.0, 0.0, np.inf]] * 2), "expected a finite number"),
    ):
        with pytest.raises(ConfigError, match=message):
            env.step(bad)
    with pytest.raises(ConfigError, match="expected 1 or 2 conditions"):
        env.set_condition(["centred"] * 3)
    with pytest.raises(ConfigError, match="non-zero length"):
        env.reset(0, initial_state=np.zeros((2, 4)))
    for override, message in (
        ("conditions.moderate.com=[7.0]", "within \\+-6.00 cm"),
        ("primitive.u_loc=[-0.2, 0.2]", "contact points on the face"),
        ("collect.u_len=[0.0, 0.1]", "inside the primitive's"),
        ("mjcf=missing.xml", "no such file"),
        ("disturbance.time=1.0", "at most primitive.settle_time"),
    ):
        with pytest.raises(ConfigError, match=message) as err:
            load_scene(overrides=[override])
        assert "\n" not in str(err.value)
