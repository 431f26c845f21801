"""Scale-out under torchrun: episodes split by global index across processes (gloo on the CPU), the
metrics gathered on rank 0 bit-identical to one process (world seeds and planner noise follow the
global index, never the rank); collection merged bit-identical; data-parallel training equal to one
process within fp32 reduction tolerance."""

import json
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from wpcanode.collect import collect
from wpcanode.core.config import ConfigError
from wpcanode.core.distributed import Ranks
from wpcanode.core.fileio import json_safe
from wpcanode.evaluate import evaluate
from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.learning.dataset import load_dataset
from wpcanode.learning.train_job import run_training
from wpcanode.robots.quadrotor.scene import load_scene

SMALL = ["mppi.num_samples=16", "mppi.horizon=6", "task.duration=0.4", "task.final_window=0.2"]


def test_shards_cover_every_index_once():
    for n in (1, 7, 8, 16, 17):
        for world in (1, 2, 3, 5):
            parts = [Ranks(r, world).shard(n) for r in range(world)]
            assert parts[0][0] == 0 and parts[-1][1] == n
            assert all(a[1] == b[0] for a, b in zip(parts, parts[1:]))
            assert max(b - a for a, b in parts) - min(b - a for a, b in parts) <= 1


def torchrun(*args: str, nodes: int = 1, timeout: float = 300) -> str:
    """``wpcanode ARGS`` as 2 gloo processes under torchrun: on one node (``--standalone``), or as
    ``nodes`` torchrun agents of 2 / nodes processes each, separate "nodes" that meet over loopback
    through torch's c10d rendezvous, as they would across machines."""
    if nodes == 1:
        launch = [["--standalone", "--nproc_per_node", "2"]]
    else:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        rdzv = ["--rdzv-backend", "c10d", "--rdzv-endpoint", f"127.0.0.1:{port}", "--rdzv-id", f"test{port}"]
        launch = [["--nnodes", str(nodes), "--nproc_per_node", str(2 // nodes), *rdzv] for _ in range(nodes)]
    agents = [
        subprocess.Popen(
            [sys.executable, "-m", "torch.distributed.run", *a, "-m", "wpcanode.cli", *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for a in launch
    ]
    outs = [p.communicate(timeout=timeout)[0] for p in agents]
    for p, out in zip(agents, outs):
        assert p.returncode == 0, out[-3000:]
    return outs[0]


@pytest.mark.parametrize("controller, wind, nodes", [("mppi-oracle", "fan", 1), ("pid", "train", 2)])
def test_two_process_eval_equals_one_process(controller, wind, nodes, tmp_path):
    """One node of two processes, or two torchrun agents ("nodes") of one process each."""
    out = tmp_path / "eval.json"
    args = [
        "eval",
        "--task",
        "circle",
        "--wind",
        wind,
        "--controller",
        controller,
        "--seeds",
        "2",
        "--device",
        "cpu",
        "--json",
        str(out),
    ]
    for o in SMALL:
        args += ["--set", o]
    torchrun(*args, nodes=nodes)
    two = json.loads(out.read_text())
    one, _ = evaluate(load_scene(overrides=SMALL), "circle", wind, controller, seeds=2, device="cpu")
    assert two["processes"] == 2 and two["episodes"] == one["episodes"] == 16
    assert two["rmse_episode_m"] == one["rmse_episode_m"]  # bit-identical, episode by episode
    assert two["rmse_whole_episode_m"] == one["rmse_whole_episode_m"]
    assert two["failed_episodes"] == one["failed_episodes"]


def worker_pid(agent: int, rank: int) -> int | None:
    """The pid of the worker of global ``rank`` that the torchrun agent ``agent`` started, if running."""
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) != agent:  # the parent pid
                continue
            env = (stat.parent / "environ").read_bytes().split(b"\0")
        except (OSError, ValueError, IndexError):
            continue
        if f"RANK={rank}".encode() in env:
            return int(stat.parent.name)
    return None


def test_a_rank_killed_mid_eval_restarts_and_runs_only_its_share(tmp_path):
    """torchrun --max-restarts 1: rank 0 is slowed down (stopped, with short runs between) until rank 1
    saved its finished share, then killed with SIGKILL. The restarted job reuses rank 1's share, runs
    rank 0's again, and writes the one-process result; the shares are removed with it."""
    import os
    import signal
    import time

    over = ["mppi.num_samples=16", "mppi.horizon=6", "task.duration=4.0", "task.final_window=1.0"]
    out = tmp_path / "eval.json"
    args = ["eval", "--task", "goal", "--wind", "fan", "--controller", "mppi-oracle", "--device", "cpu",
            "--json", str(out), *[a for o in over for a in ("--set", o)]]  # fmt: skip
    job = subprocess.Popen(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "--max-restarts", "1",
         "-m", "wpcanode.cli", *args],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    shares = [tmp_path / f".eval.json.rank{r}-of-2" for r in (0, 1)]
    killed, deadline = None, time.monotonic() + 240
    while killed is None and time.monotonic() < deadline and job.poll() is None:
        rank0 = worker_pid(job.pid, 0)
        if rank0 is None:
            time.sleep(0.05)
            continue
        if shares[1].exists() and not shares[0].exists():
            os.kill(rank0, signal.SIGKILL)  # rank 1 finished, rank 0 had not
            killed = rank0
            break
        os.kill(rank0, signal.SIGSTOP)  # rank 0 at about a tenth of its speed
        time.sleep(0.45)
        os.kill(rank0, signal.SIGCONT)
        time.sleep(0.05)
    log, _ = job.communicate(timeout=300)
    assert killed is not None, "rank 0 was never caught before it finished: " + log[-3000:]
    assert job.returncode == 0 and "eval: rank 1: reusing its finished share" in log, log[-3000:]
    two = json.loads(out.read_text())
    one, _ = evaluate(load_scene(overrides=over), "goal", "fan", "mppi-oracle", device="cpu")
    assert two["reused_parts"] == [1] and two["processes"] == 2
    assert two["rmse_episode_m"] == json_safe(one["rmse_episode_m"])  # bit for bit (a failed episode's: null)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.json"]


def test_more_processes_than_episodes_is_refused():
    with pytest.raises(ConfigError, match="9 processes for 8 episodes"):
        evaluate(load_scene(overrides=SMALL), "goal", "none", "pid", device="cpu", ranks=Ranks(8, 9))


def test_two_node_collect_equals_one_process(tmp_path):
    """Two torchrun agents ("nodes", one process each, over loopback): each process collects its share
    of the trajectory ids; global rank 0 merges: the same arrays, bit for bit."""
    torchrun(
        "collect",
        "--out",
        str(tmp_path / "two"),
        "--worlds",
        "8",
        "--trajectories",
        "13",
        "--steps",
        "12",
        "--wind",
        "sinusoid",
        "--seed",
        "5",
        "--device",
        "cpu",
        "--quiet",
        nodes=2,
    )
    collect(
        load_scene(),
        tmp_path / "one",
        worlds=8,
        trajectories=13,
        steps=12,
        context="sinusoid",
        seed=5,
        device="cpu",
        progress=False,
    )
    two, one = load_dataset(tmp_path / "two"), load_dataset(tmp_path / "one")
    assert two.manifest["processes"] == 2 and two.manifest["trajectories"] == one.manifest["trajectories"] == 13
    for field in ("x", "u", "x_next", "e", "trajectory_id", "step"):
        np.testing.assert_array_equal(getattr(two, field), getattr(one, field), err_msg=field)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one", "two"]  # the part directories are gone


def test_two_node_training_equals_one_process(tmp_path):
    """Data-parallel Phase 1 and Phase 2 across two torchrun agents ("nodes", one process each; DDP
    over gloo, each process half of every batch): the same losses and weights as one process up to
    fp32 reduction order; global rank 0 alone writes the checkpoint."""
    collect(
        load_scene(),
        tmp_path / "d",
        worlds=64,
        trajectories=64,
        steps=60,
        context="train",
        seed=2,
        device="cpu",
        progress=False,
    )
    over = [
        "phase1.epochs=2",
        "phase1.batches_per_epoch=6",
        "phase1.batch_size=256",
        "phase1.curriculum=[[0, 1], [1, 3]]",
        "phase2.epochs=2",
        "phase2.batches_per_epoch=6",
        "phase2.batch_size=128",
    ]
    sets = [a for o in over for a in ("--set", o)]
    for phase, init in ((1, []), (2, ["--init", str(tmp_path / "two-p1")])):
        torchrun(
            "train",
            "--phase",
            str(phase),
            "--data",
            str(tmp_path / "d"),
            "--out",
            str(tmp_path / f"two-p{phase}"),
            "--config",
            "quadrotor-small",
            "--device",
            "cpu",
            "--quiet",
            *sets,
            *init,
            nodes=2,
        )
        run_training(
            phase,
            str(tmp_path / "d"),
            str(tmp_path / f"one-p{phase}"),
            "quadrotor-small",
            over,
            init=str(tmp_path / "one-p1") if phase == 2 else None,
            echo=lambda *_: None,
        )
        one = [json.loads(line) for line in (tmp_path / f"one-p{phase}" / "metrics.jsonl").read_text().splitlines()]
        two = [json.loads(line) for line in (tmp_path / f"two-p{phase}" / "metrics.jsonl").read_text().splitlines()]
        assert len(one) == len(two) == 2
        for a, b in zip(one, two):
            assert a["train_loss"] == pytest.approx(b["train_loss"], rel=1e-4) and a["val_loss"] == pytest.approx(
                b["val_loss"], rel=1e-4
            )
        m1, _ = load_checkpoint(tmp_path / f"one-p{phase}")
        m2, meta2 = load_checkpoint(tmp_path / f"two-p{phase}")
        assert meta2["summary"]["processes"] == 2
        for (name, p1), p2 in zip(m1.state_dict().items(), m2.state_dict().values()):
            torch.testing.assert_close(p2, p1, rtol=1e-4, atol=1e-5, msg=name)
    before, _ = load_checkpoint(tmp_path / "two-p1")
    assert not torch.equal(next(before.adaptive.parameters()), next(m2.adaptive.parameters()))  # Phase 2 trained h


def test_scaling_benchmark_runs_one_and_two_processes(tmp_path):
    """tools/bench_scaling.py on the CPU (gloo): every process count's aggregate throughput of each
    workload, from every rank, and speed-ups against one process."""
    out = tmp_path / "scaling.json"
    r = subprocess.run(
        [
            sys.executable,
            "tools/bench_scaling.py",
            "--device",
            "cpu",
            "--procs",
            "1,2",
            "--worlds",
            "64",
            "--envs",
            "2",
            "--samples",
            "8",
            "--horizon",
            "4",
            "--batch",
            "64",
            "--train-steps",
            "2",
            "--min-time",
            "0.05",
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=str(Path(__file__).parents[2]),
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-6000:]  # the ranks' own stderr last
    report = json.loads(out.read_text())
    assert [row["processes"] for row in report["results"]] == [1, 2] and report["scaling"].startswith("weak")
    for row in report["results"]:
        for k in ("sim", "mppi", "train"):
            assert len(row[k]["per_process_per_s"]) == row["processes"] and row[k]["aggregate_per_s"] > 0
    assert all(report["results"][0][k]["speedup"] == 1.0 for k in ("sim", "mppi", "train"))


def test_a_rank_killed_mid_collect_restarts_and_keeps_the_finished_share(tmp_path):
    """torchrun --max-restarts 1, on-policy data (oracle MPPI, slow enough to catch a rank at work):
    rank 0 (two rounds of worlds, a shard each) is killed with SIGKILL after its first shard and after
    rank 1 (one round) finished its share. The restarted job keeps rank 1's part and continues rank 0's
    from its shard; the dataset equals an uninterrupted run's bit for bit, and nothing is left beside it."""
    import os
    import signal
    import time

    def job(out: str, restarts: int) -> subprocess.Popen:
        args = [
            "collect",
            "--out",
            str(tmp_path / out),
            "--worlds",
            "2",
            "--trajectories",
            "5",
            "--steps",
            "100",
            "--policy",
            "mppi-oracle",
            "--set",
            "mppi.num_samples=128",  # a round of about a second: longer than the ranks' start-up skew under load
            "--set",
            "collect.shard_transitions=200",  # a shard per round of 2 trajectories x 100 steps
            "--seed",
            "5",
            "--device",
            "cpu",
            "--quiet",
        ]
        return subprocess.Popen(
            [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
             "--max-restarts", str(restarts), "-m", "wpcanode.cli", *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip

    interrupted = job("two", 1)
    progress = tmp_path / "..two.rank0-of-2.resume" / "progress.json"  # rank 0's part: 3 trajectories, 2 rounds
    killed, deadline = None, time.monotonic() + 120
    while killed is None and time.monotonic() < deadline and interrupted.poll() is None:
        done = (tmp_path / ".two.rank1-of-2" / "manifest.json").exists()
        if done and progress.exists() and (state := json.loads(progress.read_text()))["next_round"] == 1:
            killed = state["pid"]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.01)
    out, _ = interrupted.communicate(timeout=300)
    assert killed is not None, "rank 0 was never caught mid-collect after rank 1 finished: " + out[-3000:]
    assert interrupted.returncode == 0 and "rank 1: reusing its finished part" in out, out[-3000:]
    assert "collect: resuming" in out and "after 2 trajectories" in out, out[-3000:]  # rank 0 went on from its shard
    uninterrupted = job("ref", 0)
    ref_out, _ = uninterrupted.communicate(timeout=300)
    assert uninterrupted.returncode == 0, ref_out[-3000:]
    two, ref = load_dataset(tmp_path / "two"), load_dataset(tmp_path / "ref")
    assert two.manifest["reused_parts"] == [1] and ref.manifest["reused_parts"] == []
    assert two.manifest["trajectories"] + two.manifest["dropped_trajectories"] == 5
    assert [s["sha256"] for s in two.manifest["shards"]] == [s["sha256"] for s in ref.manifest["shards"]]  # bytes
    for field in ("x", "u", "x_next", "e", "trajectory_id", "step"):
        np.testing.assert_array_equal(getattr(two, field), getattr(ref, field), err_msg=field)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref", "two"]  # parts and stages gone


def test_scaling_benchmark_shows_what_a_failed_rank_said(tmp_path):
    """A rank that fails under the benchmark's torchrun: its own stderr (kept by torchrun's --log-dir)
    ends the benchmark's error, not only torchrun's summary of exit codes."""
    cmd = [sys.executable, "tools/bench_scaling.py", "--device", "cpu", "--procs", "2", "--robot", "nosuch",
           "--json", str(tmp_path / "s.json")]  # fmt: skip
    r = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=str(Path(__file__).parents[2]),
    )
    assert r.returncode != 0 and not (tmp_path / "s.json").exists()
    assert "bench_scaling: 2 process(es) failed" in r.stderr
    tail = r.stderr[r.stderr.index("--- rank 0 stderr") :]
    assert "--- rank 1 stderr" in tail and tail.count("--robot 'nosuch': unknown robot") == 2, r.stderr[-3000:]


def test_a_saved_eval_share_that_is_not_whole_is_run_again(tmp_path):
    """A rank's saved share is reused only when it holds one value per episode of its share, in every
    array: an edited or truncated one (fewer episodes, a metric list cut) is run again, not gathered."""
    from wpcanode.evaluate import _Part

    share = {"metrics": {"rmse": np.array([0.1, 0.2])}, "status": np.zeros(2, np.int32),
             "flagged_steps": np.zeros(2, np.int32), "effective_sample_size": np.array([9.0, 8.0]),
             "device": "cpu", "wall_time_s": 1.0, "samples": 32, "online": None}  # fmt: skip
    part = _Part(tmp_path / "part", {"request": 1}, 2)
    part.save(share)
    assert part.load()["metrics"]["rmse"].tolist() == [0.1, 0.2]
    assert _Part(tmp_path / "part", {"request": 1}, 3).load() is None  # another share size
    doc = json.loads((tmp_path / "part").read_text())
    doc["share"]["metrics"]["rmse"] = [0.1]
    (tmp_path / "part").write_text(json.dumps(doc))
    assert part.load() is None
    doc["share"]["metrics"] = {}
    (tmp_path / "part").write_text(json.dumps(doc))
    assert part.load() is None
