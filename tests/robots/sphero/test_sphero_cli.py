"""The rolling robot from the command line: eval and render for every task on both layouts, the demo
with the shipped models (its table, pictures and animation), the experiment command at a toy size,
collect and train for the robot."""

import json

import pytest
from conftest import video_facts

from wpcanode.cli import main

FAST = ["--set", "mppi.num_samples=32", "--set", "task.duration=2.0", "--set", "task.starts_per_seed=4"]


@pytest.mark.parametrize("task, floor", [("goal", "layout1"), ("circle", "layout2"), ("triangle", "paper")])
def test_eval_oracle(task, floor, tmp_path, capsys):
    out = tmp_path / "r.json"
    assert (
        main(
            [
                "eval",
                "--robot",
                "sphero",
                "--task",
                task,
                "--floor",
                floor,
                "--device",
                "cpu",
                *FAST,
                "--json",
                str(out),
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    metric = "min_goal_distance" if task == "goal" else "mean_path_distance"
    assert (
        r["robot"] == "sphero"
        and r["controller"] == "mppi-oracle"
        and r["floor"] == floor == r["context"]
        and r["metric"] == metric
    )
    assert r["episodes"] == 4 and len(r[f"{metric}_episode_m"]) == 4 and r["failed_episodes"] == 0
    assert r[f"{metric}_mean_m"] < (
        0.05 if task == "goal" else 0.15
    )  # within 2 s the oracle reaches the goal / the path
    assert f"floor={floor}" in capsys.readouterr().out


def test_render_writes_usd_png_gif_and_mp4(tmp_path):
    from pxr import Usd

    files = {k: tmp_path / f"r.{k}" for k in ("usda", "png", "gif", "mp4")}
    assert (
        main(
            [
                "render",
                "--robot",
                "sphero",
                "--task",
                "circle",
                "--floor",
                "layout1",
                "--device",
                "cpu",
                *FAST,
                "--usd",
                str(files["usda"]),
                "--png",
                str(files["png"]),
                "--gif",
                str(files["gif"]),
                "--mp4",
                str(files["mp4"]),
                "--episodes",
                "2",
            ]
        )
        == 0
    )
    stage = Usd.Stage.Open(str(files["usda"]))
    assert (
        stage.GetPrimAtPath("/World/paper_0")
        and stage.GetPrimAtPath("/World/sphero_003")
        and stage.GetEndTimeCode() == 30
    )
    assert files["png"].stat().st_size > 10_000 and files["gif"].read_bytes()[:3] == b"GIF"
    video = video_facts(files["mp4"])  # real time: the 2 s episode's 31 frames (30 control steps and the start)
    assert video["codec"] == "h264" and video["frames"] == 31 and video["seconds"] == pytest.approx(31 / 15, rel=0.02)
    assert video["size"] == (600, 500) and video["spread"] > 5


def test_demo_runs_the_experiment_with_the_shipped_models(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--robot", "sphero", "--device", "cpu", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "| Ours |" in text and "| Fixed NODE, paper |" in text and "Ours better than Fixed NODE in" in text
    names = {p.name for p in out.iterdir()}
    assert {
        "experiment.json",
        "experiment.md",
        "trajectories-layout1.png",
        "trajectories-layout2.png",
        "ours-triangle-layout1.gif",
        "ours-triangle-layout1.mp4",
        "ours-goal-layout1.json",
        "fixed-node-triangle-layout2.json",
    } <= names
    results = json.loads((out / "experiment.json").read_text())["results"]
    assert set(results) == {"Ours", "Fixed NODE"} and len(results["Ours"]) == 6
    for cells in results.values():
        assert all(c["failed"] == 0 and c["episodes"] == 16 for c in cells.values())
        assert all(c["mean_cm"] < (3.0 if k.endswith("goal") else 20.0) for k, c in cells.items())
    # the shipped models plan: Ours tracks both paths better than the Fixed NODE on layout 1 (docs/sphero.md)
    for task in ("circle", "triangle"):
        assert results["Ours"][f"layout1/{task}"]["mean_cm"] < results["Fixed NODE"][f"layout1/{task}"]["mean_cm"]
    video = video_facts(out / "ours-triangle-layout1.mp4")  # the demo's video: 10 s
    assert video["codec"] == "h264" and video["seconds"] == pytest.approx(10.0, rel=0.02) and video["spread"] > 5


def test_experiment_command_runs_the_named_rows_at_a_toy_size(tmp_path, capsys):
    out = tmp_path / "exp"
    toy = ["--set", "mppi.num_samples=16", "--set", "task.duration=1.0", "--set", "task.starts_per_seed=2"]
    assert main(["experiment", "--robot", "sphero", "--device", "cpu", "--out", str(out),
                 "--rows", "Fixed NODE,Oracle MPPI", *toy]) == 0  # fmt: skip
    text = capsys.readouterr().out
    saved = json.loads((out / "experiment.json").read_text())
    assert list(saved["results"]) == ["Fixed NODE", "Oracle MPPI"]  # the robot's row order
    assert all(
        len(cells) == 6 and all(c["episodes"] == 2 for c in cells.values()) for cells in saved["results"].values()
    )
    assert "| Fixed NODE, paper |" in text and (out / "trajectories-layout2.png").exists()
    # the same cell through eval: the experiment runs what eval runs
    report = tmp_path / "eval.json"
    assert main(["eval", "--robot", "sphero", "--device", "cpu", "--controller", "mppi-oracle", "--task", "circle",
                 "--floor", "layout2", "--json", str(report), *toy]) == 0  # fmt: skip
    cell = saved["results"]["Oracle MPPI"]["layout2/circle"]
    metric = cell["metric"]
    assert cell["mean_cm"] == pytest.approx(100 * json.loads(report.read_text())[f"{metric}_mean_m"], rel=1e-12)
    capsys.readouterr()
    assert main(["experiment", "--robot", "sphero", "--device", "cpu", "--out", str(tmp_path / "b"),
                 "--pre-roll", "5"]) == 2  # fmt: skip
    assert "--pre-roll: the sphero experiment does not take it" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_collect_and_train_from_the_cli(tmp_path, capsys):
    assert (
        main(
            [
                "collect",
                "--robot",
                "sphero",
                "--floor",
                "mu:0.2-1.0",
                "--worlds",
                "16",
                "--trajectories",
                "16",
                "--steps",
                "20",
                "--device",
                "cpu",
                "--out",
                str(tmp_path / "d"),
                "--quiet",
            ]
        )
        == 0
    )
    assert "320 transitions" in capsys.readouterr().out
    manifest = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert manifest["robot"] == "sphero" and manifest["context"] == "mu:0.2-1.0"
    assert (
        main(
            [
                "train",
                "--robot",
                "sphero",
                "--phase",
                "1",
                "--data",
                str(tmp_path / "d"),
                "--out",
                str(tmp_path / "p1"),
                "--quiet",
                "--set",
                "phase1.epochs=1",
                "--set",
                "phase1.batches_per_epoch=2",
                "--set",
                "phase1.curriculum=[[0, 1]]",
            ]
        )
        == 0
    )
    assert json.loads((tmp_path / "p1" / "model.json").read_text())["robot"] == "sphero"
    assert (
        main(
            [
                "train",
                "--robot",
                "quadrotor",
                "--phase",
                "1",
                "--data",
                str(tmp_path / "d"),
                "--out",
                str(tmp_path / "p9"),
            ]
        )
        == 2
    )
    assert "the dataset" in capsys.readouterr().err and not (tmp_path / "p9").exists()


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["eval", "--robot", "sphero", "--task", "hover", "--json", "x.json"],
            "--task 'hover': unknown task; expected one of goal, circle, triangle",
        ),
        (["eval", "--robot", "sphero", "--floor", "ice", "--json", "x.json"], "--floor 'ice': unknown floor"),
        (
            ["eval", "--robot", "sphero", "--controller", "pid", "--json", "x.json"],
            "--controller 'pid': unknown controller; expected one of mppi-oracle",
        ),
        (
            ["eval", "--robot", "submarine", "--json", "x.json"],
            "--robot 'submarine': unknown robot; expected one of quadrotor, push, sphero",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []
