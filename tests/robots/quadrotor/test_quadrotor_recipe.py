"""tools/quadrotor_recipe.py end to end at a toy scale on the CPU: its four steps run as the `wpcanode`
commands it records (recipe.json and provenance.json beside each checkpoint), the overrides win over the
recipe's schedule, Phase 2 trains from Phase 1 on both datasets, `--resume` keeps the finished steps and
re-runs a lost one, and an --out that holds a run is refused without it."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

TOOL = Path(__file__).resolve().parents[3] / "tools" / "quadrotor_recipe.py"
TINY = ["--device", "cpu", "--trajectories", "16", "--steps", "60", "--collect-samples", "16",
        "--p2-trajectories", "8", "--p2-samples", "16",
        "--phase1", "phase1.epochs=1", "--phase1", "phase1.batches_per_epoch=2", "--phase1", "phase1.batch_size=64",
        "--phase1", "phase1.curriculum=[[0,1]]", "--phase1", "phase1.val_fraction=0.25",
        "--phase2", "phase2.epochs=1", "--phase2", "phase2.batches_per_epoch=2", "--phase2", "phase2.batch_size=64",
        "--phase2", "phase2.val_fraction=0.25"]  # fmt: skip


def recipe(out: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), "--out", str(out), *TINY, *extra],
                          capture_output=True, text=True, timeout=1200)  # fmt: skip


def test_recipe_runs_its_steps_records_them_and_resumes(tmp_path):
    out = tmp_path / "run"
    first = recipe(out)
    assert first.returncode == 0, first.stderr[-3000:]
    record = json.loads((out / "recipe.json").read_text())
    steps = record["steps"]
    assert [s["output"] for s in steps] == ["data-p1", "node-phase1", "data-p2", "node-phase2"]
    assert all(s["exit"] == 0 and s["wall_time_s"] > 0 and s["command"].startswith("wpcanode ") for s in steps)
    assert record["device"] == "cpu"
    p2 = shlex.split(steps[3]["command"])
    assert p2[p2.index("--data") + 1 : p2.index("--data") + 3] == [str(out / "data-p1"), str(out / "data-p2")]
    assert p2[p2.index("--init") + 1] == str(out / "node-phase1")
    sets = [p2[i + 1] for i, a in enumerate(p2) if a == "--set"]
    assert sets.index("phase2.epochs=40") < sets.index("phase2.epochs=1")  # the recipe's default, then the override
    assert json.loads((out / "data-p2" / "manifest.json").read_text())["trajectories"] > 0
    for step in steps[1::2]:  # the checkpoints: their provenance is the recipe's row and the machine
        ckpt = out / step["output"]
        assert json.loads((ckpt / "provenance.json").read_text()) == {**step, "machine": record["machine"]}
        assert json.loads((ckpt / "model.json").read_text())["phase"] == (1 if step["output"] == "node-phase1" else 2)

    again = recipe(out)
    assert again.returncode != 0
    assert again.stderr.strip().splitlines()[-1].endswith("expected a new directory (or --resume)")

    shutil.rmtree(out / "node-phase2")  # a step lost after the run: --resume runs it alone
    resumed = recipe(out, "--resume")
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    kept = [line for line in resumed.stdout.splitlines() if line.endswith("kept from the interrupted run")]
    assert [line.split()[1] for line in kept] == ["data-p1", "node-phase1", "data-p2"]
    assert "recipe: node-phase2 in" in resumed.stdout
    steps_after = json.loads((out / "recipe.json").read_text())["steps"]
    assert steps_after[:4] == steps and [s["output"] for s in steps_after[4:]] == ["node-phase2"]
    assert (out / "node-phase2" / "model.json").is_file()
