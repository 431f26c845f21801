"""tools/lab/phase2_startup.py: the fitted context recovers the wind that made a history through the learned
model (the model's own prediction as the data, so the true e is known), and bad step lists are one-line errors."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import torch

from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.robot import scenes_dir

TOOL = Path(__file__).resolve().parents[3] / "tools" / "lab" / "phase2_startup.py"
spec = importlib.util.spec_from_file_location("phase2_startup", TOOL)
ps = importlib.util.module_from_spec(spec)
spec.loader.exec_module(ps)


def test_fit_context_recovers_the_wind_behind_a_history():
    model, _ = load_checkpoint(scenes_dir("quadrotor") / "models" / "phase2")
    model.requires_grad_(False)
    gen = torch.Generator().manual_seed(0)
    d = torch.tensor([1.0, 0.0, 0.0])  # the scene's training wind direction
    a_true = torch.tensor([1.6, -0.7, 0.4])  # N: one beyond the training range [-1, 1]
    n, m = 15, model.config.history
    x = model.x_mean + 0.3 * model.x_std * torch.randn(3, model.nx, generator=gen)
    q0, q1 = model.layout.block("quaternion")
    x[:, q0:q1] = torch.tensor([0.0, 0.0, 0.0, 1.0])  # level attitude
    u = model.u_mean + 0.3 * model.u_std * torch.randn(3, m, model.nu, generator=gen)
    rows, z = [], model.encode(a_true[:, None] * d)
    for k in range(m):  # the history the model itself predicts in the known wind
        rows.append(torch.cat([x, u[:, k]], dim=-1))
        x = model.step(x, u[:, k], z)
    history = torch.stack(rows, dim=1)
    a = torch.zeros(3)
    for _ in range(3):
        a = ps.fit_context(model, a, history, x, n, d)
    assert torch.allclose(a, a_true, atol=0.02), a


def test_bad_step_counts_are_one_line_errors():
    cases = [(["--delay", "ten"], "--delay 'ten'"), (["--privileged-steps=-1"], "--privileged-steps '-1'"),
             (["--fit-context", "-2"], "--fit-context -2")]  # fmt: skip
    for flags, expected in cases:
        run = subprocess.run([sys.executable, str(TOOL), "--model", "m", "--json", "o.json", *flags],
                             capture_output=True, text=True, timeout=120)  # fmt: skip
        assert run.returncode != 0 and run.stderr.strip().splitlines()[-1].startswith(expected), run.stderr
