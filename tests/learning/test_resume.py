"""Resumable training (issue 17): after every epoch the run's whole state is saved beside its output;
a run killed with SIGKILL continues with --resume (or by itself in a worker torchrun restarted) and
ends with the same losses and weights as the uninterrupted run; a leftover state is never silently
ignored or reused for another run."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from wpcanode.cli import main
from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.learning.dataset import collect
from wpcanode.learning.train_job import run_training

OVER = ["phase1.epochs=4", "phase1.batches_per_epoch=40", "phase1.batch_size=256", "phase1.curriculum=[[0, 1], [2, 3]]",
        "phase1.patience=10"]  # fmt: skip


@pytest.fixture(scope="module")
def data(tmp_path_factory, scene):
    root = tmp_path_factory.mktemp("resume")
    collect(scene, root / "d", worlds=32, trajectories=32, steps=20, device="cpu", progress=False)
    run_training(1, str(root / "d"), str(root / "ref"), "quadrotor-small", OVER, echo=lambda *_: None)
    return root


def losses(out) -> list[tuple[float, float]]:
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return [(r["epoch"], r["train_loss"], r["val_loss"]) for r in rows]


def train_cmd(data, out, *extra, over=OVER):
    sets = [a for o in over for a in ("--set", o)]
    return [sys.executable, "-m", "wpcanode.cli", "train", "--phase", "1", "--data", str(data / "d"), "--out", str(out),
            "--config", "quadrotor-small", "--device", "cpu", "--quiet", *sets, *extra]  # fmt: skip


def test_a_killed_run_resumes_to_the_uninterrupted_result(data, tmp_path, capsys):
    out = tmp_path / "p1"
    state = tmp_path / ".p1.resume" / "state.json"
    proc = subprocess.Popen(train_cmd(data, out), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if state.exists() and len(json.loads(state.read_text())["history"]) >= 2:
            os.kill(proc.pid, signal.SIGKILL)  # mid-run, two epochs saved
            break
        time.sleep(0.02)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL and not out.exists(), "the run was not caught mid-training"
    # the state is not ignored or reused silently
    assert main(train_cmd(data, out)[3:]) == 2
    assert "an interrupted run left its state" in capsys.readouterr().err
    other = [o.replace("batch_size=256", "batch_size=128") for o in OVER]
    assert main(train_cmd(data, out, "--resume", over=other)[3:]) == 2
    assert "the saved state is of another training run" in capsys.readouterr().err
    assert main([*train_cmd(data, out)[3:], "--resume"]) == 0
    assert losses(out) == losses(data / "ref")  # every epoch's losses, exactly
    resumed, _ = load_checkpoint(out)
    reference, _ = load_checkpoint(data / "ref")
    for (name, a), b in zip(resumed.state_dict().items(), reference.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p1"]  # the state and the dead stage are gone
