"""Scale-out under torchrun: episodes split by global index across processes (gloo on the CPU), the
metrics gathered on rank 0 bit-identical to one process (world seeds and planner noise follow the
global index, never the rank)."""

import json
import subprocess
import sys

import pytest

from wpcanode.config import ConfigError
from wpcanode.distributed import Ranks
from wpcanode.evaluate import evaluate
from wpcanode.scene import load_scene

SMALL = ["mppi.num_samples=16", "mppi.horizon=6", "task.duration=0.4", "task.final_window=0.2"]


def test_shards_cover_every_index_once():
    for n in (1, 7, 8, 16, 17):
        for world in (1, 2, 3, 5):
            parts = [Ranks(r, world).shard(n) for r in range(world)]
            assert parts[0][0] == 0 and parts[-1][1] == n
            assert all(a[1] == b[0] for a, b in zip(parts, parts[1:]))
            assert max(b - a for a, b in parts) - min(b - a for a, b in parts) <= 1


@pytest.mark.parametrize("controller, wind", [("mppi-oracle", "fan"), ("pid", "train")])
def test_two_process_eval_equals_one_process(controller, wind, tmp_path):
    out = tmp_path / "eval.json"
    args = ["eval", "--task", "circle", "--wind", wind, "--controller", controller, "--seeds", "2", "--device", "cpu", "--json", str(out)]
    for o in SMALL:
        args += ["--set", o]
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "wpcanode.cli", *args],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    two = json.loads(out.read_text())
    one, _ = evaluate(load_scene(overrides=SMALL), "circle", wind, controller, seeds=2, device="cpu")
    assert two["processes"] == 2 and two["episodes"] == one["episodes"] == 16
    assert two["rmse_episode_m"] == one["rmse_episode_m"]  # bit-identical, episode by episode
    assert two["rmse_whole_episode_m"] == one["rmse_whole_episode_m"]
    assert two["failed_episodes"] == one["failed_episodes"]


def test_more_processes_than_episodes_is_refused():
    with pytest.raises(ConfigError, match="9 processes for 8 episodes"):
        evaluate(load_scene(overrides=SMALL), "goal", "none", "pid", device="cpu", ranks=Ranks(8, 9))
