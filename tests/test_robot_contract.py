"""The robot contract, for every registered robot: reset / step / graph capture bit-equal, per-world
seeds and masks, a dataset round trip, a tiny Phase 1 and Phase 2 training run, one MPPI step through
the learned model (Phase 1, Phase 2, Fixed NODE) and through the oracle, the stage cost's Warp function
against its torch twin, pictures, and bad input rejected with one line."""

from dataclasses import replace

import numpy as np
import pytest
import torch
import warp as wp

from wpcanode.core.config import ConfigError
from wpcanode.robot import get_robot, robot_names

# Short episodes and small planners per robot, so that the contract runs in seconds on the CPU.
SMALL = {
    "quadrotor": ["task.duration=0.4", "task.final_window=0.2"],
    "sphero": ["task.duration=0.4", "task.starts_per_seed=4"],
    "push": ["task.pushes=2", "task.starts_per_seed=3"],
}
PLANNER = ["mppi.num_samples=16", "mppi.horizon=5"]


@pytest.fixture(params=robot_names())
def robot(request):
    return get_robot(request.param)


def small_scene(robot, *extra):
    return robot.load_scene(overrides=[*SMALL.get(robot.name, []), *PLANNER, *extra])


def random_actions(robot, scene, n, steps, seed=0):
    lo, hi = robot.data.collect_bounds(scene)
    return np.random.default_rng(seed).uniform(lo, hi, size=(steps, n, len(lo))).astype(np.float32)


def test_layout_and_scene(robot):
    lay = robot.layout
    assert lay.nx == sum(b - a for _, a, b in lay.blocks) and lay.nu == len(robot.data.action_units) and lay.ne >= 1
    assert set(robot.model_blocks) <= {b[0] for b in lay.blocks} and lay.block("position") is not None
    scene = robot.load_scene()
    assert scene.robot == robot.name and scene.dt > 0 and scene.episode_steps >= 1
    low, high = robot.action_bounds(scene)
    c_low, c_high = robot.data.collect_bounds(scene)
    assert np.all(low <= c_low) and np.all(c_high <= high) and np.all(low <= robot.nominal_action(scene))
    assert len(scene.mppi.noise_sigma) == lay.nu and robot.tasks
    assert robot.cli.default_context and robot.data.train_context
    ranges = robot.data.plausible_ranges(scene)  # every robot bounds its position and its context
    assert set(ranges) <= set(lay.state) | set(lay.privileged) and set(lay.privileged) <= set(ranges)
    a, b = lay.block("position")
    assert set(lay.state[a:b]) <= set(ranges) and all(np.isfinite(r).all() and r[0] < r[1] for r in ranges.values())


def test_the_core_is_small_and_the_rest_are_facets(robot):
    """Robot's own members are the core the whole engine uses (at most 13); the CLI and demo, data checks,
    controllers, benchmarks and pictures are facet objects that know their robot."""
    from wpcanode.robot import BenchFacet, CommandFacet, ControlFacet, DataFacet, Robot, ViewFacet

    core = {n for n in dir(Robot) if not n.startswith("_")} | set(Robot.__annotations__)
    assert len(core) <= 13, sorted(core)
    for attr, base in (("cli", CommandFacet), ("data", DataFacet), ("control", ControlFacet), ("bench", BenchFacet),
                       ("view", ViewFacet)):  # fmt: skip
        facet = getattr(robot, attr)
        assert isinstance(facet, base) and facet.robot is robot, attr


def test_every_controller_keeps_the_controller_contract(robot):
    """evaluate, online learning and the bench call reset, the action and witness of any controller."""
    from wpcanode.core.controller import Controller
    from wpcanode.evaluate import controllers

    for name, cls in controllers(robot).items():
        assert issubclass(cls, Controller) and cls.name == name, name
        assert not getattr(cls, "__abstractmethods__", None), name


def test_reset_step_and_capture_are_bit_equal(robot, device):
    scene = small_scene(robot)
    n, steps = 8, 6
    eager = robot.make_env(scene, n, context=robot.data.train_context, device=device, max_steps=100)
    graphed = robot.make_env(scene, n, context=robot.data.train_context, device=device, max_steps=100)
    for env in (eager, graphed):
        env.reset(3)
    np.testing.assert_array_equal(eager.x.numpy(), graphed.x.numpy())
    u = wp.array(random_actions(robot, scene, n, 1)[0], dtype=float, device=device)
    graph = graphed.capture_step(u)  # one eager step, one captured (not run)
    eager.step(u)
    for _ in range(steps):
        wp.capture_launch(graph)
        eager.step(u)
    for name in ("x", "privileged", "step_count", "status"):
        a, b = getattr(graphed, name).numpy(), getattr(eager, name).numpy()
        if device == "cpu" or a.dtype.kind != "f":
            np.testing.assert_array_equal(a, b, err_msg=name)
        else:  # mujoco-warp's CUDA kernels sum with atomics: float32 rounding differs from run to run (measured
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=name)  # <= 7.7e-7 on an H100)
    assert np.isfinite(eager.x.numpy()).all() and (eager.step_count.numpy() == steps + 1).all()


def test_seeds_follow_the_global_world_index_and_masks_isolate(robot):
    scene = small_scene(robot)
    whole = robot.make_env(scene, 8, context=robot.data.train_context, device="cpu")
    part = robot.make_env(scene, 4, context=robot.data.train_context, device="cpu", world_offset=4)
    whole.reset(7)
    part.reset(7)
    np.testing.assert_array_equal(whole.x.numpy()[4:], part.x.numpy())
    np.testing.assert_array_equal(whole.privileged.numpy()[4:], part.privileged.numpy())
    before = whole.x.numpy().copy()
    whole.reset(8, mask=np.array([1, 0, 0, 0, 0, 0, 0, 0]))
    np.testing.assert_array_equal(whole.x.numpy()[1:], before[1:])
    assert not np.array_equal(whole.x.numpy()[0], before[0])


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Per robot: a tiny dataset and a Phase 1 and Phase 2 checkpoint trained on it."""
    from wpcanode.collect import collect
    from wpcanode.learning.train_job import run_training

    out = {}
    for name in robot_names():
        robot = get_robot(name)
        root = tmp_path_factory.mktemp(f"contract-{name}")
        collect(small_scene(robot), root / "d", worlds=16, trajectories=24, steps=30, device="cpu", progress=False)
        over = [
            "model.hidden=[16, 16]",
            "model.latent_dim=2",
            "model.encoder_hidden=[8]",
            "model.adaptive_channels=8",
            "model.adaptive_hidden=[8]",
            "model.history=24",
            "model.adaptive_kernels=[8, 5, 5]",
            "model.adaptive_stride=2",
            "phase1.epochs=2",
            "phase1.batches_per_epoch=3",
            "phase1.batch_size=64",
            "phase1.curriculum=[[0, 1], [1, 3]]",
            "phase2.epochs=1",
            "phase2.batches_per_epoch=3",
            "phase2.batch_size=64",
        ]
        s1 = run_training(1, str(root / "d"), str(root / "p1"), None, over, echo=lambda *_: None)
        s2 = run_training(2, str(root / "d"), str(root / "p2"), None, over, init=str(root / "p1"), echo=lambda *_: None)
        out[name] = (root, s1, s2)
    return out


def test_dataset_round_trip(robot, trained):
    from wpcanode.learning.dataset import load_dataset

    root, _, _ = trained[robot.name]
    d = load_dataset(root / "d")
    assert d.robot == robot.name and d.layout == robot.layout and len(d) == 24 * 30
    assert (
        d.x.shape == (len(d), robot.layout.nx)
        and d.u.shape == (len(d), robot.layout.nu)
        and d.e.shape == (len(d), robot.layout.ne)
    )
    same = d.trajectory_id[1:] == d.trajectory_id[:-1]
    np.testing.assert_array_equal(d.x_next[:-1][same], d.x[1:][same])
    lo, hi = np.array(d.manifest["random_actions"]["low"]), np.array(d.manifest["random_actions"]["high"])
    assert np.all(d.u >= lo - 1e-6) and np.all(d.u <= hi + 1e-6)
    for a, b in robot.layout.unit_blocks():
        np.testing.assert_allclose(np.linalg.norm(d.x[:, a:b], axis=1), 1.0, atol=1e-5)
    assert d.manifest["plausible_ranges"]  # and the data are inside them (load_dataset checks)


def test_on_policy_data_from_the_learned_model(robot, trained, tmp_path):
    """collect --policy mppi --model: MPPI through a Phase 1 model (the paper's Phase 2 data for
    pushing), the model recorded in the manifest, the actions inside the collect bounds."""
    from wpcanode.collect import collect
    from wpcanode.learning.dataset import load_dataset

    root, _, _ = trained[robot.name]
    scene = small_scene(robot)
    m = collect(
        scene,
        tmp_path / "on",
        worlds=2,
        trajectories=2,
        steps=3,
        device="cpu",
        progress=False,
        policy="mppi",
        epsilon=0.0,
        model=str(root / "p1"),
    )
    assert m["policy"] == {"name": "mppi", "epsilon": 0.0, "model": str(root / "p1")} and m["transitions"] == 6
    d = load_dataset(tmp_path / "on")
    lo, hi = robot.data.collect_bounds(scene)
    assert np.all(d.u >= lo - 1e-6) and np.all(d.u <= hi + 1e-6)
    with pytest.raises(ConfigError, match="expected --model CKPT exactly with --policy mppi"):
        collect(scene, tmp_path / "bad", worlds=2, trajectories=2, steps=3, device="cpu", policy="mppi")


def test_tiny_training_gives_both_phases(robot, trained):
    _, s1, s2 = trained[robot.name]
    assert s1["phase"] == 1 and s2["phase"] == 2 and s1["robot"] == s2["robot"] == robot.name
    # the same data in both phases: the transitions behind the model are counted once
    assert s1["data_transitions"] == s1["training_transitions"] == s2["training_transitions"] == 24 * 30
    assert set(s2["open_loop_errors"]) == {"privileged", "fixed", "adaptive"}
    row = s2["open_loop_errors"]["adaptive"]["1"]
    assert np.isfinite(row["position_m"]) and np.isfinite(row["state_loss"])


@pytest.mark.parametrize("controller, phase", [("mppi", 1), ("mppi", 2), ("mppi-fixed", 1), ("mppi-oracle", None)])
def test_one_planning_step_through_the_learned_model_and_the_oracle(robot, trained, controller, phase):
    from wpcanode.evaluate import make_controller

    root, _, _ = trained[robot.name]
    scene = small_scene(robot, "mppi.rollouts=warp")
    env = robot.make_env(scene, 3, context=robot.cli.default_context, device="cpu")
    task = robot.make_task(scene, robot.tasks[-1], 3, env.device)
    env.reset(0, initial_state=task.episode_starts(1)[:3])
    task.reset()
    ctrl = make_controller(controller, env, task, str(root / f"p{phase}") if phase else None)
    ctrl.reset()
    task.write_reference(env.step_count)
    u = ctrl().numpy()
    low, high = robot.action_bounds(scene)
    assert (
        u.shape == (3, robot.layout.nu)
        and np.isfinite(u).all()
        and np.all(u >= low - 1e-6)
        and np.all(u <= high + 1e-6)
    )
    assert not ctrl.planner.flagged().any()


def test_learned_closed_loop_captures_like_eager(robot, trained):
    from wpcanode.evaluate import evaluate

    root, _, _ = trained[robot.name]
    scene = small_scene(robot, "mppi.rollouts=warp", "mppi.latent_estimate=module")  # the paper's h: capturable
    context = robot.cli.default_context
    runs = [
        evaluate(scene, robot.tasks[0], context, "mppi", device="cpu", model=str(root / "p2"), capture=c)[0]
        for c in (False, True)
    ]
    metric = runs[0]["metric"]
    assert runs[0][f"{metric}_episode_m"] == runs[1][f"{metric}_episode_m"] and runs[1]["graph_captured"]


def test_stage_cost_function_and_its_torch_twin_agree(robot):
    """The robot's wp.func inside the fused rollout kernel and its torch twin, through the same planner
    with the same noise: the same costs (every term on, obstacles included)."""
    from wpcanode.learning.models import ContextDynamics, ModelConfig
    from wpcanode.planning.mppi import MPPI, TorchDynamics
    from wpcanode.planning.warp_dynamics import WarpStateNet

    scene = small_scene(robot)
    layout = robot.layout.select(robot.model_blocks)
    torch.manual_seed(0)
    model = ContextDynamics(ModelConfig(hidden=(16, 16), latent_dim=3, history=24), layout, scene.dt)
    cost = robot.stage_cost(layout)
    cfg = replace(
        scene.mppi,
        num_samples=24,
        horizon=6,
        w_action=0.1,
        w_action_rate=0.2,
        obstacle_lambda=2.0,
        obstacle_kappa=5.0,
        terminal_scale=1.0,
        cost={k: 0.5 + i for i, k in enumerate(scene.mppi.cost)},
    )
    e = 3
    env = robot.make_env(scene, e, context=robot.cli.default_context, device="cpu")
    task = robot.make_task(scene, robot.tasks[-1], e, "cpu")
    env.reset(1, initial_state=task.episode_starts(1)[:e])
    x = wp.array(env.x.numpy()[:, layout.columns_in(robot.layout)], dtype=float, device="cpu")
    z = wp.array(np.random.default_rng(0).normal(size=(e, 3)).astype(np.float32), dtype=float, device="cpu")
    low, high = robot.action_bounds(scene)
    obstacles = np.array([[0.1, 0.05, 0.0, 0.05]], np.float32)
    out = []
    for dynamics in (WarpStateNet(model, "cpu"), TorchDynamics(model, "cpu")):
        planner = MPPI(dynamics, cfg, cost, e, low, high, robot.nominal_action(scene), obstacles=obstacles)
        task.write_horizon_reference(env.step_count, planner.reference)
        action = planner.command(x, z, planner.reference).numpy().copy()
        out.append((planner.cost.numpy().copy(), action))
    np.testing.assert_allclose(out[1][0], out[0][0], rtol=1e-4)
    np.testing.assert_allclose(out[1][1], out[0][1], rtol=1e-4, atol=1e-5)


def test_pictures(robot, tmp_path):
    from pxr import Usd

    from wpcanode.evaluate import evaluate
    from wpcanode.render import write_animation, write_png

    scene = small_scene(robot)
    result, rollout = evaluate(scene, robot.tasks[-1], robot.cli.default_context, device="cpu", record=True)
    assert rollout.states.shape == (scene.episode_steps + 1, result["episodes"], robot.layout.nx)
    write_png(tmp_path / "r.png", rollout, "contract", robot, scene, robot.cli.default_context)
    write_animation(tmp_path / "r.gif", rollout, robot, scene, robot.cli.default_context, episodes=2)
    robot.view.write_usd(tmp_path / "r.usda", rollout, scene, robot.cli.default_context)
    assert (tmp_path / "r.png").stat().st_size > 10_000 and (tmp_path / "r.gif").read_bytes()[:6] in (
        b"GIF89a",
        b"GIF87a",
    )
    assert Usd.Stage.Open(str(tmp_path / "r.usda")).GetEndTimeCode() == scene.episode_steps


def test_bad_input_is_one_line(robot, trained, tmp_path):
    from wpcanode.evaluate import evaluate
    from wpcanode.learning.checkpoint import CheckpointError, load_checkpoint

    scene = small_scene(robot)
    for call, match in (
        (
            lambda: evaluate(scene, "somersault", robot.cli.default_context, device="cpu"),
            "--task 'somersault': unknown task",
        ),
        (lambda: robot.make_env(scene, 2, context="lava", device="cpu"), "'lava'"),
        (lambda: robot.make_env(scene, 0, device="cpu"), "num_worlds = 0"),
        (
            lambda: evaluate(scene, robot.tasks[0], robot.cli.default_context, "teleport", device="cpu"),
            "--controller 'teleport'",
        ),
    ):
        with pytest.raises(ConfigError, match=match) as err:
            call()
        assert "\n" not in str(err.value)
    env = robot.make_env(scene, 2, device="cpu")
    env.reset(0)
    with pytest.raises(ConfigError, match=r"actions: expected shape|actions\["):
        env.step(np.zeros((3, robot.layout.nu)))
    others = [n for n in robot_names() if n != robot.name]
    if others:  # a checkpoint of another robot is refused
        other_root = trained[others[0]][0]
        with pytest.raises(
            CheckpointError, match=f"a model of the '{others[0]}' robot; expected one of '{robot.name}'"
        ):
            load_checkpoint(other_root / "p1", robot=robot)
