"""The model-free baselines' plumbing (issue 14) with the real rsl-rl (PPO, OnPolicyRunner): the VecEnv
adapter keeps rsl-rl's contract over the Warp worlds (TensorDict groups, resets inside step,
time-outs, the crash penalty), DATT's observation and reward against a numpy transcription of
their definitions, a PPO run through `wpcanode train-policy` whose exported policy (safetensors +
JSON) reproduces rsl-rl's own actor, and `wpcanode eval --controller datt` on it."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
import warp as wp
from tensordict import TensorDict

from wpcanode.cli import main
from wpcanode.core.config import ConfigError
from wpcanode.rl.policy import load_policy
from wpcanode.rl.vec_env import PolicyEnv
from wpcanode.robot import get_robot
from wpcanode.robots.quadrotor.datt import FUTURE, SPACING, DATTMethod


def body(q, v):
    """R(q)^T v for unit quaternions q (xyzw), rows; R from the standard formula."""
    x, y, z, w = q.T
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]).transpose(2, 0, 1)  # fmt: skip
    return np.einsum("eji,ej->ei", r, v)


@pytest.fixture()
def datt_env(scene):
    robot = get_robot("quadrotor")
    env = robot.make_env(scene, 6, context="train", device="cpu", max_steps=12)
    tasks = [robot.make_task(scene, name, 6, env.device) for name in robot.tasks]
    method = DATTMethod(env, tasks, seed=3)
    return PolicyEnv(env, method, *robot.action_bounds(scene), seed=1), tasks


def test_the_adapter_keeps_rsl_rls_contract(datt_env):
    venv, _ = datt_env
    obs = venv.get_observations()
    assert isinstance(obs, TensorDict) and obs["policy"].shape == (6, DATTMethod.policy_width)
    assert obs["privileged"].shape == (6, 3) and venv.num_actions == 4 and venv.max_episode_length == 12
    zero = torch.zeros(6, 4)  # the middle of every action range
    for k in range(12):
        obs, reward, done, extras = venv.step(zero)
        assert reward.shape == (6,) and torch.isfinite(reward).all() and (reward <= 0).all()
        if k < 11:
            assert not done.any() and not extras["time_outs"].any()
    assert done.all() and extras["time_outs"].all()  # the time limit, bootstrapped by PPO
    assert (venv.episode_length_buf == 0).all() and len(venv.finished) == 6  # restarted inside step
    assert (wp.to_torch(venv.env.step_count) == 0).all()


def test_leaving_the_arena_ends_with_the_penalty(datt_env, scene):
    venv, _ = datt_env
    x = venv.env.x.numpy()
    x[0, :3] = [0.0, 0.0, scene.simulation.position_limit - 0.01]
    x[0, 3:6] = [0.0, 0.0, 5.0]  # out within a step
    venv.env.x.assign(x)
    _, reward, done, extras = venv.step(torch.zeros(6, 4))
    assert done[0] and not extras["time_outs"][0] and not done[1:].any()
    assert reward[0] < -2.6 * 10  # 11 steps were left
    assert extras["log"]["/episode_failed"] == 1.0


def test_datt_observation_and_reward_follow_their_definitions(datt_env):
    venv, tasks = datt_env
    method = venv.method
    obs = venv.get_observations()["policy"].numpy()
    x = venv.env.x.numpy()
    p, v, q = x[:, :3], x[:, 3:6], x[:, 6:10]
    choice = method.choice.numpy()
    ref = np.stack([t.reference.numpy()[:, :3] for t in tasks], 1)[np.arange(6), choice]
    future = np.stack([h.numpy()[:, SPACING - 1 :: SPACING, :3] for h in method.horizon], 1)[np.arange(6), choice]
    assert future.shape == (6, FUTURE, 3)
    wind = method.l1.d_hat.numpy()
    expected = np.concatenate(
        [body(q, p - ref), body(q, v), q, body(q, wind)] + [body(q, p - future[:, j]) for j in range(FUTURE)], axis=1
    )
    np.testing.assert_allclose(obs, expected, rtol=1e-5, atol=1e-5)
    # the future points are the references 3, 6, ..., 30 control steps ahead
    dt = venv.env.dt
    circle = choice == 1
    assert circle.any() and not circle.all()  # both tasks drawn (seed 3)
    t = (venv.env.step_count.numpy()[:, None] + SPACING * np.arange(1, FUTURE + 1)[None]) * dt
    c = tasks[1].scene.task
    phase = 2 * np.pi * t / c.circle_period + c.circle_phase
    np.testing.assert_allclose(future[circle, :, 0], c.centre[0] + c.circle_radius * np.cos(phase[circle]), atol=1e-5)
    yaw = np.arctan2(2 * (q[:, 3] * q[:, 2] + q[:, 0] * q[:, 1]), 1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2))
    r = -(np.linalg.norm(p - ref, axis=1) + 0.5 * np.abs(yaw) + 0.1 * np.minimum(np.linalg.norm(v, axis=1), 1.0))
    np.testing.assert_allclose(method.reward().numpy(), r, rtol=1e-5, atol=1e-6)


def test_train_policy_exports_rsl_rls_actor_and_eval_flies_it(tmp_path, monkeypatch):
    import rsl_rl.runners.on_policy_runner as opr

    runners = []
    original = opr.OnPolicyRunner.__init__

    def keep(self, *a, **k):  # the runner train-policy builds, to compare its actor with the export
        original(self, *a, **k)
        runners.append(self)

    monkeypatch.setattr(opr.OnPolicyRunner, "__init__", keep)
    out = tmp_path / "datt"
    argv = ["train-policy", "--method", "datt", "--worlds", "32", "--env-steps", "2304", "--steps-per-env", "24",
            "--hidden", "32,32", "--mini-batches", "3", "--learning-epochs", "2", "--init-std", "0.3",
            "--out", str(out), "--device", "cpu"]  # fmt: skip
    assert main(argv) == 0
    meta = json.loads((out / "policy.json").read_text())
    assert meta["method"] == "datt" and meta["env_steps"] == 2304 and meta["iterations"] == 3
    assert meta["ppo"]["algorithm"]["num_mini_batches"] == 3 and meta["ppo"]["algorithm"]["num_learning_epochs"] == 2
    assert meta["ppo"]["actor"]["distribution_cfg"]["init_std"] == 0.3
    assert len((out / "curve.jsonl").read_text().splitlines()) == 3 and (out / "curve.png").stat().st_size > 0
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    board = EventAccumulator(str(out / "tensorboard"))  # the curve as TensorBoard scalars over environment steps
    board.Reload()
    curve = [json.loads(line) for line in (out / "curve.jsonl").read_text().splitlines()]
    assert [e.step for e in board.Scalars("datt/iteration")] == [r["env_steps"] for r in curve]
    assert [e.value for e in board.Scalars("datt/wall_s")] == pytest.approx([r["wall_s"] for r in curve])
    # no episode ends within these 72 steps: a field without a value (null in curve.jsonl) is no scalar
    assert all(r["mean_return"] is None for r in curve) and "datt/mean_return" not in board.Tags()["scalars"]
    assert not list(out.rglob("*.pt")) and not list(out.rglob("*.pkl"))  # no pickle in what users keep
    net, _ = load_policy(str(out), "datt", "cpu")
    obs = torch.randn(50, DATTMethod.policy_width) * 3
    actor = runners[0].alg.actor
    with torch.no_grad():
        ref = actor(TensorDict({"policy": obs}, batch_size=[50]))
        torch.testing.assert_close(net(obs), ref, rtol=1e-5, atol=1e-6)
    report = tmp_path / "eval.json"
    assert main(["eval", "--task", "circle", "--wind", "sinusoid", "--controller", "datt", "--model", str(out),
                 "--device", "cpu", "--json", str(report)]) == 0  # fmt: skip
    r = json.loads(report.read_text())
    assert r["controller"] == "datt" and r["episodes"] == 8


def test_policy_and_method_errors_are_one_line(tmp_path, capsys):
    with pytest.raises(ConfigError, match="expected a policy directory"):
        load_policy(str(tmp_path), "datt", "cpu")
    (tmp_path / "policy.json").write_text(json.dumps({"format": 1, "method": "rma"}))
    (tmp_path / "policy.safetensors").write_bytes(b"")
    with pytest.raises(ConfigError, match="a 'rma' policy .*expected a 'datt' policy"):
        load_policy(str(tmp_path), "datt", "cpu")
    # the shipped DATT policy with its policy.json edited: every field checked, the widths against the file's tensors
    # before anything is built (widths no memory holds were an OOM kill), one line each
    shipped = get_robot("quadrotor").scenes_dir() / "models" / "datt"
    edits = [
        (
            {"hidden": [2**30, 2**30]},
            r"policy.safetensors does not fit policy.json \(tensor mlp.0.bias: \(128,\) stored",
        ),
        ({"n_obs": 7}, r"does not fit policy.json \(tensor mlp.0.weight: \(128, 43\) stored, \(128, 7\) expected\)"),
        ({"activation": "gelu"}, "architecture: activation = 'gelu'; expected one of elu, relu, tanh, silu"),
        ({"eps": float("nan")}, "architecture: eps = nan; expected a finite number >= 0"),
        ({"hidden": "wide"}, "architecture: hidden = 'wide'; expected a list of items, each an integer in"),
    ]
    for i, (edit, message) in enumerate(edits):
        d = tmp_path / f"edited{i}"
        shutil.copytree(shipped, d)
        meta = json.loads((d / "policy.json").read_text())
        meta["architecture"].update(edit)
        (d / "policy.json").write_text(json.dumps(meta))
        with pytest.raises(ConfigError, match=message) as err:
            load_policy(str(d), "datt", "cpu")
        assert "\n" not in str(err.value)
    (d / "policy.json").write_text("{not json")
    with pytest.raises(ConfigError, match="policy.json is not valid JSON"):
        load_policy(str(d), "datt", "cpu")
    assert main(["train-policy", "--method", "ppo", "--out", str(tmp_path / "x"), "--device", "cpu"]) == 2
    assert "the quadrotor robot's model-free methods are datt" in capsys.readouterr().err
    assert main(["train-policy", "--robot", "sphero", "--method", "datt", "--out", str(tmp_path / "y"),
                 "--worlds", "4", "--env-steps", "96", "--device", "cpu"]) == 2  # fmt: skip
    assert "the sphero robot's model-free methods are none" in capsys.readouterr().err
    assert main(["train-policy", "--method", "datt", "--out", str(tmp_path / "z"), "--worlds", "4", "--env-steps", "96",
                 "--mini-batches", "0", "--device", "cpu"]) == 2  # fmt: skip
    assert "--mini-batches 0 --learning-epochs 5: expected integers >= 1" in capsys.readouterr().err
    assert main(["train-policy", "--method", "datt", "--out", str(tmp_path / "z"), "--worlds", "4", "--env-steps", "96",
                 "--init-std", "0", "--device", "cpu"]) == 2  # fmt: skip
    assert "--init-std 0.0: expected a standard deviation in (0, 1]" in capsys.readouterr().err
    assert not any((tmp_path / d).exists() for d in "xyz")
