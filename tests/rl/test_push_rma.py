"""RMA on the pushing robot (issue 14) with the real rsl-rl and mujoco-warp: the observation, the
paper's reward and the history rows recomputed in numpy from the pushes the worlds made, the starts
inside the task's widened disc, and train -> export -> `wpcanode eval --robot push --controller rma`
with the exported phi reproducing the trained one."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

import wpcanode.rl.rma as rma
from wpcanode.cli import main
from wpcanode.rl.vec_env import PolicyEnv
from wpcanode.robot import get_robot
from wpcanode.robots.push.rma import START_HEADING_DEG, START_RADIUS, PushRMAMethod


@pytest.fixture(scope="module")
def push():
    robot = get_robot("push")
    return robot, robot.load_scene(None, [])


def test_observation_reward_and_history_follow_the_pushes(push):
    robot, scene = push
    env = robot.make_env(scene, 3, context="train", device="cpu", max_steps=40)
    method = PushRMAMethod(env, scene, seed=1)
    venv = PolicyEnv(env, method, *robot.action_bounds(scene), seed=3)
    goal = np.asarray(scene.task.goal)
    x0 = env.x.numpy().astype(np.float64)
    # starts: the task's start, within START_RADIUS and +-START_HEADING_DEG
    assert np.all(np.linalg.norm(x0[:, :2] - np.asarray(scene.task.start[:2]), axis=1) <= START_RADIUS + 0.002)
    heading = np.degrees(np.arctan2(x0[:, 3], x0[:, 2])) - scene.task.start[2]
    assert np.all(np.abs(heading) <= START_HEADING_DEG + 0.5)
    m = method.adaptation["history"]
    assert method.history().shape == (3, m, 6) and not method.history().any()
    g = torch.Generator().manual_seed(0)
    before = x0
    for k in range(3):
        obs, reward, done, _ = venv.step(torch.rand(3, 3, generator=g) * 2 - 1)
        after = env.x.numpy().astype(np.float64)
        u = env.last_command.numpy().astype(np.float64)
        c, s = before[:, 2], before[:, 3]
        d = after[:, :2] - before[:, :2]
        turn = np.arctan2(after[:, 3], after[:, 2]) - np.arctan2(s, c)
        turn = (turn + math.pi) % (2 * math.pi) - math.pi
        row = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], turn, u])
        np.testing.assert_allclose(method.history()[:, -1].numpy(), row, atol=2e-5)
        d0, d1 = (np.linalg.norm(goal - b[:, :2], axis=1) for b in (before, after))
        np.testing.assert_allclose(reward.numpy(), -d1 + 5.0 * (d0 - d1) + 2.0 * np.exp(-50.0 * d1), atol=2e-5)
        ca, sa = after[:, 2], after[:, 3]
        g2 = goal - after[:, :2]
        policy = np.column_stack([ca * g2[:, 0] + sa * g2[:, 1], -sa * g2[:, 0] + ca * g2[:, 1], ca, sa, d1])
        np.testing.assert_allclose(obs["policy"].numpy(), policy, atol=2e-5)
        np.testing.assert_allclose(obs["privileged"].numpy(), 100.0 * env.privileged.numpy(), atol=1e-6)
        assert not done.any()
        before = after
    assert not method.history()[:, : m - 3].any()
    method.reset(np.array([True, False, True]))
    assert not method.history()[[0, 2]].any() and method.history()[1].any()


def test_push_rma_trains_exports_and_eval_pushes_with_it(tmp_path, monkeypatch, push):
    phase2 = []
    fit = rma.train_adaptation

    def keep_phi(*a, **k):
        phase2.append(fit(*a, **k))
        return phase2[-1]

    monkeypatch.setattr(rma, "train_adaptation", keep_phi)
    out = tmp_path / "rma"
    argv = ["train-policy", "--robot", "push", "--method", "rma", "--worlds", "8", "--env-steps", "192",
            "--hidden", "16,16", "--adaptation-iterations", "2", "--out", str(out), "--device", "cpu"]  # fmt: skip
    assert main(argv) == 0
    meta = json.loads((out / "policy.json").read_text())
    assert meta["robot"] == "push" and meta["ppo_env_steps"] == 192
    assert meta["rma"]["adaptation"]["history"] == 8 and meta["rma"]["channels_in"] == 6
    assert meta["rma"]["adaptation_env_steps"] == 2 * 40 * 8  # one 40-push episode per adaptation iteration
    robot, scene = push
    from wpcanode.robots.push.rma import PushRMAController

    env = robot.make_env(scene, 2, context="training", device="cpu")
    ctrl = PushRMAController(env, robot.make_task(scene, "goal", 2, env.device), str(out))
    phi, mean, std, _ = phase2[0]
    hist = torch.randn(2, 8, 6, generator=torch.Generator().manual_seed(4))
    with torch.no_grad():
        torch.testing.assert_close(ctrl.phi((hist - ctrl.h_mean) / ctrl.h_std), phi((hist - mean) / std))
    report = tmp_path / "eval.json"
    assert main(["eval", "--robot", "push", "--task", "goal", "--com", "training", "--controller", "rma",
                 "--model", str(out), "--device", "cpu", "--json", str(report)]) == 0  # fmt: skip
    r = json.loads(report.read_text())
    assert r["controller"] == "rma" and r["episodes"] == scene.task.starts_per_seed
    assert all(np.isfinite(r["min_goal_distance_episode_m"]))


def test_shipped_push_rma_policy_reaches_the_goal(push, tmp_path):
    """scenes/push/models/rma (603K pushes, the README's row: 0.27 cm in the training condition)
    through `eval`: every trial within 1 cm of the goal at its closest."""
    robot, _ = push
    report = tmp_path / "eval.json"
    model = str(robot.scenes_dir() / "models" / "rma")
    assert main(["eval", "--robot", "push", "--task", "goal", "--com", "training", "--controller", "rma",
                 "--model", model, "--device", "cpu", "--json", str(report)]) == 0  # fmt: skip
    r = json.loads(report.read_text())
    assert r["failed_episodes"] == 0 and max(r["min_goal_distance_episode_m"]) < 0.01
