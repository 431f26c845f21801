"""Resumable training and collection (issue 17): after every epoch (train) or shard (collect) the
run's state is saved beside its output; a run killed with SIGKILL continues with --resume (or by
itself in a worker torchrun restarted) and ends with the same losses and weights, or the same shard
bytes, as the uninterrupted run; a leftover state is never silently ignored or reused for another run."""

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
from wpcanode.collect import collect
from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.learning.dataset import read_manifest
from wpcanode.learning.train_job import run_training

OVER = ["phase1.epochs=4", "phase1.batches_per_epoch=12", "phase1.batch_size=256", "phase1.curriculum=[[0, 1], [2, 3]]",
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


def test_a_rank_killed_mid_training_restarts_from_the_last_epoch(data, tmp_path):
    """torchrun --max-restarts 1 with two data-parallel processes: rank 0 (the writer) killed with
    SIGKILL after two epochs; the restarted workers resume by themselves and end where an
    uninterrupted two-process run ends (the same DDP reduction order: equal to float rounding)."""

    def job(out, restarts):
        cmd = train_cmd(data, out)
        return subprocess.Popen(
            [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
             "--max-restarts", str(restarts), *cmd[1:]],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip

    out, state = tmp_path / "two", tmp_path / ".two.resume" / "state.json"
    interrupted = job(out, 1)
    killed, deadline = None, time.monotonic() + 180
    while killed is None and time.monotonic() < deadline and interrupted.poll() is None:
        stages = [p.name for p in tmp_path.glob(".two.*.partial")]  # rank 0's stage: .two.PID.xxx.partial
        if stages and state.exists() and len(json.loads(state.read_text())["history"]) >= 2:
            killed = int(stages[0].split(".")[2])
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.02)
    log, _ = interrupted.communicate(timeout=300)
    assert killed is not None and interrupted.returncode == 0, log[-3000:]
    reference = job(tmp_path / "ref", 0)
    ref_log, _ = reference.communicate(timeout=300)
    assert reference.returncode == 0, ref_log[-3000:]
    for (e1, t1, v1), (e2, t2, v2) in zip(losses(out), losses(tmp_path / "ref"), strict=True):
        assert e1 == e2 and t1 == pytest.approx(t2, rel=1e-6) and v1 == pytest.approx(v2, rel=1e-6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref", "two"]


def test_a_killed_collect_resumes_to_the_same_bytes(tmp_path, capsys):
    """kill -9 of a one-process on-policy collect after two of its twelve shards; --resume continues
    from them (the planner's noise stream where it stopped) and writes the uninterrupted run's shards."""
    args = ["collect", "--worlds", "2", "--trajectories", "24", "--steps", "20", "--policy", "mppi-oracle",
            "--set", "mppi.num_samples=32", "--set", "collect.shard_transitions=40", "--seed", "3",
            "--device", "cpu", "--quiet"]  # fmt: skip
    out, progress = tmp_path / "d", tmp_path / ".d.resume" / "progress.json"
    proc = subprocess.Popen([sys.executable, "-m", "wpcanode.cli", *args, "--out", str(out)], stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if progress.exists() and json.loads(progress.read_text())["next_round"] >= 2:
            os.kill(proc.pid, signal.SIGKILL)
            break
        time.sleep(0.01)
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL and not out.exists(), "the collect was not caught mid-run"
    done = json.loads(progress.read_text())["next_round"] * 2  # trajectories in its finished shards
    assert main([*args, "--out", str(out)]) == 2
    assert "expected --resume to continue it" in capsys.readouterr().err
    assert main([*args, "--out", str(out), "--resume", "--seed", "4"]) == 2
    assert "had another request" in capsys.readouterr().err
    assert main([*args, "--out", str(out), "--resume"]) == 0
    assert f"resuming {out} after {done} trajectories" in capsys.readouterr().err
    assert main([*args, "--out", str(tmp_path / "ref")]) == 0
    resumed, reference = read_manifest(out), read_manifest(tmp_path / "ref")
    assert resumed["resumed_after_trajectories"] == [done] and reference["resumed_after_trajectories"] == []
    assert [s["sha256"] for s in resumed["shards"]] == [s["sha256"] for s in reference["shards"]]
    assert len(resumed["shards"]) == 12 and resumed["trajectories"] == 24
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "ref"]  # its state is gone


def test_the_time_estimate_before_training_changes_nothing(data, tmp_path, capsys):
    """With the progress bar on, two timed batches at the final horizon come first (the estimate on
    stderr); the run's losses are still the quiet run's, epoch for epoch."""
    run_training(1, str(data / "d"), str(tmp_path / "p"), "quadrotor-small", OVER, echo=lambda *_: None, progress=True)
    assert "phase 1: 4 epochs x 12 batches of 256, at most about" in capsys.readouterr().err
    assert losses(tmp_path / "p") == losses(data / "ref")
