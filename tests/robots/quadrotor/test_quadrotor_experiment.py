"""`wpcanode experiment --robot quadrotor` on the shipped models: a row's four cells are what
`wpcanode eval` measures for them, `--resume` keeps the rows already in OUT and runs only the others,
an OUT that holds a table is never overwritten without it, a resumed run under another protocol stops with a
one-line error, and a row named but without its checkpoint is refused."""

from __future__ import annotations

import json

from wpcanode.cli import main
from wpcanode.experiment import split_rows
from wpcanode.robot import get_robot


def run_experiment(capsys, *args: str) -> tuple[int, str, str]:
    capsys.readouterr()
    code = main(["experiment", "--robot", "quadrotor", "--device", "cpu", *args])
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_experiment_rows_match_eval_and_resume_keeps_them(tmp_path, capsys):
    out = tmp_path / "exp"
    code, _, err = run_experiment(capsys, "--out", str(out), "--rows", "PID")
    assert code == 0, err
    pid = json.loads((out / "experiment.json").read_text())["results"]["PID"]
    assert set(pid) == {"sinusoid/goal", "sinusoid/circle", "fan/goal", "fan/circle"}
    report = tmp_path / "eval.json"
    assert main(["eval", "--task", "circle", "--wind", "fan", "--controller", "pid", "--device", "cpu",
                 "--json", str(report)]) == 0  # fmt: skip
    assert pid["fan/circle"]["rmse_mean_m"] == json.loads(report.read_text())["rmse_mean_m"]

    code, stdout, err = run_experiment(capsys, "--out", str(out), "--rows", "PID,DATT", "--resume")
    assert code == 0, err
    assert "PID " not in stdout.split("| method")[0]  # PID was not run again
    record = json.loads((out / "experiment.json").read_text())
    assert record["results"]["PID"] == pid and set(record["results"]["DATT"]) == set(pid)
    datt = json.loads((get_robot("quadrotor").scenes_dir() / "models" / "datt" / "policy.json").read_text())
    assert record["samples"] == {"DATT": f"{datt['env_steps'] / 1e6:.2f} M env steps"}  # the PID learns nothing
    rows = [line.split(" | ") for line in (out / "experiment.md").read_text().splitlines() if line.startswith("| ")]
    assert [r[0] for r in rows[2:]] == ["| DATT", "| PID"]  # the paper's row order, whatever order they ran in
    assert rows[0][-1] == "trained on |" and rows[2][-1] == record["samples"]["DATT"] + " |"

    code, _, err = run_experiment(capsys, "--out", str(out), "--rows", "PID")  # never overwritten without --resume
    assert code == 2
    assert err.strip().splitlines()[-1].endswith("expected a new --out (or --resume)")
    assert json.loads((out / "experiment.json").read_text()) == record

    code, _, err = run_experiment(capsys, "--out", str(out), "--rows", "PID", "--resume", "--seeds", "2")
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("wpcanode experiment: error: --resume: ")
    models = get_robot("quadrotor").scenes_dir() / "models"
    assert f"expected {{'models': '{models}', 'seeds': 2" in err
    assert json.loads((out / "experiment.json").read_text()) == record


def test_experiment_refuses_unknown_rows_and_missing_checkpoints(tmp_path, capsys):
    code, _, err = run_experiment(capsys, "--out", str(tmp_path / "a"), "--rows", "Ours (Phase 3)")
    assert code == 2 and err.startswith("wpcanode experiment: error: --rows Ours (Phase 3): unknown; expected names")
    code, _, err = run_experiment(capsys, "--out", str(tmp_path / "b"), "--rows", "CaDM", "--models", str(tmp_path))
    assert code == 2 and f"--rows 'CaDM': no checkpoint (model.json or policy.json) in {tmp_path}/cadm/" in err
    code, out, err = run_experiment(capsys, "--out", str(tmp_path / "c"), "--models", str(tmp_path))
    assert code == 2 and "no checkpoint of any row" in err and "skip Ours (Phase 1)" in out
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists() and not (tmp_path / "c").exists()


def test_row_names_keep_their_parenthesised_commas():
    assert split_rows("Ours, Fixed NODE,Ours (Phase 1, privileged),RMA") == [
        "Ours",
        "Fixed NODE",
        "Ours (Phase 1, privileged)",
        "RMA",
    ]
    assert split_rows("PID,") == ["PID"]
