"""NODE models and training: integrator convergence orders, the quaternion invariants, the
curriculum schedule, Phase 2 leaving f and g bit-identical, checkpoint round trip and rejection."""

import copy
import json
import math
import os

import numpy as np
import pytest
import torch

from wpcanode.core.config import ConfigError
from wpcanode.learning.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from wpcanode.learning.dataset import load_dataset
from wpcanode.learning.integrators import INTEGRATORS, ORDER
from wpcanode.learning.models import ContextDynamics, ModelConfig, state_error
from wpcanode.learning.train_job import model_layout, run_training
from wpcanode.learning.training import PhaseConfig, split_by_trajectory, train_phase1, train_phase2, trajectories_from
from wpcanode.robot import get_robot

ROBOT = get_robot("quadrotor")
QUAD = ROBOT.layout.select(ROBOT.model_blocks)  # the paper's [p, v, q]
SMALL = ModelConfig(
    hidden=(32, 32), latent_dim=4, encoder_hidden=(16,), history=24, adaptive_channels=8, adaptive_hidden=(16,)
)


@pytest.mark.parametrize("name", list(INTEGRATORS))
def test_integrator_convergence_order(name):
    """x' = A x (a damped oscillator, exact solution by the matrix exponential): the global error at
    t = 1 falls by 2^order when the step halves."""
    a = torch.tensor([[0.0, 1.0], [-4.0, -0.3]], dtype=torch.float64)
    x0 = torch.tensor([1.0, 0.0], dtype=torch.float64)
    exact = torch.linalg.matrix_exp(a) @ x0
    errors = []
    for n in (20, 40, 80):
        x = x0.clone()
        for _ in range(n):
            x = INTEGRATORS[name](lambda s: a @ s, x, 1.0 / n)
        errors.append(float((x - exact).norm()))
    rates = [math.log2(errors[i] / errors[i + 1]) for i in range(2)]
    assert all(abs(r - ORDER[name]) < 0.2 for r in rates), (name, rates)


def test_step_keeps_the_quaternion_unit_and_the_loss_respects_its_sign():
    model = ContextDynamics(SMALL, QUAD, 0.02)
    x = torch.randn(64, 10)
    x[:, 6:] = x[:, 6:] / x[:, 6:].norm(dim=1, keepdim=True)
    x1 = model.step(x, torch.randn(64, 4), torch.randn(64, 4))
    np.testing.assert_allclose(x1[:, 6:].norm(dim=1).detach().numpy(), 1.0, atol=1e-6)
    flipped = x1.clone()
    flipped[:, 6:] = -flipped[:, 6:]
    assert torch.allclose(state_error(model, x1, flipped), torch.zeros(64), atol=1e-6)


@pytest.mark.parametrize("activation", ["tanh", "silu", "relu", "elu"])
def test_inference_network_is_the_network(activation):
    """InferenceNetwork (addmm and in-place activations, tanh as 2 sigmoid(2x) - 1) against the model's
    own network and step, and after a change of the weights in place (an optimiser's step)."""
    torch.manual_seed(1)
    model = ContextDynamics(ModelConfig(hidden=(32, 32, 32), latent_dim=4, activation=activation), QUAD, 0.02)
    fast = model.inference_network()
    x, u, z = torch.randn(200, 10) * 2, torch.randn(200, 4) * 3, torch.randn(200, 4)
    with torch.inference_mode():
        for _ in range(2):
            want = model.network(x, u, z)
            assert (want - model.out_mean).abs().max() > 1e-3
            torch.testing.assert_close(fast(x, u, z), want, rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(model.step(x, u, z, fast), model.step(x, u, z), rtol=1e-5, atol=1e-6)
            for p in model.state_net.parameters():
                p.mul_(1.5)


def test_curriculum_schedule():
    cfg = PhaseConfig(curriculum=((0, 1), (3, 5), (6, 10), (10, 25)))
    assert [cfg.horizon(e) for e in range(12)] == [1, 1, 1, 5, 5, 5, 10, 10, 10, 10, 25, 25]
    assert cfg.final_horizon == 25
    assert cfg.lr_at(0, 0) == pytest.approx(cfg.lr) and cfg.lr_at(cfg.epochs, 0) == pytest.approx(cfg.lr_min)
    for bad in (((1, 1),), ((0, 1), (0, 5)), ((0, 5), (3, 1)), ((0, 0),)):
        with pytest.raises(ValueError, match="curriculum"):
            PhaseConfig(curriculum=bad)


def fitted_model(data_dir, kind="node", integrator="euler"):
    d = load_dataset(data_dir)
    traj = trajectories_from(d, QUAD.columns_in(ROBOT.layout))
    train, val = split_by_trajectory(traj, 0.2, 0)
    torch.manual_seed(0)
    from dataclasses import replace

    model = ContextDynamics(replace(SMALL, kind=kind, integrator=integrator), QUAD, d.dt)
    s = train.steps
    model.fit_normalisation(
        train.X[:, :s].reshape(-1, 10), train.U.reshape(-1, 4), train.E.reshape(-1, 3), train.X[:, 1:].reshape(-1, 10)
    )
    return model, train, val


def test_model_blocks_select_the_state(data_dir):
    """model.blocks picks blocks of the robot's observed state: the default is the paper's [p, v, q];
    with the body rates the state is [p, v, q, w]."""
    d = load_dataset(data_dir)
    assert model_layout(ROBOT, ModelConfig()) == QUAD and QUAD.state == ROBOT.layout.state[:10]
    config = ModelConfig(
        hidden=(16,), latent_dim=2, history=24, blocks=("position", "velocity", "quaternion", "body_rate")
    )
    layout = model_layout(ROBOT, config)
    traj = trajectories_from(d, layout.columns_in(ROBOT.layout))
    assert (
        traj.X.shape == (256, 51, 13)
        and layout.state[10:] == ("rate_x", "rate_y", "rate_z")
        and layout.block("quaternion") == (6, 10)
    )
    np.testing.assert_array_equal(traj.X[:, :-1].reshape(-1, 13).numpy(), d.x)
    model = ContextDynamics(config, layout, d.dt)
    assert model.step(traj.X[:4, 0], traj.U[:4, 0], torch.zeros(4, 2)).shape == (4, 13)
    with pytest.raises(ConfigError, match="model.blocks .* 'heading' is not a block of this robot's state"):
        model_layout(ROBOT, ModelConfig(blocks=("position", "heading")))


def test_trajectories_and_split_by_trajectory(data_dir):
    traj = trajectories_from(load_dataset(data_dir), QUAD.columns_in(ROBOT.layout))
    assert traj.X.shape == (256, 51, 10) and traj.U.shape == (256, 50, 4)
    train, val = split_by_trajectory(traj, 0.25, 3)
    assert len(train) == 192 and len(val) == 64
    rows = {tuple(r) for r in train.X[:, 0].numpy().round(6)}
    assert not rows & {tuple(r) for r in val.X[:, 0].numpy().round(6)}


@pytest.mark.parametrize("kind", ["node", "mlp"])
def test_phase1_learns_and_phase2_leaves_f_and_g_bit_identical(data_dir, kind):
    model, train, val = fitted_model(data_dir, kind)
    with torch.no_grad():
        z = model.encode(val.E[:, :1])
        untrained = float(state_error(model, model.rollout(val.X[:, 0], val.U[:, :1], z), val.X[:, 1:2]).mean())
    cfg1 = PhaseConfig(
        epochs=6, batch_size=256, lr=3e-3, lr_min=1e-4, batches_per_epoch=25, patience=10, curriculum=((0, 1), (3, 4))
    )
    r1 = train_phase1(model, train, val, cfg1, log=lambda r: None)
    h = r1["history"]
    assert h[2]["val_loss"] < 0.85 * untrained  # it learns (see docs/models.md on the floor)
    assert h[3]["horizon"] == 4 and h[3]["val_loss"] > h[2]["val_loss"]  # the longer horizon is harder
    frozen = {k: v.clone() for k, v in model.state_dict().items() if k.startswith(("state_net", "encoder"))}
    adaptive_before = {k: v.clone() for k, v in model.state_dict().items() if k.startswith("adaptive")}
    cfg2 = PhaseConfig(epochs=3, batch_size=256, lr=3e-3, lr_min=1e-4, batches_per_epoch=20, curriculum=((0, 1),))
    r2 = train_phase2(model, train, val, cfg2, log=lambda r: None)
    after = model.state_dict()
    assert all(torch.equal(after[k], v) for k, v in frozen.items())
    assert any(not torch.equal(after[k], v) for k, v in adaptive_before.items())
    assert r2["history"][-1]["val_loss"] < r2["history"][0]["train_loss"]


def test_checkpoint_round_trip_and_rejection(data_dir, tmp_path):
    model, _, _ = fitted_model(data_dir, integrator="rk4")
    save_checkpoint(tmp_path / "ck", model, phase=1, robot="quadrotor")
    umask = os.umask(0)
    os.umask(umask)
    for f in (tmp_path / "ck").iterdir():  # the files users keep get the usual permissions, not mkstemp's 0600
        assert f.stat().st_mode & 0o777 == 0o666 & ~umask, f
    loaded, meta = load_checkpoint(tmp_path / "ck", robot=ROBOT, dt=0.02)
    assert (
        meta["integrator"] == "rk4"
        and loaded.config == model.config
        and meta["robot"] == "quadrotor"
        and loaded.layout == QUAD
    )
    x = torch.randn(8, 10)
    u, z = torch.randn(8, 4), torch.randn(8, 4)
    assert torch.equal(loaded.step(x, u, z), model.step(x, u, z))
    # another robot's checkpoint, a state that is not part of the robot's, another control step
    with pytest.raises(ConfigError, match="--robot 'submarine': unknown robot"):  # not written for a robot unknown
        save_checkpoint(tmp_path / "other", model, phase=1, robot="submarine")
    save_checkpoint(tmp_path / "other", model, phase=1, robot="quadrotor")
    meta = json.loads((tmp_path / "other" / "model.json").read_text())
    (tmp_path / "other" / "model.json").write_text(json.dumps({**meta, "robot": "submarine"}))
    with pytest.raises(CheckpointError, match="a model of the 'submarine' robot; expected one of 'quadrotor'"):
        load_checkpoint(tmp_path / "other", robot=ROBOT)
    meta["layout"]["state"][0] = "depth"
    (tmp_path / "other" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"layout state \['depth'.*; expected the quadrotor robot's \['px'"):
        load_checkpoint(tmp_path / "other", robot=ROBOT)
    # metadata checked as a schema: the robot's names in the robot's order, the phase, one bound per action
    good = json.loads((tmp_path / "ck" / "model.json").read_text())
    for change, message in [
        (lambda m: m["layout"]["state"].reverse(), r"layout state \['qw', .*; expected the quadrotor robot's \['px'"),
        (lambda m: m.pop("phase"), "phase = None; expected 1 or 2"),
        (lambda m: m.update(phase=3), "phase = 3; expected 1 or 2"),
        (lambda m: m.update(phase="1"), "phase = '1'; expected 1 or 2"),
        (lambda m: m.update(action_low=[0.0]), r"action_low = \[0.0\]; expected a list of 4 finite numbers"),
    ]:
        meta = copy.deepcopy(good)
        change(meta)
        (tmp_path / "other" / "model.json").write_text(json.dumps(meta))
        with pytest.raises(CheckpointError, match=message):
            load_checkpoint(tmp_path / "other", robot=ROBOT)
    # the same checks before anything is written (check_meta): a phase, an action range, a robot
    for kwargs, message in [
        ({"phase": 3}, "not written: phase = 3; expected 1 or 2"),
        ({"extra": {"action_low": [0.0, 1.0]}}, r"not written: action_low = \[0.0, 1.0\]; expected a list of 4"),
        ({"extra": {"action_high": [1.0, float("nan"), 1.0, 1.0]}}, "not written: action_high = .*; expected a list"),
        ({"robot": "push"}, "not written: model.blocks .*'velocity' is not a block of this robot's state"),
    ]:
        with pytest.raises(CheckpointError, match=message):
            save_checkpoint(tmp_path / "bad", model, **{"phase": 1, "robot": "quadrotor", **kwargs})
        assert not (tmp_path / "bad").exists()
    with pytest.raises(CheckpointError, match="dt_s = 0.02; expected 0.01"):
        load_checkpoint(tmp_path / "ck", dt=0.01)
    # corrupt weights
    w = tmp_path / "ck" / "model.safetensors"
    raw = bytearray(w.read_bytes())
    raw[-3] ^= 0xFF
    w.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="sha256 differs"):
        load_checkpoint(tmp_path / "ck")
    # an architecture that does not fit the weights
    save_checkpoint(tmp_path / "ck2", model, phase=1, robot="quadrotor")
    meta = json.loads((tmp_path / "ck2" / "model.json").read_text())
    meta["architecture"]["hidden"] = [16, 16]
    (tmp_path / "ck2" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="weights do not fit the architecture"):
        load_checkpoint(tmp_path / "ck2")
    # widths edited to sizes no memory holds: refused from the file's tensor shapes, nothing built (was an OOM kill)
    meta["architecture"]["hidden"] = [2**30, 2**30]
    (tmp_path / "ck2" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match=r"weights do not fit the architecture in model.json \(tensor .*expected"):
        load_checkpoint(tmp_path / "ck2")
    meta["architecture"]["depth"] = 3
    (tmp_path / "ck2" / "model.json").write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="depth: unknown key"):
        load_checkpoint(tmp_path / "ck2")


def test_train_cli_phases_and_bad_input(data_dir, tmp_path):
    over = [
        "phase1.epochs=3",
        "phase1.batches_per_epoch=10",
        "phase1.curriculum=[[0, 1], [2, 3]]",
        "phase2.epochs=2",
        "phase2.batches_per_epoch=10",
    ]
    s1 = run_training(1, str(data_dir), str(tmp_path / "p1"), "quadrotor-small", over, echo=lambda *_: None)
    assert set(s1["open_loop_errors"]) == {"privileged", "fixed"} and s1["epochs_run"] == 3
    names = {p.name for p in (tmp_path / "p1").iterdir()}
    assert {"model.safetensors", "model.json", "metrics.jsonl", "summary.json", "losses.png"} <= names
    assert len((tmp_path / "p1" / "metrics.jsonl").read_text().splitlines()) == 3
    # TensorBoard's own reader sees every epoch's losses, per curriculum stage too, and the throughput
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    rows = [json.loads(line) for line in (tmp_path / "p1" / "metrics.jsonl").read_text().splitlines()]
    board = EventAccumulator(str(tmp_path / "p1" / "tensorboard"))
    board.Reload()
    for tag in ("train_loss", "val_loss", "lr", "horizon"):
        events = board.Scalars(f"phase1/{tag}")
        assert [e.step for e in events] == [r["epoch"] for r in rows]
        assert [e.value for e in events] == pytest.approx([r[tag] for r in rows], rel=1e-6)
    assert [e.step for e in board.Scalars("phase1/val_loss_h3")] == [r["epoch"] for r in rows if r["horizon"] == 3]
    speeds = board.Scalars("phase1/samples_per_s")
    assert [e.value for e in speeds] == pytest.approx([10 * 512 / r["epoch_time_s"] for r in rows], rel=1e-5)
    s2 = run_training(
        2, str(data_dir), str(tmp_path / "p2"), "quadrotor-small", over, init=str(tmp_path / "p1"), echo=lambda *_: None
    )
    assert "adaptive" in s2["open_loop_errors"]
    # h's architecture is Phase 2's to choose: a position-blind module over another history length
    blind = ["model.adaptive_position=false", "model.history=30"]
    run_training(
        2, str(data_dir), str(tmp_path / "p2b"), "quadrotor-small", over + blind, init=str(tmp_path / "p1"),
        echo=lambda *_: None,
    )  # fmt: skip
    p1, _ = load_checkpoint(tmp_path / "p1")
    seeing, _ = load_checkpoint(tmp_path / "p2")
    model, _ = load_checkpoint(tmp_path / "p2b")
    assert not model.config.adaptive_position and model.config.history == 30 and seeing.config.history != 30
    kept = {k: v for k, v in p1.state_dict().items() if not k.startswith("adaptive.")}
    assert all(torch.equal(model.state_dict()[k], v) for k, v in kept.items())  # f, g and the normalisers
    hist, x = torch.randn(6, 30, 14), torch.randn(6, 10)
    moved = hist.clone()
    moved[..., :3] += 5.0  # the same motion elsewhere
    assert torch.equal(model.adapt(hist, x), model.adapt(moved, x))
    hist = hist[:, : seeing.config.history]
    assert not torch.allclose(seeing.adapt(hist, x), seeing.adapt(moved[:, : seeing.config.history], x))
    with pytest.raises(ConfigError, match="expected --init"):
        run_training(2, str(data_dir), str(tmp_path / "p3"), "quadrotor-small", over)
    with pytest.raises(ConfigError, match="model.history = 100000: longer than the data's .*-step trajectories"):
        run_training(
            2, str(data_dir), str(tmp_path / "p4"), "quadrotor-small", [*over, "model.history=100000"],
            init=str(tmp_path / "p1"), echo=lambda *_: None,
        )  # fmt: skip
    assert not (tmp_path / "p4").exists()
    with pytest.raises(ConfigError, match="a phase 2 two-phase checkpoint; expected a Phase 1 two-phase checkpoint"):
        run_training(2, str(data_dir), str(tmp_path / "p3"), "quadrotor-small", over, init=str(tmp_path / "p2"))
    with pytest.raises(ConfigError, match="phase1.epoch: unknown key"):
        run_training(1, str(data_dir), str(tmp_path / "p3"), "quadrotor-small", ["phase1.epoch=3"])
    with pytest.raises(FileExistsError):
        run_training(1, str(data_dir), str(tmp_path / "p1"), "quadrotor-small", over)
    assert not (tmp_path / "p3").exists()
