"""The pushing robot from the command line: eval of the shipped models in the paper's five conditions
(JSON per condition), the oracle and render on the obstacle task, bad input as one line."""

import json

import pytest
from conftest import video_facts

from wpcanode.cli import main
from wpcanode.robot import get_robot
from wpcanode.robots.push.scene import CONDITIONS

FAST = ["--set", "mppi.num_samples=16", "--set", "task.pushes=3", "--set", "task.starts_per_seed=2"]
MODELS = get_robot("push").scenes_dir() / "models"


@pytest.mark.parametrize("condition", CONDITIONS)
def test_eval_the_shipped_model_in_every_condition(condition, tmp_path, capsys):
    out = tmp_path / f"ours-{condition}.json"
    argv = ["eval", "--robot", "push", "--com", condition, "--controller", "mppi", "--model", str(MODELS / "phase2")]
    assert main([*argv, "--device", "cpu", *FAST, "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["robot"] == "push" and r["com"] == condition == r["context"] and r["controller"] == "mppi"
    assert r["episodes"] == 2 and r["pushes"] == 3 and r["failed_episodes"] == 0
    # three pushes of at most 4 cm each from 81 cm away: progress, and no more than the pushes allow
    for d in r["min_goal_distance_episode_m"]:
        assert 0.81 - 3 * 0.045 < d < 0.81
    assert f"com={condition}" in capsys.readouterr().out


def test_oracle_and_render_on_the_obstacle_task(tmp_path):
    from pxr import Usd

    files = {k: tmp_path / f"r.{k}" for k in ("usda", "png", "gif")}
    argv = ["render", "--robot", "push", "--task", "obstacle", "--com", "moderate", "--device", "cpu", *FAST]
    assert main([*argv, "--usd", str(files["usda"]), "--png", str(files["png"]), "--gif", str(files["gif"])]) == 0
    stage = Usd.Stage.Open(str(files["usda"]))
    assert stage.GetEndTimeCode() == 3
    assert files["png"].stat().st_size > 10_000 and files["gif"].read_bytes()[:3] == b"GIF"


def test_the_usd_animation_puts_the_weight_where_the_condition_has_it(tmp_path):
    """A weight 1.8 cm along the long axis and 2 cm across it: the USD weight at (0.018, 0.02) m in the box frame."""
    from pxr import Usd, UsdGeom

    usd = tmp_path / "r.usda"
    argv = ["render", "--robot", "push", "--com", "com:1.8/2", "--controller", "mppi-oracle", "--device", "cpu", *FAST]
    assert main([*argv, "--usd", str(usd)]) == 0
    stage = Usd.Stage.Open(str(usd))  # held: the prim is valid while its stage lives
    weight = UsdGeom.Xformable(stage.GetPrimAtPath("/World/box_000/weight"))
    offset = weight.GetOrderedXformOps()[0].Get(0)
    assert offset[0] == pytest.approx(0.018, abs=1e-6) and offset[1] == pytest.approx(0.02, abs=1e-6)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--com", "heavy"], "--com 'heavy': unknown"),
        (["--com", "com:9"], "--com 'com:9'"),
        (["--task", "circle"], "--task 'circle': unknown task; expected one of goal, obstacle"),
        (["--controller", "pid"], "--controller 'pid': unknown controller"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["eval", "--robot", "push", *argv, "--device", "cpu", "--json", "x.json"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not (tmp_path / "x.json").exists()


def test_demo_prints_the_five_conditions_with_the_shipped_models(tmp_path, capsys, monkeypatch):
    import wpcanode.robots.push.demo as demo
    from wpcanode.robots.push.robot import PushRobot

    # a tiny setting: 1 trial per cell (the demo's: 4), 2 pushes per trial (the scene's: 40)
    monkeypatch.setattr(demo, "DEMO_TRIALS", 1)
    load = PushRobot.load_scene
    monkeypatch.setattr(
        PushRobot, "load_scene", lambda self, name=None, overrides=(): load(self, name, [*overrides, "task.pushes=2"])
    )
    out = tmp_path / "demo"
    assert main(["demo", "--robot", "push", "--device", "cpu", "--samples", "16", "--out", str(out), "--view"]) == 0
    text = capsys.readouterr().out
    assert "| Ours | " in text and "| Fixed NODE, paper | 4.781" in text and "Ours better than Fixed NODE in" in text
    saved = json.loads((out / "experiment.json").read_text())
    assert saved["trials_per_cell"] == 1 and saved["mppi"]["num_samples"] == 16
    assert json.loads((out / "ours-training.json").read_text())["pushes"] == 2
    assert set(saved["results"]["Ours"]) == set(CONDITIONS)
    assert saved["compute_and_samples"]["Ours"]["samples"] == 355000
    assert (out / "trajectories.png").exists() and (out / "trajectories-obstacle.png").exists()
    video = video_facts(out / "ours-moderate.mp4")  # the demo's video: 10 s of the box and pusher from above
    assert video["codec"] == "h264" and video["seconds"] == pytest.approx(10.0, rel=0.02) and video["spread"] > 5
    from wpcanode.viewer import read_recording  # --view: the video's run as a recording too, the pusher in it

    entities = read_recording(out / "ours-moderate.rrd")
    assert entities["/world/bodies/box"]["steps"] == [0, 1, 2] and entities["/world/bodies/pusher"]["steps"] == [0, 1]
    assert entities["/plan/samples"]["steps"] == [0, 1] and "/world/scene/goal" in entities
    assert "/world/scene/obstacle" not in entities  # the post stands in the obstacle task only
