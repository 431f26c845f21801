"""The model-based baselines behind the model interface (issue 14): CaDM and the variational
meta-learning model learn z from the last transitions end to end, in one phase, and plan through
the same MPPI, evaluation and checkpoints as Ours. Their losses are checked against plain torch
written from the papers' definitions (CaDM's forward + 0.5 x backward multi-step losses; the KL of a
diagonal Gaussian to N(0, I) from torch.distributions), the padding of short histories against the
controller's reset, and the wrong-checkpoint cases are one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from wpcanode.cli import main
from wpcanode.collect import collect
from wpcanode.core.config import ConfigError
from wpcanode.learning.baselines import context_loss
from wpcanode.learning.dataset import load_dataset
from wpcanode.learning.models import state_error
from wpcanode.learning.train_job import load_train_config, model_layout, run_training
from wpcanode.learning.training import history_windows, trajectories_from, windows
from wpcanode.robot import get_robot

SMALL = ["model.hidden=[32, 32]", "model.context_hidden=[32, 16]", "model.latent_dim=4", "phase1.epochs=4",
         "phase1.batches_per_epoch=15", "phase1.batch_size=256", "phase1.curriculum=[[0, 5]]",
         "phase1.patience=10"]  # fmt: skip


@pytest.fixture(scope="module")
def runs(tmp_path_factory, scene):
    root = tmp_path_factory.mktemp("ctx")
    collect(scene, root / "d", worlds=32, trajectories=32, steps=40, device="cpu", progress=False)
    for context in ("cadm", "meta"):
        run_training(1, str(root / "d"), str(root / context), f"quadrotor-{context}", SMALL, echo=lambda *_: None)
    return root


def model_of(runs, context):
    from wpcanode.learning.checkpoint import load_checkpoint

    model, meta = load_checkpoint(str(runs / context))
    return model, meta


def batch(runs, model, horizon=5, n=64):
    robot = get_robot("quadrotor")
    traj = trajectories_from(load_dataset(runs / "d"), model.layout.columns_in(robot.layout))
    g = torch.Generator().manual_seed(0)
    t = torch.randint(0, len(traj), (n,), generator=g)
    k = torch.randint(0, traj.steps - horizon + 1, (n,), generator=g)
    x0, u, _, target = windows(traj, horizon, t, k)
    return traj, t, k, history_windows(model, traj, t, k), x0, u, target


def test_cadm_loss_is_forward_plus_half_backward(runs):
    model, meta = model_of(runs, "cadm")
    assert meta["phase"] == 1 and model.config.context == "cadm" and model.config.backward_weight == 0.5
    _, _, _, hist, x0, u, target = batch(runs, model)
    with torch.no_grad():
        z = model.adapt(hist, x0)
        fwd, x = [], x0
        for j in range(u.shape[1]):  # x_{k+j+1} = x_{k+j} + f(x, u, z)
            x = model.step(x, u[:, j], z)
            fwd.append(x)
        states = [x0] + [target[:, j] for j in range(u.shape[1])]
        back, x = [], states[-1]
        for j in reversed(range(u.shape[1])):  # from x_{k+H} back to x_k with CaDM's backward model
            x = model.backward_step(x, u[:, j], z)
            back.append(x)
        ref = (
            state_error(model, torch.stack(fwd, 1), target).mean()
            + 0.5 * state_error(model, torch.stack(back, 1), torch.stack(states[:-1][::-1], 1)).mean()
        )
        got = context_loss(model, hist, x0, u, target, training=True)
        plain = context_loss(model, hist, x0, u, target, training=False)
    torch.testing.assert_close(got, ref, rtol=1e-5, atol=1e-7)
    torch.testing.assert_close(plain, state_error(model, torch.stack(fwd, 1), target).mean(), rtol=1e-5, atol=1e-7)


def test_meta_loss_adds_the_gaussian_kl(runs):
    model, _ = model_of(runs, "meta")
    _, _, _, hist, x0, u, target = batch(runs, model)
    with torch.no_grad():
        mean, logvar = model.posterior(hist, x0)
        kl = (
            torch.distributions.kl_divergence(
                torch.distributions.Normal(mean, (0.5 * logvar).exp()), torch.distributions.Normal(0.0, 1.0)
            )
            .sum(-1)
            .mean()
        )
        torch.manual_seed(7)
        with_kl = context_loss(model, hist, x0, u, target, training=True)
        torch.manual_seed(7)  # the same sampled z
        eps = torch.randn_like(mean)
        z = mean + eps * (0.5 * logvar).exp()
        forward = state_error(model, model.rollout(x0, u, z), target).mean()
    torch.testing.assert_close(with_kl, forward + model.config.kl_weight * kl, rtol=1e-5, atol=1e-7)
    # planning uses the mean
    torch.testing.assert_close(model.adapt(hist, x0), mean)


@pytest.mark.parametrize("context", ["cadm", "meta"])
def test_training_learns_and_the_checkpoint_says_how(runs, context):
    rows = [json.loads(line) for line in (runs / context / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["val_loss"] < rows[0]["val_loss"], rows
    summary = json.loads((runs / context / "summary.json").read_text())
    assert list(summary["open_loop_errors"]) == ["adaptive"]  # no privileged latent to report
    model, meta = model_of(runs, context)
    assert meta["train_config"]["model"]["context"] == context and model.encoder is None
    assert hasattr(model, "backward_net") == (context == "cadm")


def test_short_histories_pad_alike_in_training_and_in_the_loop(runs, scene):
    """At k = 0 the history is all padding: in training (history_windows) and after the controller's
    reset the rows hold the first state with the mean action, so the transitions are without motion."""
    from wpcanode.planning.controllers import CaDMMPPI
    from wpcanode.robots.quadrotor.env import QuadrotorEnv
    from wpcanode.robots.quadrotor.tasks import Task

    model, _ = model_of(runs, "cadm")
    traj, t, _, _, _, _, _ = batch(runs, model)
    hist = history_windows(model, traj, t[:2], torch.zeros(2, dtype=torch.long))
    x_first = traj.X[t[:2], 0]
    torch.testing.assert_close(hist[..., : model.nx], x_first[:, None].expand(-1, model.config.history, -1))
    torch.testing.assert_close(hist[..., model.nx :], model.u_mean.expand(2, model.config.history, -1))
    env = QuadrotorEnv(scene, 2, wind="none", device="cpu")
    task = Task(scene, "goal", 2, env.device)
    ctrl = CaDMMPPI(env, task, str(runs / "cadm"))
    env.reset(0, initial_state=task.episode_starts(1)[:2])
    ctrl.reset()
    rows = ctrl.history.numpy()
    np.testing.assert_allclose(rows[..., : model.nx], np.repeat(ctrl.observe().numpy()[:, None], 10, 1), atol=0)
    np.testing.assert_allclose(rows[..., model.nx :], np.tile(model.u_mean.numpy(), (2, 10, 1)), atol=0)


def test_eval_controllers_cadm_and_meta_write_json(runs, tmp_path):
    for context in ("cadm", "meta"):
        out = tmp_path / f"{context}.json"
        argv = ["eval", "--task", "goal", "--wind", "sinusoid", "--controller", context, "--model", str(runs / context),
                "--set", "mppi.num_samples=32", "--device", "cpu", "--json", str(out)]  # fmt: skip
        assert main(argv) == 0
        report = json.loads(out.read_text())
        assert report["controller"] == context and report["episodes"] == len(report["rmse_episode_m"]) == 8
        assert report["model"] == str(runs / context)


def test_wrong_checkpoints_are_one_line_errors(runs, capsys):
    cases = [
        (["eval", "--controller", "meta", "--model", str(runs / "cadm")], "expected a meta checkpoint"),
        (["eval", "--controller", "mppi-fixed", "--model", str(runs / "cadm")], "expected a Phase 1 two-phase"),
        (
            [
                "train",
                "--phase",
                "2",
                "--config",
                "quadrotor-cadm",
                "--init",
                str(runs / "cadm"),
                "--data",
                str(runs / "d"),
                "--out",
                str(runs / "p2"),
            ],
            "learns z end to end in one phase",
        ),  # fmt: skip
    ]
    for argv, message in cases:
        extra = ["--json", str(runs / "x.json"), "--device", "cpu"] if argv[0] == "eval" else ["--device", "cpu"]
        assert main(argv + extra) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert message in err[-1], err
    assert not (runs / "p2").exists()


def test_model_config_names_the_contexts():
    robot = get_robot("quadrotor")
    with pytest.raises(ConfigError, match="context = 'rma': expected one of two-phase, cadm, meta"):
        load_train_config(robot, "quadrotor-cadm", ["model.context=rma"])
    cfg = load_train_config(robot, "quadrotor-cadm")
    assert cfg.model.hidden == (200, 200, 200, 200) and cfg.model.activation == "silu"
    assert cfg.model.history == 10 and cfg.model.latent_dim == 10 and cfg.model.context_hidden == (256, 128, 64)
    assert model_layout(robot, cfg.model).state == robot.layout.select(robot.model_blocks).state
