"""The 3-D viewer (wpcanode.viewer): recordings read back with Rerun's own reader, the served web viewer, the sample
fan against the model's own rollout, every robot's solids."""

from __future__ import annotations

import gc
import socket
import urllib.request

import numpy as np
import pytest
import torch

import wpcanode.viewer as viewer_module
from wpcanode.core.config import ConfigError
from wpcanode.evaluate import evaluate, make_controller
from wpcanode.robot import Shapes, get_robot, robot_names
from wpcanode.viewer import Viewer, ViewerConfig, read_recording

pytest.importorskip("rerun")


def test_an_evaluation_recording_has_every_world_the_fan_and_the_latent_at_every_step(tmp_path):
    """A Phase 2 evaluation of the rolling robot (3 s, 16 worlds): the bodies and references at every step 0..T, the
    picked world's fan, plan and latent (z~ and g(e), one entity per latent dimension) at every control step, the
    floor once (static); the viewer changes nothing of the result."""
    robot = get_robot("sphero")
    scene = robot.load_scene(None, ["task.duration=3.0"])
    model = str(robot.scenes_dir() / "models" / "phase2")
    path = tmp_path / "run.rrd"
    plain, _ = evaluate(scene, "goal", "layout1", "mppi", device="cpu", model=model)
    viewed, _ = evaluate(scene, "goal", "layout1", "mppi", device="cpu", model=model,
                         view=ViewerConfig(str(path), world=3, samples=16))  # fmt: skip
    metric = plain["metric"]
    assert viewed[f"{metric}_episode_m"] == plain[f"{metric}_episode_m"]
    steps = round(3.0 / scene.dt)
    entities = read_recording(path)
    for name in ("/world/bodies/body", "/world/bodies/heading", "/world/reference"):
        assert entities[name]["steps"] == list(range(steps + 1)), name
    nz = len([n for n in entities if n.startswith("/latent/z_tilde/")])
    assert nz == 4 and len([n for n in entities if n.startswith("/latent/g_e/")]) == nz
    for name in ("/plan/samples", "/plan/chosen", "/plan/path", "/latent/z_tilde/0", "/latent/g_e/0"):
        assert entities[name]["steps"] == list(range(steps)), name
    assert entities["/world/scene/table"]["static"] == 1 and entities["/world/scene/patches"]["static"] == 1
    import rerun as rr

    assert len(rr.chunk.RrdReader(path).blueprints()) == 1  # the layout (3-D view, latent plots) opens with it


def test_every_view_step_logs_what_the_config_says(tmp_path):
    """--view-every 5 logs steps 0, 5, ...; a controller that is no learned planner (PID) logs no plan; the wind shows
    as one arrow per world."""
    robot = get_robot("quadrotor")
    scene = robot.load_scene(None, ["task.duration=1.0"])
    path = tmp_path / "pid.rrd"
    evaluate(scene, "goal", "sinusoid", "pid", device="cpu", view=ViewerConfig(str(path), every=5))
    entities = read_recording(path)
    assert entities["/world/bodies/rotors"]["steps"] == list(range(0, 51, 5))
    assert entities["/world/context"]["steps"] == list(range(0, 51, 5))
    assert not [n for n in entities if n.startswith("/plan") or n.startswith("/latent")]


def test_the_fan_is_the_models_rollout_of_the_scored_samples():
    """sample_fan's paths are ContextDynamics.rollout of the clamped warm start + noise from the planned state and
    latent (an independent loop), and its costs are the planner's for those samples."""
    robot = get_robot("quadrotor")
    scene = robot.load_scene(None, ["mppi.num_samples=32", "mppi.horizon=10"])
    env = robot.make_env(scene, 2, context="sinusoid", device="cpu")
    task = robot.make_task(scene, "goal", 2, env.device)
    ctrl = make_controller("mppi", env, task, str(robot.scenes_dir() / "models" / "phase1"))
    env.reset(0, initial_state=task.episode_starts(1, 0)[:2])
    ctrl.reset()
    task.reset()
    for _ in range(3):
        task.write_reference(env.step_count)
        env.step(ctrl())
    task.write_reference(env.step_count)
    warm = ctrl.planner.nominal.numpy()[1].copy()
    ctrl()
    paths, costs, plan = ctrl.sample_fan(1, warm, 8)
    pick = np.unique(np.linspace(0, 31, 8).round().astype(int))
    u = np.clip(warm + ctrl.planner.noise.numpy()[1, pick], ctrl.planner.u_low.numpy(), ctrl.planner.u_high.numpy())
    x0 = torch.as_tensor(ctrl.state.numpy()[1:2]).expand(len(pick), -1)
    z = torch.as_tensor(ctrl.z.numpy()[1:2]).expand(len(pick), -1)
    with torch.no_grad():
        ref = ctrl.model.rollout(x0, torch.as_tensor(u), z).numpy()
    assert paths.shape == (len(pick), 11, ctrl.model.nx) and plan.shape == (11, ctrl.model.nx)
    np.testing.assert_allclose(paths[:, 0], x0.numpy())
    np.testing.assert_allclose(paths[:, 1:], ref, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(costs, ctrl.planner.cost.numpy()[1, pick])
    with torch.no_grad():
        chosen = ctrl.model.rollout(x0[:1], torch.as_tensor(ctrl.planner.updated.numpy()[1:2]), z[:1]).numpy()
    np.testing.assert_allclose(plan[1:], chosen[0], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("name", robot_names())
def test_every_robot_draws_its_scene_and_bodies(name, tmp_path):
    """Each robot's solids for E worlds: one per world per part, finite, inside the recording it logs."""
    robot = get_robot(name)
    scene = robot.load_scene(None, [])
    x = robot.bench.bench_state(scene, 3).astype(np.float32)
    e = np.zeros((3, robot.layout.ne), np.float32)
    u = np.tile(robot.nominal_action(scene).astype(np.float32), (3, 1))
    bodies = robot.view.body_shapes(scene, x, e, u)
    assert bodies and set(robot.view.body_shapes(scene, x, e)) <= set(bodies)
    for part, s in bodies.items():
        assert isinstance(s, Shapes) and s.kind in ("box", "ellipsoid", "cylinder")
        assert len(s.centers) % 3 == 0 and np.isfinite(s.centers).all(), part
    viewer = Viewer(robot, scene, robot.cli.default_context, ViewerConfig(str(tmp_path / "v.rrd")), robot.tasks[-1])
    start, stop = robot.layout.block("position")
    viewer.frame(0, x, x[:, start:stop], e, u)
    viewer.close()
    entities = read_recording(tmp_path / "v.rrd")
    assert {f"/world/bodies/{part}" for part in bodies} <= set(entities)
    still = robot.view.scene_shapes(scene, robot.cli.default_context, robot.tasks[-1])
    assert {f"/world/scene/{n}" for n in still} <= set(entities)


def test_the_served_viewer_answers_on_loopback():
    """serve:PORT: Rerun's web viewer page on PORT (the browser app), its data stream on PORT + 1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    robot = get_robot("sphero")
    scene = robot.load_scene(None, [])
    viewer = Viewer(robot, scene, "layout1", ViewerConfig(f"serve:{port}"), "goal")
    page = urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10).read().decode()
    assert "<html" in page.lower() and "rerun" in page.lower()
    with socket.create_connection(("127.0.0.1", port + 1), timeout=5):
        pass
    assert viewer.url.startswith(f"http://127.0.0.1:{port}/?url=")
    viewer.close()
    del viewer
    gc.collect()  # a finished evaluation's served viewer stays up (keep_serving holds the CLI's process)
    with socket.create_connection(("127.0.0.1", port + 1), timeout=5):
        pass
    viewer_module._SERVING.clear()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"target": "out.mp4"}, "expected a recording path ending in .rrd, or serve[:PORT]"),
        ({"target": "a.rrd", "samples": -1}, "--view-samples -1: expected an integer >= 0"),
        ({"target": "a.rrd", "world": 1.5}, "--view-world 1.5: expected an integer >= 0"),
    ],
)
def test_bad_viewer_options_are_refused(kwargs, message):
    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        ViewerConfig(**kwargs)


def test_the_viewer_is_refused_with_a_captured_graph(tmp_path):
    robot = get_robot("sphero")
    with pytest.raises(ConfigError, match="--view: the viewer reads every step on the host"):
        evaluate(robot.load_scene(None, []), "goal", "layout1", "mppi-oracle", device="cpu", capture=True,
                 view=ViewerConfig(str(tmp_path / "v.rrd")))  # fmt: skip
    assert not (tmp_path / "v.rrd").exists()


def test_the_pusher_stands_where_the_push_starts():
    """Pushing's pusher: gap + its radius in front of the box's -y face at u_loc along it (straight push), turned with
    the box (a quarter turn maps the box's -y face to its +x side)."""
    robot = get_robot("push")
    scene = robot.load_scene(None, [])
    m, gap = scene.model, scene.primitive.gap
    x = np.array([[0.1, 0.2, 1.0, 0.0], [0.1, 0.2, 0.0, 1.0]], np.float32)
    u = np.array([[0.02, 0.0, 0.03], [0.02, 0.0, 0.03]], np.float32)
    pusher = robot.view.body_shapes(scene, x, np.zeros((2, 1), np.float32), u)["pusher"].centers
    back = m.half_size[1] + m.pusher_radius + gap
    np.testing.assert_allclose(pusher[0, :2], [0.1 + 0.03, 0.2 - back], atol=1e-6)
    np.testing.assert_allclose(pusher[1, :2], [0.1 + back, 0.2 + 0.03], atol=1e-6)


def test_the_weight_is_drawn_where_it_is():
    """Pushing's weight in the viewer at its offset along the box's long axis and across it (drawn_context: e and the
    condition's offset across, which e does not hold), turned with the box; against the env's own placement."""
    from wpcanode.robots.push.env import PushEnv, states

    robot = get_robot("push")
    scene = robot.load_scene(None, [])
    env = PushEnv(scene, 2, ["com:1.8/2", "com:-3"], device="cpu")
    env.reset(0, initial_state=states(np.array([[0.1, 0.2], [0.0, 0.0]]), np.array([0.0, np.pi / 2])))
    e = robot.view.drawn_context(env)
    np.testing.assert_allclose(e, [[0.018, 0.02], [-0.03, 0.0]], atol=1e-7)
    weight = robot.view.body_shapes(scene, env.x.numpy(), e)["weight"].centers
    np.testing.assert_allclose(weight[0, :2], [0.1 + 0.018, 0.2 + 0.02], atol=1e-6)
    np.testing.assert_allclose(weight[1, :2], [0.0, -0.03], atol=1e-6)  # a quarter turn: the long axis along +y
    np.testing.assert_allclose(robot.view.body_shapes(scene, env.x.numpy(), e[:, :1])["weight"].centers[0, :2],
                               [0.1 + 0.018, 0.2], atol=1e-6)  # fmt: skip


def test_one_context_per_episode_draws_world_zeros_scene(tmp_path):
    """A context per episode (evaluate's list form): the still scene is the first episode's (layout 2's two patches)."""
    robot = get_robot("sphero")
    scene = robot.load_scene(None, [])
    viewer = Viewer(robot, scene, ["layout2", "layout1"], ViewerConfig(str(tmp_path / "v.rrd")), "goal")
    viewer.close()
    assert viewer.context == "layout2"
    assert "/world/scene/patches" in read_recording(tmp_path / "v.rrd")
