"""No silent NaN (issue 16): a diverging run stops with one line and writes nothing; a checkpoint
with non-finite weights or non-positive scales is refused on load, and a model with non-finite weights is
not written; a model that is finite but
blows up in the planner's rollouts makes every episode count as failed, with its flagged steps in
the eval JSON; metrics files are always valid JSON."""

from __future__ import annotations

import json
import math
import shutil

import pytest
from safetensors.torch import load_file, save_file

from wpcanode.cli import main
from wpcanode.collect import collect
from wpcanode.core.config import ConfigError
from wpcanode.core.fileio import sha256_file
from wpcanode.learning.checkpoint import META, WEIGHTS, CheckpointError, load_checkpoint
from wpcanode.learning.train_job import run_training
from wpcanode.learning.training import TrainingDiverged, jsonl_logger

TINY = ["phase1.epochs=1", "phase1.batches_per_epoch=3", "phase1.curriculum=[[0, 1]]", "phase1.batch_size=64"]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory, scene):
    root = tmp_path_factory.mktemp("nan")
    collect(scene, root / "d", worlds=16, trajectories=16, steps=20, device="cpu", progress=False)
    run_training(1, str(root / "d"), str(root / "p1"), "quadrotor-small", TINY, echo=lambda *_: None)
    return root


def _rewrite(ckpt, change) -> None:
    """Change the weights of a checkpoint copy and re-sign them (the hash check is not what is tested)."""
    tensors = load_file(str(ckpt / WEIGHTS))
    change(tensors)
    save_file(tensors, str(ckpt / WEIGHTS))
    meta = json.loads((ckpt / META).read_text())
    meta["weights_sha256"] = sha256_file(ckpt / WEIGHTS)
    (ckpt / META).write_text(json.dumps(meta))


def test_a_diverging_run_stops_with_one_line_and_writes_nothing(tiny, tmp_path, capsys):
    out = tmp_path / "p1"
    with pytest.raises(TrainingDiverged, match=r"phase 1 epoch 0: training loss (nan|inf).*nothing was written"):
        run_training(1, str(tiny / "d"), str(out), "quadrotor-small", [*TINY, "phase1.lr=1e35"], echo=lambda *_: None)
    assert list(tmp_path.iterdir()) == []  # no checkpoint, no staging directory
    rc = main(["train", "--phase", "1", "--data", str(tiny / "d"), "--out", str(out), "--config", "quadrotor-small",
               *sum((["--set", o] for o in [*TINY, "phase1.lr=1e35"]), []), "--device", "cpu", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "diverged" in err and "\n" not in err and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda t: t[next(k for k in t if "state_net" in k)].view(-1).__setitem__(0, math.nan), "holds 1 NaN or inf"),
        (lambda t: t[next(k for k in t if "encoder" in k)].view(-1).__setitem__(0, math.inf), "holds 1 NaN or inf"),
        (lambda t: t["x_std"].__setitem__(0, 0.0), "x_std has a value <= 0"),
        (lambda t: t["u_std"].__setitem__(0, -1.0), "u_std has a value <= 0"),
    ],
)
def test_a_checkpoint_with_bad_weights_is_refused(tiny, tmp_path, change, message):
    ckpt = tmp_path / "bad"
    shutil.copytree(tiny / "p1", ckpt)
    _rewrite(ckpt, change)
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(ckpt)


def test_a_model_with_non_finite_weights_is_not_written(tiny, tmp_path):
    """save_checkpoint refuses NaN weights (a diverged state resumed, a fine-tuning on NaN data) with one
    line, before writing anything; the finite model is written as before."""
    import torch

    from wpcanode.learning.checkpoint import save_checkpoint

    model, meta = load_checkpoint(tiny / "p1")
    with torch.no_grad():
        next(model.state_net.parameters()).view(-1)[:3] = math.nan
    out = tmp_path / "nan"
    with pytest.raises(CheckpointError, match=r"not written: state_net\.0\.weight holds 3 NaN or inf values") as err:
        save_checkpoint(out, model, 1, "quadrotor")
    assert "\n" not in str(err.value) and not out.exists()
    model, _ = load_checkpoint(tiny / "p1")
    save_checkpoint(out, model, 1, "quadrotor")
    load_checkpoint(out)


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("dt_s", 0, "dt_s = 0; expected a positive, finite control step"),
        ("dt_s", "0.02", "dt_s = '0.02'; expected a positive"),
        ("action_low", [0.0, "x", 0.0, 0.0], "action_low = .*expected a list of 4 finite numbers"),
        ("action_high", [1e400, 1.0, 1.0, 1.0], "action_high = .*expected a list of 4 finite numbers"),
    ],
)
def test_a_checkpoint_with_a_bad_manifest_is_refused(tiny, tmp_path, key, value, message):
    ckpt = tmp_path / "bad"
    shutil.copytree(tiny / "p1", ckpt)
    meta = json.loads((ckpt / META).read_text())
    meta[key] = value
    (ckpt / META).write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=message):
        load_checkpoint(ckpt)


def test_a_model_that_blows_up_in_the_rollouts_fails_every_episode(tiny, tmp_path):
    """Finite weights scaled by 1e30 pass the load checks but overflow in the rollouts: the planner
    flags every environment at every step (it holds its last action), and the eval JSON says so."""
    from wpcanode.evaluate import evaluate
    from wpcanode.robots.quadrotor.scene import load_scene

    ckpt = tmp_path / "huge"
    shutil.copytree(tiny / "p1", ckpt)
    last = sorted(k for k in load_file(str(tiny / "p1" / WEIGHTS)) if k.startswith("state_net") and "weight" in k)[-1]
    _rewrite(ckpt, lambda t: t[last].mul_(1e30))
    small = ["mppi.num_samples=16", "mppi.horizon=5", "task.duration=0.3", "task.final_window=0.1"]
    scene = load_scene(overrides=small)
    result, _ = evaluate(scene, "goal", "none", "mppi", device="cpu", model=str(ckpt))
    steps = round(0.3 / scene.dt)
    assert result["planner_flagged_episodes"] == result["episodes"] == result["failed_episodes"] == 8
    assert result["planner_flagged_steps_episode"] == [steps] * 8
    good, _ = evaluate(scene, "goal", "none", "mppi", device="cpu", model=str(tiny / "p1"))
    assert good["planner_flagged_episodes"] == 0 and good["planner_flagged_steps_episode"] == [0] * 8


def test_metrics_lines_are_always_json(tmp_path):
    log = jsonl_logger(tmp_path / "m.jsonl")
    log({"epoch": 0, "train_loss": math.nan, "val_loss": math.inf, "lr": 1e-3})
    log.close()
    assert json.loads((tmp_path / "m.jsonl").read_text()) == {
        "epoch": 0, "train_loss": None, "val_loss": None, "lr": 1e-3
    }  # fmt: skip


@pytest.mark.parametrize(
    "overrides, phase, message",
    [
        (["phase1.weight_decay=-0.1"], 1, "weight_decay = -0.1: expected a number >= 0"),
        (["phase1.val_fraction=0"], 1, "val_fraction = 0: expected a number in (0, 1)"),
        (["phase1.val_fraction=1.0"], 1, "val_fraction = 1.0: expected a number in (0, 1)"),
        (
            ["model.hidden=[8, 8]"],
            2,
            "--set model.hidden=[8, 8]: Phase 2 keeps the State Net and encoder of its --init",
        ),
    ],
)
def test_training_settings_are_checked_before_the_work(tiny, tmp_path, overrides, phase, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        run_training(phase, str(tiny / "d"), str(tmp_path / "o"), "quadrotor-small", [*TINY, *overrides],
                     init=str(tiny / "p1"), echo=lambda *_: None)  # fmt: skip
    assert list(tmp_path.iterdir()) == []


def test_no_writer_writes_a_non_finite_value(tiny, tmp_path):
    """Every writer of weights or data refuses a NaN before writing anything (issue 39): a checkpoint
    (save_checkpoint, the one writer of models: train, resume, online fine-tuning, baselines), a
    policy (export_policy: train-policy), a replay buffer (eval --online-save) and a dataset shard
    (collect: check_plausible before each shard). Each finite twin is written and read back."""
    import numpy as np
    import torch
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    from wpcanode.learning.checkpoint import save_checkpoint
    from wpcanode.learning.dataset import DatasetError, check_plausible, load_dataset
    from wpcanode.learning.online import ReplayBuffer
    from wpcanode.rl.policy import export_policy
    from wpcanode.robot import get_robot

    def poisoned(tensor: torch.Tensor) -> None:
        with torch.no_grad():
            tensor.view(-1)[0] = math.nan

    model, _ = load_checkpoint(tiny / "p1")
    poisoned(next(model.parameters()))
    with pytest.raises(CheckpointError, match="not written: .* holds 1 NaN"):
        save_checkpoint(tmp_path / "model", model, 1, "quadrotor")
    assert not (tmp_path / "model").exists()

    obs = TensorDict({"policy": torch.zeros(1, 5)}, batch_size=[1])
    actor = MLPModel(obs, {"actor": ["policy"]}, "actor", 2, hidden_dims=[8], obs_normalization=True)
    for name, finite in (("nan", False), ("ok", True)):
        (tmp_path / name).mkdir()
        if not finite:
            poisoned(actor.mlp[0].weight)
            with pytest.raises(CheckpointError, match="not written: mlp.0.weight holds 1 NaN"):
                export_policy(actor, tmp_path / name, {})
            assert not list((tmp_path / name).iterdir())
            torch.nn.init.zeros_(actor.mlp[0].weight)
        else:
            export_policy(actor, tmp_path / name, {})
            assert (tmp_path / name / "policy.safetensors").exists()

    buf = ReplayBuffer(8, nx=2, nu=1, nz=1)
    buf.add(torch.ones(3, 2), torch.ones(3, 1), torch.ones(3, 1), torch.ones(3, 2))
    buf.data[1, 0] = math.nan  # past add's check: the buffer's own memory
    with pytest.raises(CheckpointError, match="not written: rows holds 1 NaN"):
        buf.save(tmp_path / "replay.safetensors")
    assert not (tmp_path / "replay.safetensors").exists()
    buf.data[1, 0] = 1.0
    buf.save(tmp_path / "replay.safetensors")

    data = load_dataset(tiny / "d")
    arrays = {"x": data.x.copy(), "x_next": data.x_next, "u": data.u, "e": data.e}
    robot = get_robot("quadrotor")
    ranges = robot.data.plausible_ranges(robot.load_scene())
    check_plausible(arrays, robot.layout, ranges, "shard")
    arrays["x"][4, 3] = np.nan
    with pytest.raises(DatasetError, match=r"shard: x\[4\] is not finite"):
        check_plausible(arrays, robot.layout, ranges, "shard")
