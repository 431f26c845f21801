"""The time-conditioned NODE (model.strides): its windows against a plain loop over the trajectories, its step input,
and training on real quadrotor data: at a step of four control steps it predicts better than the fixed-dt NODE
integrated over the same step (the paper's mismatch), and as well as the fixed-dt one at the control step."""

import pytest
import torch

from wpcanode.learning.dataset import load_dataset
from wpcanode.learning.models import ContextDynamics, ModelConfig
from wpcanode.learning.training import (
    PhaseConfig,
    Trajectories,
    draw_windows,
    fitted_model,
    split_by_trajectory,
    strided_windows,
    train_phase1,
    trajectories_from,
)
from wpcanode.robot import get_robot

ROBOT = get_robot("quadrotor")
QUAD = ROBOT.layout.select(ROBOT.model_blocks)
SMALL = ModelConfig(hidden=(48, 48), latent_dim=3, encoder_hidden=(16,), history=24, adaptive_channels=8,
                    adaptive_hidden=(16,))  # fmt: skip


def test_strided_windows_are_the_trajectories_at_the_stride():
    """Each step's mean action, its context at the step's start, the state at its end, and the mask past the end,
    against a loop over the raw arrays."""
    g = torch.Generator().manual_seed(0)
    traj = Trajectories(torch.randn(3, 13, 2, generator=g), torch.randn(3, 12, 2, generator=g),
                        torch.randn(3, 12, 1, generator=g))  # fmt: skip
    t, s, m = torch.tensor([0, 2, 1, 1]), torch.tensor([0, 3, 5, 0]), torch.tensor([1, 2, 4, 8])
    horizon = 3
    x0, u, e, target, valid = strided_windows(traj, horizon, t, s, m)
    for b in range(4):
        assert torch.equal(x0[b], traj.X[t[b], s[b]])
        for j in range(horizon):
            a, stop = int(s[b] + m[b] * j), int(s[b] + m[b] * (j + 1))
            assert bool(valid[b, j]) == (stop <= 12)
            if stop <= 12:
                torch.testing.assert_close(u[b, j].float(), traj.U[t[b], a:stop].mean(0))
                assert torch.equal(e[b, j], traj.E[t[b], a]) and torch.equal(target[b, j], traj.X[t[b], stop])
    assert valid.tolist() == [[True] * 3, [True] * 3, [True, False, False], [True, False, False]]
    # the draw: every stride of the set, each window's steps inside the trajectory where they fit
    t, s, m = draw_windows(traj, 2, 4000, torch.Generator().manual_seed(1), strides=(1, 2, 4, 8))
    assert set(m.tolist()) == {1, 2, 4, 8}
    assert bool((s + m * 2 <= 12)[m <= 4].all()) and bool((s == 0)[m == 8].all())


def test_step_input_is_log2_of_the_stride():
    model = ContextDynamics(ModelConfig(hidden=(8,), latent_dim=2, strides=(1, 2, 4, 8)), QUAD, 0.02)
    x = torch.zeros(3, 10)
    assert model.state_net[0].in_features == 7 + 4 + 2 + 1  # [v, q] + u + z + tau
    torch.testing.assert_close(model.step_input(4, x), torch.full((3, 1), 2.0))
    torch.testing.assert_close(
        model.step_input(torch.tensor([[1.0], [2.0], [8.0]]), x), torch.tensor([[0.0], [1.0], [3.0]])
    )
    assert ContextDynamics(ModelConfig(hidden=(8,)), QUAD, 0.02).step_input(4, x) is None
    for bad, match in (
        (dict(strides=(1, 2), kind="mlp"), "a time-conditioned model is a two-phase node"),
        (dict(strides=(1, 2), context="cadm"), "a time-conditioned model is a two-phase node"),
        (dict(strides=(2, 2)), "expected distinct control-step counts"),
    ):
        with pytest.raises(ValueError, match=match):
            ModelConfig(**bad)


@torch.no_grad()
def position_error(model, val, stride: int, control_steps: int = 40) -> float:
    """The mean position error (m) after ``control_steps`` predicted in steps of ``stride`` from every validation
    trajectory's start, the actions averaged over each step."""
    n = len(val)
    t, s, m = torch.arange(n), torch.zeros(n, dtype=torch.long), torch.full((n,), stride)
    x0, u, e, target, _ = strided_windows(val, control_steps // stride, t, s, m)
    pred = model.rollout(x0, u.float(), model.encode(e), float(stride))
    return float((pred[:, -1, :3] - target[:, -1, :3]).norm(dim=1).mean())


def test_the_time_conditioned_node_predicts_the_longer_step(data_dir):
    """The same data ([p, v, q, w] of random actions), architecture and batches: the fixed-dt NODE integrated over
    8 dt drifts off (the paper's limitation), the NODE trained on strides 1, 2, 4, 8 does not, and it is not worse at
    the control step. (CPU, ~7 s; measured 0.217 / 0.354 m fixed at 1 / 8 dt, 0.221 / 0.240 conditioned.)"""
    blocks = ("position", "velocity", "quaternion", "body_rate")
    layout = ROBOT.layout.select(blocks)
    d = load_dataset(data_dir)
    train, val = split_by_trajectory(trajectories_from(d, layout.columns_in(ROBOT.layout)), 0.2, 0)
    cfg = PhaseConfig(epochs=8, batch_size=256, lr=3e-3, lr_min=1e-4, batches_per_epoch=200, patience=20,
                      curriculum=((0, 1), (3, 3)))  # fmt: skip
    errors = {}
    for name, strides in (("fixed", (1,)), ("conditioned", (1, 2, 4, 8))):
        torch.manual_seed(0)
        model = fitted_model(
            ModelConfig(**{**SMALL.__dict__, "blocks": blocks, "strides": strides}), layout, d.dt, train
        )
        train_phase1(model, train, val, cfg, log=lambda r: None)
        errors[name] = {k: position_error(model.eval(), val, k) for k in (1, 8)}
    fixed, cond = errors["fixed"], errors["conditioned"]
    assert fixed[8] > 1.3 * fixed[1], errors  # integrated over 8 dt, the fixed-dt NODE drifts
    assert cond[8] < 0.8 * fixed[8], errors  # told the step, the NODE predicts it
    assert cond[1] < 1.25 * fixed[1], errors  # and the control step is not given up for it


def test_a_time_conditioned_copy_starts_as_the_fixed_dt_model(data_dir, tmp_path):
    """time_conditioned(fixed, strides) steps exactly as the fixed-dt model integrated over every stride (the step
    input's weights start at zero); Phase 1 --init fine-tunes it from a checkpoint, and refuses what it cannot."""
    from wpcanode.core.config import ConfigError
    from wpcanode.learning.checkpoint import load_checkpoint
    from wpcanode.learning.train_job import run_training, time_conditioned

    torch.manual_seed(0)
    fixed = ContextDynamics(SMALL, QUAD, 0.02)
    copy = time_conditioned(fixed, (1, 2, 4))
    g = torch.Generator().manual_seed(1)
    x, u, z = torch.randn(9, 10, generator=g), torch.randn(9, 4, generator=g), torch.randn(9, 3, generator=g)
    x[:, 6:] /= x[:, 6:].norm(dim=1, keepdim=True)
    with torch.no_grad():
        for stride in (1.0, 2.0, 4.0, 3.0):
            torch.testing.assert_close(copy.step(x, u, z, stride=stride), fixed.step(x, u, z, stride=stride))
    tiny = ["model.hidden=[16]", "model.latent_dim=2", "model.encoder_hidden=[8]", "phase1.epochs=2",
            "phase1.batches_per_epoch=3", "phase1.batch_size=64", "phase1.curriculum=[[0,2]]"]  # fmt: skip
    say = lambda *_: None  # noqa: E731
    run_training(1, str(data_dir), str(tmp_path / "fixed"), "quadrotor-small", tiny, echo=say)
    run_training(1, str(data_dir), str(tmp_path / "tc"), "quadrotor-small", [*tiny, "model.strides=[1,4]"],
                 init=str(tmp_path / "fixed"), echo=say)  # fmt: skip
    model, meta = load_checkpoint(tmp_path / "tc", robot=ROBOT)
    assert model.config.strides == (1, 4) and meta["init"] == str(tmp_path / "fixed")
    with pytest.raises(ConfigError, match=r"--phase 1 --init .*expected a fixed-dt Phase 1 checkpoint"):
        run_training(1, str(data_dir), str(tmp_path / "again"), "quadrotor-small", [*tiny, "model.strides=[1,2]"],
                     init=str(tmp_path / "tc"), echo=say)  # fmt: skip
    with pytest.raises(ConfigError, match=r"--phase 1 --init .*model.strides other than \[1\]"):
        run_training(1, str(data_dir), str(tmp_path / "again"), "quadrotor-small", tiny, init=str(tmp_path / "fixed"),
                     echo=say)  # fmt: skip
