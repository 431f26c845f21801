"""The command line, end to end on the CPU device: demo, eval, collect, render, bench, bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import video_facts

from wpcanode.cli import main
from wpcanode.core.config import ConfigError

EVAL_KEYS = {"scene", "task", "wind", "controller", "episodes", "rmse_mean_m", "rmse_std_m", "rmse_episode_m"}


def test_eval_pid_reaches_and_holds_the_goal_in_the_sinusoid_wind(tmp_path, capsys):
    out = tmp_path / "pid.json"
    assert (
        main(
            [
                "eval",
                "--scene",
                "quadrotor",
                "--task",
                "goal",
                "--wind",
                "sinusoid",
                "--controller",
                "pid",
                "--json",
                str(out),
                "--device",
                "cpu",
                "--png",
                str(tmp_path / "pid.png"),
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    assert EVAL_KEYS <= set(r)
    assert r["episodes"] == 8 and len(r["rmse_episode_m"]) == 8 and r["failed_episodes"] == 0
    assert r["rmse_mean_m"] < 0.05  # from 0.35 m away to a few cm while the wind swings 1 to 2 N
    assert r["rmse_mean_m"] < 0.5 * r["rmse_whole_mean_m"]
    assert (tmp_path / "pid.png").stat().st_size > 10_000
    assert "RMSE over the final 1 s" in capsys.readouterr().out


def test_eval_mppi_oracle_closed_loop(tmp_path):
    """One closed-loop condition with MPPI through the true simulator (small K for the CPU)."""
    out = tmp_path / "mppi.json"
    assert (
        main(
            [
                "eval",
                "--task",
                "goal",
                "--wind",
                "sinusoid",
                "--controller",
                "mppi-oracle",
                "--device",
                "cpu",
                "--set",
                "mppi.num_samples=64",
                "--set",
                "mppi.horizon=20",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    assert r["controller"] == "mppi-oracle" and r["failed_episodes"] == 0
    assert r["rmse_mean_m"] < 0.05


def test_eval_json_metrics_match_the_recorded_rollout(scene):
    """The device-side RMSE accumulator against numpy over the recorded trajectories."""
    from wpcanode.evaluate import evaluate

    r, ro = evaluate(scene, "circle", "fan", seeds=2, device="cpu", record=True)
    err2 = np.sum((ro.states[1:, :, :3] - ro.reference[1:]) ** 2, axis=-1)
    final = np.sqrt(err2[-int(round(scene.task.final_window / scene.simulation.dt)) :].mean(axis=0))
    np.testing.assert_allclose(r["rmse_episode_m"], final, rtol=1e-4)
    np.testing.assert_allclose(r["rmse_whole_episode_m"], np.sqrt(err2.mean(axis=0)), rtol=1e-4)
    assert r["episodes"] == 16


def test_demo_writes_the_table_plots_and_usd(tmp_path, capsys):
    assert main(["demo", "--device", "cpu", "--out", str(tmp_path / "demo")]) == 0
    text = capsys.readouterr().out
    assert "phase2      goal    sinusoid" in text and "pid         circle  fan" in text
    names = {p.name for p in (tmp_path / "demo").iterdir()}
    assert {
        "summary.json",
        "phase2-goal-sinusoid.png",
        "phase1-circle-fan.json",
        "pid-circle-fan.json",
        "phase2-circle-sinusoid.usda",
        "phase2-circle-sinusoid.mp4",
    } <= names
    video = video_facts(tmp_path / "demo" / "phase2-circle-sinusoid.mp4")  # 10 s of the 5 s episode's 84 frames
    assert video["codec"] == "h264" and video["frames"] == 84 and video["seconds"] == pytest.approx(10.0, rel=0.02)
    assert video["spread"] > 5
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    rows = {(r["label"], r["task"], r["wind"]): r for r in summary["results"]}
    assert all(r["rmse_mean_m"] < 0.05 for (label, _, _), r in rows.items() if label == "pid")
    # the shipped learned model at the demo's K = 128, H = 30: Phase 1 and Phase 2 fly every condition (no
    # episode above the paper's 0.2 m or out of the arena) and Phase 1 holds the goal
    assert summary["num_samples"] == 128 and summary["horizon"] == 30
    assert all(r["failed_episodes"] == 0 for (label, _, _), r in rows.items() if label != "pid")
    assert (
        rows[("phase1", "goal", "sinusoid")]["rmse_mean_m"] < 0.1
        and rows[("phase1", "circle", "fan")]["rmse_mean_m"] < 0.15
    )
    assert all(r["model"].endswith(("phase1", "phase2")) for (label, _, _), r in rows.items() if label != "pid")


def test_render_writes_time_sampled_usd(tmp_path):
    from pxr import Usd, UsdGeom

    usd = tmp_path / "r.usda"
    assert (
        main(
            [
                "render",
                "--task",
                "circle",
                "--wind",
                "fan",
                "--device",
                "cpu",
                "--usd",
                str(usd),
                "--png",
                str(tmp_path / "r.png"),
            ]
        )
        == 0
    )
    stage = Usd.Stage.Open(str(usd))
    assert UsdGeom.GetStageUpAxis(stage) == "Z" and stage.GetEndTimeCode() == 250
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/World/quadrotor_000"))
    ops = xf.GetOrderedXformOps()
    assert len(ops[0].GetTimeSamples()) == 251
    p0, p1 = ops[0].Get(0), ops[0].Get(250)
    assert (p0[0], p0[1], p0[2]) == pytest.approx((-0.2, -0.2, -0.2), abs=1e-6) and abs(p1[2]) < 0.05


def test_collect_cli(tmp_path, capsys):
    out = tmp_path / "d"
    assert (
        main(
            [
                "collect",
                "--scene",
                "quadrotor",
                "--worlds",
                "8",
                "--steps",
                "50",
                "--trajectories",
                "12",
                "--wind",
                "train",
                "--out",
                str(out),
                "--seed",
                "1",
                "--device",
                "cpu",
                "--quiet",
            ]
        )
        == 0
    )
    assert "600 transitions" in capsys.readouterr().out
    assert json.loads((out / "manifest.json").read_text())["transitions"] == 600


def test_bench_sim_cpu(tmp_path):
    out = tmp_path / "bench.json"
    assert main(["bench", "sim", "--device", "cpu", "--worlds", "8,64", "--min-time", "0.05", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert [row["worlds"] for row in r["results"]] == [8, 64]
    assert all(row["warp_eager_substeps_per_s"] > 0 and row["speedup_vs_torch"] > 0 for row in r["results"])
    assert r["device"] == "cpu" and r["substeps_per_control_step"] == 10


def test_bench_mppi_cpu(tmp_path):
    out = tmp_path / "bench.json"
    assert (
        main(
            [
                "bench",
                "mppi",
                "--device",
                "cpu",
                "--cases",
                "1x16x4,2x8x3",
                "--hidden",
                "16,16",
                "--min-time",
                "0.01",
                "--precisions",
                "fp32,fp16",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    assert [(row["envs"], row["samples"], row["horizon"]) for row in r["results"]] == [(1, 16, 4), (2, 8, 3)]
    for row in r["results"]:
        assert row["node_evals_per_step"] == row["envs"] * row["samples"] * row["horizon"]
        # fp16 against fp32 with the same noise: costs near, not equal (half-precision weights and inputs)
        acc = row["accuracy_fp16"]
        assert 0 < acc["cost_rel_error_median"] <= acc["cost_rel_error_max"] < 0.05
        assert row["first_call_s_fp32"] > 0 and row["first_call_s_fp16"] > 0
        names = ("warp_eager_fp32_auto", "warp_eager_fp16_auto", "warp_eager_fp32_torch_rollouts", "torch_eager_fp32")
        for name in (*names, "pytorch_mppi"):
            assert row[f"{name}_ms_per_step"] > 0
            assert row[f"{name}_node_evals_per_s"] == pytest.approx(
                row["node_evals_per_step"] / (row[f"{name}_ms_per_step"] * 1e-3)
            )
        # the best of the planner's own rows, the CPU planner as it runs (torch rollouts) among them
        best = min(row[f"{n}_ms_per_step"] for n in names[:3])
        assert row["warp_best_ms_per_step"] == pytest.approx(best)
        assert row["speedup_vs_pytorch_mppi"] == pytest.approx(row["pytorch_mppi_ms_per_step"] / best)
    assert r["model"]["state_net_hidden"] == [16, 16]


@pytest.mark.parametrize(
    "argv, message",
    [
        (["eval", "--task", "hover", "--json", "x.json"], "--task 'hover': unknown task; expected one of goal, circle"),
        (["eval", "--wind", "storm", "--json", "x.json"], "--wind 'storm': unknown wind"),
        (["eval", "--seeds", "0", "--json", "x.json"], "--seeds 0: expected an integer >= 1"),
        (  # a seed of 2^32 once gave the bytes of seed 0
            ["collect", "--worlds", "2", "--trajectories", "2", "--out", "d", "--seed", "4294967296"],
            "argument --seed: expected an integer seed in [0, 2147483647], got '4294967296'",
        ),
        (["eval", "--set", "mppi.seed=-3", "--json", "x.json"], "mppi.seed = -3: expected an integer seed in [0, "),
        (  # size bounds before allocating or looping
            ["train-policy", "--method", "datt", "--out", "p", "--env-steps", "1e300"],
            "--env-steps 1e+300: expected a whole number of steps from 1 to 1e+11",
        ),
        (["train-policy", "--method", "datt", "--out", "p", "--hidden", "100000000"], "expected widths up to 16384"),
        (["eval", "--robot", "sphero", "--floor", "mu:0.1-1e9", "--json", "x.json"], "relative frictions in (0, 100]"),
        (
            ["eval", "--online-lr", "inf", "--json", "x.json"],
            "argument --online-lr: expected a finite number, got 'inf'",
        ),
        (["collect", "--worlds", "0", "--trajectories", "5", "--out", "d"], "--worlds 0: expected an integer >= 1"),
        (["eval", "--set", "vehicle.mass=-2", "--json", "x.json"], "mass = -2: expected a positive number"),
        (["demo", "--horizon", "0"], "mppi.horizon = 0: expected a positive number"),
        (
            ["render", "--task", "goal"],
            "render: expected --usd OUT.usda, --png OUT.png, --gif OUT.gif, --mp4 OUT.mp4 and/or --view OUT.rrd",
        ),
        (
            ["eval", "--view", "out.mp4", "--json", "x.json"],
            "--view 'out.mp4': expected a recording path ending in .rrd",
        ),
        (
            ["eval", "--view", "v.rrd", "--view-every", "0", "--json", "x.json"],
            "--view-every 0: expected an integer >= 1",
        ),
        (["eval", "--view", "v.rrd", "--graph", "--json", "x.json"], "--view: the viewer reads every step on the host"),
        (["render", "--task", "goal", "--mp4", "out.gif"], "--mp4 out.gif: expected a path ending in .mp4"),
        (
            ["bench", "mppi", "--cases", "1x0x40", "--json", "x.json"],
            "--cases '1x0x40': expected comma-separated ExKxH triples",
        ),
        (
            ["bench", "mppi", "--variants", "32:fast", "--json", "x.json"],
            "--variants '32:fast': expected ROWS:THREADS:preload or ROWS:THREADS:per_layer",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and err.startswith("wpcanode ")
    assert list(tmp_path.iterdir()) == []  # nothing written


def test_console_script_is_installed():
    r = subprocess.run([sys.executable, "-m", "wpcanode.cli", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "demo" in r.stdout and "collect" in r.stdout


def small_overrides() -> list[str]:
    # the paper's Phase 2 latent (h, capturable) and the fused rollouts, last (the tests drop it for torch rollouts)
    return ["mppi.num_samples=16", "mppi.horizon=5", "task.duration=0.3", "task.final_window=0.1",
            "mppi.latent_estimate=module", "mppi.rollouts=warp"]  # fmt: skip


@pytest.mark.parametrize("phase", [1, 2])
def test_eval_learned_mppi_runs_a_closed_loop(phase, tmp_path_factory, scene):
    """One short closed loop with a (briefly) trained checkpoint: Phase 1 plans with the privileged
    latent, Phase 2 with the adaptive module over the device-side history. Runs, not performance."""
    from wpcanode.collect import collect
    from wpcanode.learning.train_job import run_training

    root = tmp_path_factory.mktemp(f"learned{phase}")
    collect(scene, root / "d", worlds=64, trajectories=64, device="cpu", progress=False)
    over = [
        "phase1.epochs=1",
        "phase1.batches_per_epoch=5",
        "phase1.curriculum=[[0, 1]]",
        "phase2.epochs=1",
        "phase2.batches_per_epoch=5",
    ]
    run_training(1, str(root / "d"), str(root / "p1"), "quadrotor-small", over, echo=lambda *_: None)
    if phase == 2:
        run_training(
            2, str(root / "d"), str(root / "p2"), "quadrotor-small", over, init=str(root / "p1"), echo=lambda *_: None
        )
    out = root / "eval.json"
    assert (
        main(
            [
                "eval",
                "--task",
                "goal",
                "--wind",
                "sinusoid",
                "--controller",
                "mppi",
                "--model",
                str(root / f"p{phase}"),
                "--device",
                "cpu",
                "--set",
                "mppi.num_samples=16",
                "--set",
                "mppi.horizon=5",
                "--set",
                "task.duration=0.3",
                "--set",
                "task.final_window=0.1",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    r = json.loads(out.read_text())
    assert r["controller"] == "mppi" and r["model"].endswith(f"p{phase}") and r["episodes"] == 8
    # the learned controller is Warp launches only: its control step captures and replays the same
    from wpcanode.evaluate import evaluate
    from wpcanode.robots.quadrotor.scene import load_scene

    small = load_scene(overrides=small_overrides())
    runs = [
        evaluate(small, "goal", "sinusoid", "mppi", device="cpu", model=str(root / f"p{phase}"), capture=c)[0]
        for c in (False, True)
    ]
    assert runs[0]["rmse_whole_episode_m"] == runs[1]["rmse_whole_episode_m"]
    # torch rollouts (mppi.rollouts = auto on the CPU device) plan the same episodes to float32 rounding
    torch_run = evaluate(
        load_scene(overrides=[o for o in small_overrides() if "rollouts" not in o]),
        "goal",
        "sinusoid",
        "mppi",
        device="cpu",
        model=str(root / f"p{phase}"),
    )[0]
    np.testing.assert_allclose(torch_run["rmse_whole_episode_m"], runs[0]["rmse_whole_episode_m"], rtol=2e-2)
    with pytest.raises(ConfigError, match="--graph: this controller's rollouts run in torch"):
        evaluate(
            load_scene(overrides=small_overrides()[:-1]),
            "goal",
            "sinusoid",
            "mppi",
            device="cpu",
            model=str(root / f"p{phase}"),
            capture=True,
        )
    # online fine-tuning in the loop: every live transition recorded, updates made, the rollouts refreshed
    from wpcanode.learning.checkpoint import load_checkpoint
    from wpcanode.learning.online import OnlineConfig

    for rollouts in ("warp", "torch"):
        sc = load_scene(overrides=[*small_overrides()[:-1], f"mppi.rollouts={rollouts}"])
        r_on, _ = evaluate(
            sc,
            "goal",
            "sinusoid",
            "mppi",
            device="cpu",
            model=str(root / f"p{phase}"),
            online=OnlineConfig(every=5, updates=2),
        )
        on = r_on["online"]
        assert on["updates"] == 3 and on["gradient_steps"] == 6 and 8 * 14 <= on["transitions"] <= 8 * 15, on
        assert np.isfinite(on["last_loss"])
    # the fine-tuned model and its buffer saved; a later run continues from both
    saved = root / f"online-p{phase}"
    first, _ = evaluate(sc, "goal", "sinusoid", "mppi", device="cpu", model=str(root / f"p{phase}"),
                        online=OnlineConfig(every=5, updates=2, save=str(saved)))  # fmt: skip
    _, meta = load_checkpoint(saved)
    _, base = load_checkpoint(root / f"p{phase}")
    assert meta["phase"] == phase and meta["online"]["base_model"] == str(root / f"p{phase}")
    assert meta["action_low"] == base["action_low"] and meta["weights_sha256"] != base["weights_sha256"]
    again, _ = evaluate(sc, "goal", "sinusoid", "mppi", device="cpu", model=str(saved), online=OnlineConfig(every=5))
    n = first["online"]["transitions"]
    assert again["online"]["continued_buffer"] and n < again["online"]["transitions"] <= 2 * n
    assert again["online"]["online_flight_s"] == pytest.approx(again["online"]["transitions"] * sc.dt)
    with pytest.raises(FileExistsError, match="not an empty directory"):
        evaluate(sc, "goal", "sinusoid", "mppi", device="cpu", model=str(saved), online=OnlineConfig(save=str(saved)))
    with pytest.raises(ConfigError, match="--online: expected a learned controller"):
        evaluate(small, "goal", "sinusoid", "pid", device="cpu", online=OnlineConfig())
    assert (
        main(
            [
                "eval",
                "--controller",
                "mppi",
                "--model",
                str(root / f"p{phase}"),
                "--online",
                "--online-epsilon",
                "2",
                "--device",
                "cpu",
                "--json",
                str(root / "x.json"),
            ]
        )
        == 2
    )
    if phase == 1:  # Fixed NODE: z = g(e_0) all episode; the same as z = g(e_k) only while the wind does not change
        ckpt = str(root / "p1")
        for wind, same in (("constant:0.7", True), ("sinusoid", False)):
            fixed, live = (
                evaluate(small, "goal", wind, c, device="cpu", model=ckpt)[0] for c in ("mppi-fixed", "mppi")
            )
            assert (fixed["rmse_whole_episode_m"] == live["rmse_whole_episode_m"]) == same, wind
    else:
        with pytest.raises(ConfigError, match="mppi-fixed: expected a Phase 1 two-phase checkpoint"):
            evaluate(small, "goal", "sinusoid", "mppi-fixed", device="cpu", model=str(root / "p2"))


def test_learned_mppi_needs_a_model(tmp_path, capsys):
    assert main(["eval", "--controller", "mppi", "--device", "cpu", "--json", str(tmp_path / "x.json")]) == 2
    assert "--controller mppi: expected --model CKPT" in capsys.readouterr().err


@pytest.mark.parametrize("controller", ["pid", "mppi-oracle"])
def test_captured_control_step_matches_eager(controller, scene, device):
    """The whole control step (reference, controller, world step, metrics) replayed as one graph
    gives the same episodes as stepping eagerly."""
    from wpcanode.evaluate import evaluate
    from wpcanode.robots.quadrotor.scene import load_scene

    small = load_scene(
        overrides=["mppi.num_samples=16", "mppi.horizon=6", "task.duration=0.4", "task.final_window=0.2"]
    )
    eager, _ = evaluate(small, "circle", "fan", controller, device=device, capture=False)
    graphed, _ = evaluate(small, "circle", "fan", controller, device=device, capture=True)
    assert graphed["rmse_episode_m"] == eager["rmse_episode_m"]
    assert graphed["rmse_whole_episode_m"] == eager["rmse_whole_episode_m"]


def test_captured_learned_control_step_matches_eager(device):
    """`eval --graph` with the shipped Phase 2 model (world substeps, history update, adaptive module,
    MPPI with the fused rollouts, apply) replays the eager episodes exactly, on every device."""
    from pathlib import Path

    from wpcanode.evaluate import evaluate
    from wpcanode.robots.quadrotor.scene import load_scene

    small = load_scene(overrides=[*small_overrides(), "task.duration=0.4", "task.final_window=0.2"])
    model = str(Path(__file__).parents[1] / "scenes" / "quadrotor" / "models" / "phase2")
    eager, _ = evaluate(small, "goal", "sinusoid", "mppi", device=device, model=model, capture=False)
    graphed, _ = evaluate(small, "goal", "sinusoid", "mppi", device=device, model=model, capture=True)
    assert graphed["graph_captured"] and not eager["graph_captured"]
    assert graphed["rmse_episode_m"] == eager["rmse_episode_m"]
    assert graphed["rmse_whole_episode_m"] == eager["rmse_whole_episode_m"]
