"""The optimiser step captured in a CUDA graph (``phaseN.step``, issue 13's time-to-accuracy): on
CUDA, Phase 1 and Phase 2 trained with the graph step follow the eager run's losses and end at its
weights (same batches, same schedule); a run resumes across the two kinds; where no graph can run
(the CPU), asking for one is a one-line error and "auto" is eager."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from wpcanode.collect import collect
from wpcanode.core.config import ConfigError
from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.learning.train_job import run_training

P1 = ["phase1.epochs=3", "phase1.batches_per_epoch=10", "phase1.batch_size=256", "phase1.curriculum=[[0, 1], [1, 3]]",
      "phase1.patience=10"]  # fmt: skip
P2 = ["phase2.epochs=2", "phase2.batches_per_epoch=10", "phase2.batch_size=256", "phase2.patience=10"]


@pytest.fixture(scope="module")
def data(tmp_path_factory, scene):
    root = tmp_path_factory.mktemp("step")
    dev = "cuda:0" if torch.cuda.is_available() else "cpu"  # the GPU machine's Warp has no CPU compiler
    collect(scene, root / "d", worlds=32, trajectories=32, steps=60, device=dev, progress=False)
    return root


def losses(out) -> list[tuple[float, float]]:
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    return [(r["train_loss"], r["val_loss"]) for r in rows]


def train(data, out, device, phase, step, init=None, extra=()):
    over = (P1 if phase == 1 else P2) + [f"phase{phase}.step={step}", *extra]
    return run_training(phase, str(data / "d"), str(out), "quadrotor-small", over, init=init, device=device,
                        echo=lambda *_: None)  # fmt: skip


def weights(out, device):
    model, _ = load_checkpoint(str(out), device=device)
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def test_graph_step_trains_as_the_eager_step(data, tmp_path, device):
    if not device.startswith("cuda"):
        with pytest.raises(ConfigError, match="step = graph: needs a CUDA device and one process"):
            train(data, tmp_path / "g", device, 1, "graph")
        assert not (tmp_path / "g").exists()
        return
    for phase in (1, 2):
        init = str(tmp_path / "eager1") if phase == 2 else None
        for step in ("eager", "graph"):
            train(data, tmp_path / f"{step}{phase}", device, phase, step, init=init)
        e, g = losses(tmp_path / f"eager{phase}"), losses(tmp_path / f"graph{phase}")
        assert len(e) == len(g)
        assert torch.allclose(torch.tensor(g), torch.tensor(e), rtol=1e-3, atol=1e-6), (phase, e, g)
        we, wg = weights(tmp_path / f"eager{phase}", device), weights(tmp_path / f"graph{phase}", device)
        for k in we:
            assert torch.allclose(wg[k], we[k], rtol=1e-3, atol=1e-5), (phase, k)


def test_auto_step_is_eager_where_no_graph_runs(data, tmp_path, device):
    if device.startswith("cuda"):
        pytest.skip("on CUDA auto is the graph step (compared with eager above)")
    train(data, tmp_path / "auto", device, 1, "auto")
    train(data, tmp_path / "eager", device, 1, "eager")
    assert losses(tmp_path / "auto") == losses(tmp_path / "eager")


def test_a_run_resumes_across_step_kinds(data, tmp_path, device):
    """Killed after its first epoch with the eager step, resumed with the graph step: the losses of
    the uninterrupted eager run (the step's kind is not part of the run's identity)."""
    if not device.startswith("cuda"):
        pytest.skip("the graph step needs CUDA")
    ref, out = tmp_path / "ref", tmp_path / "resumed"
    train(data, ref, device, 1, "eager")
    cmd = [sys.executable, "-m", "wpcanode.cli", "train", "--phase", "1", "--data", str(data / "d"), "--out", str(out),
           "--config", "quadrotor-small", "--device", device, "--quiet",
           *[a for o in P1 + ["phase1.step=eager"] for a in ("--set", o)]]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    state = tmp_path / ".resumed.resume" / "state.json"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and proc.poll() is None:
        if state.exists() and len(json.loads(state.read_text())["history"]) >= 1:
            os.kill(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.01)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL and not out.exists(), "the run was not caught mid-training"
    run_training(1, str(data / "d"), str(out), "quadrotor-small", P1 + ["phase1.step=graph"], device=device,
                 echo=lambda *_: None, resume=True)  # fmt: skip
    assert torch.allclose(torch.tensor(losses(out)), torch.tensor(losses(ref)), rtol=1e-3, atol=1e-6)
