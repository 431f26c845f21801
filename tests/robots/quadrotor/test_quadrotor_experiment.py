"""tools/quadrotor_experiment.py on the shipped models (`--runs shipped`): a row's four cells are what
`wpcanode eval` measures for them, `--resume` keeps the rows already in OUT and runs only the others,
an OUT that holds a table is never overwritten without it, and a resumed run under another protocol stops with a
one-line error."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from wpcanode.cli import main
from wpcanode.robot import get_robot

TOOL = Path(__file__).resolve().parents[3] / "tools" / "quadrotor_experiment.py"


def run_tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), "--runs", "shipped", "--device", "cpu", *args],
                          capture_output=True, text=True, timeout=1200)  # fmt: skip


def test_experiment_rows_match_eval_and_resume_keeps_them(tmp_path):
    out = tmp_path / "exp"
    first = run_tool("--out", str(out), "--rows", "PID")
    assert first.returncode == 0, first.stderr
    pid = json.loads((out / "experiment.json").read_text())["results"]["PID"]
    assert set(pid) == {"sinusoid/goal", "sinusoid/circle", "fan/goal", "fan/circle"}
    report = tmp_path / "eval.json"
    assert main(["eval", "--task", "circle", "--wind", "fan", "--controller", "pid", "--device", "cpu",
                 "--json", str(report)]) == 0  # fmt: skip
    assert pid["fan/circle"]["rmse_mean_m"] == json.loads(report.read_text())["rmse_mean_m"]

    second = run_tool("--out", str(out), "--rows", "PID,DATT", "--resume")
    assert second.returncode == 0, second.stderr
    assert "PID " not in second.stdout.split("| method")[0]  # PID was not run again
    record = json.loads((out / "experiment.json").read_text())
    assert record["results"]["PID"] == pid and set(record["results"]["DATT"]) == set(pid)
    datt = json.loads((get_robot("quadrotor").scenes_dir() / "models" / "datt" / "policy.json").read_text())
    assert record["samples"] == {"DATT": f"{datt['env_steps'] / 1e6:.2f} M env steps"}  # the PID learns nothing
    rows = [line.split(" | ") for line in (out / "experiment.md").read_text().splitlines() if line.startswith("| ")]
    assert [r[0] for r in rows[2:]] == ["| DATT", "| PID"]  # the paper's row order, whatever order they ran in
    assert rows[0][-1] == "trained on |" and rows[2][-1] == record["samples"]["DATT"] + " |"

    again = run_tool("--out", str(out), "--rows", "PID")  # without --resume an existing table is never overwritten
    assert again.returncode != 0
    assert again.stderr.strip().splitlines()[-1].endswith("expected a new --out (or --resume)")
    assert json.loads((out / "experiment.json").read_text()) == record

    other = run_tool("--out", str(out), "--rows", "PID", "--resume", "--seeds", "2")
    assert other.returncode != 0
    assert other.stderr.strip().splitlines()[-1].startswith("--resume: ")
    assert "expected {'runs': 'shipped', 'seeds': 2" in other.stderr
