"""RMA (issue 14) with the real rsl-rl: the actor over [normalised observation, mu(e)] trained by PPO,
the adaptation module fitted to mu(e) on the policy's own rollouts (its error falls), the export
(safetensors + JSON) reproducing the trained actor and phi, the history rows the adaptation module
reads, and `wpcanode eval --controller rma` on the exported policy."""

from __future__ import annotations

import json

import numpy as np
import torch
import warp as wp
from tensordict import TensorDict

import wpcanode.rl.rma as rma
from wpcanode.cli import main
from wpcanode.rl.policy import load_policy
from wpcanode.rl.vec_env import PolicyEnv
from wpcanode.robot import get_robot
from wpcanode.robots.quadrotor.datt import DATTMethod, RMAMethod


def test_history_rows_follow_the_flown_steps(scene):
    robot = get_robot("quadrotor")
    env = robot.make_env(scene, 4, context="train", device="cpu", max_steps=30)
    method = RMAMethod(env, [robot.make_task(scene, "goal", 4, env.device)], redraw=False)
    venv = PolicyEnv(env, method, *robot.action_bounds(scene), seed=2)
    obs = venv.get_observations()
    assert obs["policy"].shape == (4, DATTMethod.policy_width - 3)  # DATT's without the wind estimate
    m = rma.ADAPTATION["history"]
    assert method.history().shape == (4, m, 14) and not method.history().any()
    g = torch.Generator().manual_seed(0)
    for k in range(3):
        venv.step(0.2 * torch.randn(4, 4, generator=g))
        x, u = wp.to_torch(env.x), wp.to_torch(env.last_command).view(-1, 4)
        torch.testing.assert_close(method.history()[:, -1], torch.cat([x[:, 3:13], u], 1))
    assert method.history()[:, : m - 3].abs().sum() == 0 and method.history()[:, m - 3 :].abs().sum() > 0
    method.reset(np.array([True, False, False, True]))
    assert not method.history()[[0, 3]].any() and method.history()[[1, 2]].any()


def test_rma_trains_both_phases_exports_them_and_eval_flies_it(tmp_path, monkeypatch):
    import rsl_rl.runners.on_policy_runner as opr

    runners, phase2 = [], []
    original, fit = opr.OnPolicyRunner.__init__, rma.train_adaptation

    def keep(self, *a, **k):
        original(self, *a, **k)
        runners.append(self)

    def keep_phi(*a, **k):
        phase2.append(fit(*a, **k))
        return phase2[-1]

    monkeypatch.setattr(opr.OnPolicyRunner, "__init__", keep)
    monkeypatch.setattr(rma, "train_adaptation", keep_phi)
    out = tmp_path / "rma"
    argv = ["train-policy", "--method", "rma", "--worlds", "32", "--env-steps", "2304", "--hidden", "32,32",
            "--adaptation-iterations", "4", "--out", str(out), "--device", "cpu"]  # fmt: skip
    assert main(argv) == 0
    meta = json.loads((out / "policy.json").read_text())
    assert meta["method"] == "rma" and meta["ppo_env_steps"] == 2304
    assert meta["rma"]["adaptation_env_steps"] == 4 * 50 * 32 == meta["env_steps"] - 2304
    curve = [r["adaptation_mse"] for r in meta["rma"]["adaptation_curve"]]
    assert len(curve) == 4 and curve[-1] < curve[0]  # phi learns mu(e) on fresh rollouts
    actor = runners[0].alg.actor
    assert isinstance(actor, rma.RMAActor)
    phi, mean, std, _ = phase2[0]
    net, _ = load_policy(str(out), "rma", "cpu")
    from wpcanode.robots.quadrotor.datt import RMAController

    robot = get_robot("quadrotor")
    scene = robot.load_scene(None, [])
    env = robot.make_env(scene, 5, context="train", device="cpu")
    ctrl = RMAController(env, robot.make_task(scene, "goal", 5, env.device), str(out))
    g = torch.Generator().manual_seed(1)
    obs = torch.randn(5, RMAMethod.policy_width, generator=g) * 2
    priv = torch.randn(5, 3, generator=g)
    hist = torch.randn(5, rma.ADAPTATION["history"], 14, generator=g)
    with torch.no_grad():
        z_hat = phi((hist - mean) / std)
        ref = actor.act_with(TensorDict({"policy": obs, "privileged": priv}, batch_size=[5]), z_hat)
        torch.testing.assert_close(ctrl.phi((hist - ctrl.h_mean) / ctrl.h_std), z_hat, rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(net(torch.cat([obs, z_hat], 1)), ref, rtol=1e-5, atol=1e-6)
        # phase 1's own action: the encoder's z of the privileged wind, exported too
        td = TensorDict({"policy": obs, "privileged": priv}, batch_size=[5])
        torch.testing.assert_close(net(torch.cat([obs, actor.extrinsics(td)], 1)), actor(td), rtol=1e-5, atol=1e-6)
    report = tmp_path / "eval.json"
    assert main(["eval", "--task", "goal", "--wind", "fan", "--controller", "rma", "--model", str(out),
                 "--device", "cpu", "--json", str(report)]) == 0  # fmt: skip
    r = json.loads(report.read_text())
    assert r["controller"] == "rma" and r["episodes"] == 8
