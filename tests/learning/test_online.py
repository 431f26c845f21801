"""Online fine-tuning machinery: replay buffer bounds, fine-tuning on new dynamics."""

import pytest
import torch

from wpcanode.learning.models import ContextDynamics, ModelConfig, state_error
from wpcanode.learning.online import OnlineFineTuner, ReplayBuffer
from wpcanode.robot import Layout


def test_replay_buffer_is_bounded_and_keeps_the_newest():
    buf = ReplayBuffer(10, nx=2, nu=1, nz=1)
    for k in range(4):  # 4 batches of 3 rows: 12 rows into 10 slots
        rows = torch.arange(3 * k, 3 * k + 3, dtype=torch.float32)[:, None]
        buf.add(rows.expand(3, 2), rows, rows, rows.expand(3, 2))
    assert len(buf) == 10 and buf.total == 12 and buf.next == 2
    kept = sorted(buf.data[:, 0].tolist())
    assert kept == list(range(2, 12))  # rows 0 and 1 were overwritten
    buf.add(
        torch.zeros(25, 2), torch.zeros(25, 1), torch.zeros(25, 1), torch.zeros(25, 2)
    )  # more than capacity at once
    assert len(buf) == 10 and buf.total == 37 and torch.all(buf.data == 0)
    x, u, z, x_next = buf.sample(64, torch.Generator().manual_seed(0))
    assert x.shape == (64, 2) and u.shape == (64, 1) and z.shape == (64, 1) and x_next.shape == (64, 2)
    with pytest.raises(ValueError, match="empty"):
        ReplayBuffer(4, 2, 1, 1).sample(1)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(0, 2, 1, 1)


def test_fine_tuning_reduces_the_error_on_new_dynamics():
    """A model of x' = -x fine-tuned on transitions of x' = -x + 3 (an unseen disturbance) learns it."""
    torch.manual_seed(0)
    layout = Layout(("a", "b"), ("u",), ("e",), (("velocity", 0, 2),))
    model = ContextDynamics(
        ModelConfig(
            hidden=(32,), latent_dim=1, encoder_hidden=(4,), history=24, adaptive_channels=4, adaptive_hidden=(4,)
        ),
        layout,
        0.1,
    )
    x = torch.randn(4096, 2)
    u = torch.zeros(4096, 1)
    model.fit_normalisation(x, u, torch.zeros(4096, 1), x + 0.1 * (-x + 3.0))
    buf = ReplayBuffer(2048, 2, 1, 1)
    buf.add(x[:2048], u[:2048], torch.zeros(2048, 1), x[:2048] + 0.1 * (-x[:2048] + 3.0))
    z = torch.zeros(2048, 1)
    with torch.no_grad():
        before = float(state_error(model, model.step(x[2048:], u[2048:], z), x[2048:] + 0.1 * (-x[2048:] + 3.0)).mean())
    tuner = OnlineFineTuner(model, offline=None, lr=3e-3, batch=256)
    for _ in range(300):
        tuner.update(buf)
    with torch.no_grad():
        after = float(state_error(model, model.step(x[2048:], u[2048:], z), x[2048:] + 0.1 * (-x[2048:] + 3.0)).mean())
    assert after < 0.05 * before


def test_a_saved_replay_buffer_continues_oldest_first(tmp_path):
    """save/load keeps the rows in the order they came (a wrapped ring included) and the count ever
    added; a smaller buffer keeps the newest rows; another width is refused with one line."""
    from wpcanode.learning.checkpoint import CheckpointError

    buf = ReplayBuffer(5, nx=1, nu=1, nz=1)
    rows = torch.arange(7, dtype=torch.float32)[:, None]  # 7 rows into 5 slots: the ring wrapped
    buf.add(rows, rows, rows, rows)
    buf.save(tmp_path / "r.safetensors")
    back = ReplayBuffer(5, 1, 1, 1)
    back.load(tmp_path / "r.safetensors")
    assert back.rows()[:, 0].tolist() == [2, 3, 4, 5, 6] == buf.rows()[:, 0].tolist() and back.total == 7
    small = ReplayBuffer(3, 1, 1, 1)
    small.load(tmp_path / "r.safetensors")
    assert small.rows()[:, 0].tolist() == [4, 5, 6]
    with pytest.raises(CheckpointError, match="expected 5"):
        ReplayBuffer(5, nx=2, nu=1, nz=0).load(tmp_path / "r.safetensors")


def test_non_finite_transitions_never_enter_or_load_into_the_buffer(tmp_path):
    """A world that blew up gives NaN transitions: they are counted and dropped, not replayed (one
    made every fine-tuning step NaN); a saved buffer holding one is refused with one line."""
    from safetensors.torch import save_file

    from wpcanode.learning.checkpoint import CheckpointError

    buf = ReplayBuffer(8, nx=1, nu=1, nz=1)
    x = torch.tensor([[0.0], [float("nan")], [2.0], [3.0]])
    u = torch.tensor([[0.0], [1.0], [float("inf")], [3.0]])
    buf.add(x, u, torch.zeros(4, 1), x.nan_to_num(0.0))
    assert len(buf) == 2 and buf.rejected == 2 and buf.total == 2
    assert buf.rows()[:, 0].tolist() == [0.0, 3.0] and bool(torch.isfinite(buf.rows()).all())
    rows = torch.zeros(3, 4)
    rows[1, 2] = float("nan")
    save_file({"rows": rows, "total": torch.tensor([3])}, str(tmp_path / "r.safetensors"))
    with pytest.raises(CheckpointError, match="1 transitions hold NaN or inf values; expected finite transitions"):
        ReplayBuffer(8, 1, 1, 1).load(tmp_path / "r.safetensors")
