"""Nothing written, nothing left (issue 16): staged output appears whole or not at all, including for
``demo``; SIGTERM ends a command like Ctrl-C; what a killed process left is removed by the next run; an
output directory that appears during a run does not cost the run's result."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time

import pytest

from wpcanode.cli import main
from wpcanode.core.config import UserError
from wpcanode.core.fileio import atomic_write, remove_leftovers, staged_directory


def hidden(tmp_path) -> list[str]:
    return sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))


def test_a_failing_demo_leaves_nothing(tmp_path, monkeypatch):
    from wpcanode.robots.quadrotor.robot import QuadrotorCommands

    def half_a_demo(self, args, out):
        (out / "phase2-goal-sinusoid.json").write_text("{}")  # some results written, then a failure
        raise RuntimeError("the demo failed half-way")

    monkeypatch.setattr(QuadrotorCommands, "demo", half_a_demo)
    with pytest.raises(RuntimeError, match="half-way"):
        main(["demo", "--out", str(tmp_path / "demo"), "--device", "cpu"])
    assert list(tmp_path.iterdir()) == []


def test_demo_refuses_a_non_empty_out(tmp_path, capsys):
    (tmp_path / "demo").mkdir()
    (tmp_path / "demo" / "mine.txt").write_text("keep")
    assert main(["demo", "--out", str(tmp_path / "demo"), "--device", "cpu"]) == 2
    assert "exists and is not an empty directory" in capsys.readouterr().err
    assert [p.name for p in (tmp_path / "demo").iterdir()] == ["mine.txt"]


def test_leftovers_of_dead_processes_are_removed_and_reported(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)  # a process that has ended
    (tmp_path / f".out.{pid}.x1.partial").mkdir()
    (tmp_path / f".out.{pid}.x1.partial" / "shard.safetensors").write_bytes(b"0" * 1000)
    (tmp_path / f".out.json.{pid}.x2.partial").write_text("half")
    (tmp_path / f".out.{os.getpid()}.x3.partial").mkdir()  # a live process's stage: not touched
    lines = []
    assert [p.name for p in remove_leftovers(tmp_path / "out", log=lines.append)] == [f".out.{pid}.x1.partial"]
    assert "left by process" in lines[0] and "0.0 MB" in lines[0]
    with staged_directory(tmp_path / "out") as stage:
        (stage / "a").write_text("1")
    atomic_write(tmp_path / "out.json", lambda p: p.write_text("{}"))
    assert hidden(tmp_path) == [f".out.{os.getpid()}.x3.partial"]


def test_an_out_that_appears_during_the_run_keeps_the_result(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(UserError, match=r"appeared while this run wrote it; nothing was overwritten, the result is in"):
        with staged_directory(out) as stage:
            (stage / "result.txt").write_text("computed")
            out.mkdir()
            (out / "theirs.txt").write_text("someone else's")
    kept = [p for p in tmp_path.iterdir() if p.name.startswith("out.")]
    assert len(kept) == 1 and (kept[0] / "result.txt").read_text() == "computed"
    assert [p.name for p in out.iterdir()] == ["theirs.txt"] and hidden(tmp_path) == []


def test_sigterm_during_collect_keeps_only_its_resumable_work(tmp_path, capsys):
    """SIGTERM ends collect like Ctrl-C: exit 130, no dataset, nothing half-written; the shards it had
    finished stay in .d.resume/ (the message says so), and a new run refuses to start over them silently."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [sys.executable, "-m", "wpcanode.cli", "collect", "--worlds", "64", "--trajectories", "100000",
         "--out", str(tmp_path / "d"), "--device", "cpu"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
    )  # fmt: skip
    deadline = time.monotonic() + 60
    while not hidden(tmp_path) and time.monotonic() < deadline:  # the stage exists: collecting
        time.sleep(0.1)
    assert hidden(tmp_path), "collect never started"
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "interrupted; its finished work is kept in" in out, out
    assert hidden(tmp_path) == [".d.resume"] and not (tmp_path / "d").exists()
    kept = sorted(p.name for p in (tmp_path / ".d.resume").iterdir())  # the progress and finished shards (if any)
    assert "progress.json" in kept, kept
    assert all(re.fullmatch(r"shard-\d{5}\.safetensors", k) for k in kept if k != "progress.json"), kept
    assert main(["collect", "--worlds", "4", "--trajectories", "8", "--out", str(tmp_path / "d")]) == 2
    assert "expected --resume to continue it" in capsys.readouterr().err
