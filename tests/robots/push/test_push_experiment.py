"""The pushing experiment end to end on tiny models trained here: every (method, condition) cell with
its JSON, the table beside the paper's values, the compute and sample columns, the obstacle case and
the pictures; the summary against the paper's claim."""

from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from wpcanode.cli import main
from wpcanode.robot import get_robot
from wpcanode.robots.push.experiment import PAPER, ROWS, run_experiment, slug, summary_lines
from wpcanode.robots.push.scene import CONDITIONS

TINY = [
    "model.hidden=[16, 16]",
    "model.latent_dim=2",
    "model.encoder_hidden=[8]",
    "model.adaptive_channels=8",
    "model.adaptive_hidden=[8]",
    "model.history=4",
    "model.adaptive_kernels=[2, 2, 1]",
    "phase1.epochs=1",
    "phase1.batches_per_epoch=3",
    "phase1.batch_size=64",
    "phase1.curriculum=[[0, 1]]",
    "phase2.epochs=1",
    "phase2.batches_per_epoch=3",
    "phase2.batch_size=64",
]


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    """Phase 1 on random pushes, Phase 2 on them and on MPPI rollouts of the Phase 1 model (the paper's
    Phase 2 data), then the experiment with two trials per cell and two pushes per trial."""
    from wpcanode.collect import collect
    from wpcanode.learning.train_job import run_training

    robot = get_robot("push")
    root = tmp_path_factory.mktemp("push-experiment")
    scene = robot.load_scene(overrides=["task.pushes=2", "task.starts_per_seed=2", "mppi.num_samples=16"])
    collect(scene, root / "d1", worlds=16, trajectories=16, steps=6, device="cpu", progress=False)
    s1 = run_training(1, str(root / "d1"), str(root / "models" / "phase1"), "push", TINY, echo=lambda *_: None)
    collect(
        scene,
        root / "d2",
        worlds=4,
        trajectories=4,
        steps=6,
        device="cpu",
        progress=False,
        policy="mppi",
        epsilon=0.1,
        model=str(root / "models" / "phase1"),
    )
    s2 = run_training(
        2,
        [str(root / "d1"), str(root / "d2")],  # the shipped recipe: Phase 2 on both
        str(root / "models" / "phase2"),
        "push",
        TINY,
        init=str(root / "models" / "phase1"),
        echo=lambda *_: None,
    )
    out = root / "out"
    lines = []
    r = run_experiment(robot, scene, root / "models", out, device="cpu", log=lines.append)
    return out, r, s1, s2, lines


def test_the_experiment_command_writes_the_same_table(experiment, tmp_path):
    """`wpcanode experiment --robot push` on the same models and scene: the same episodes, digit for digit;
    --resume, which the pushing table does not take, is refused before anything is written."""
    out, r, _, _, _ = experiment
    overrides = ["--set", "task.pushes=2", "--set", "task.starts_per_seed=2", "--set", "mppi.num_samples=16"]
    models = out.parent / "models"
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        code = main(["experiment", "--robot", "push", "--device", "cpu", "--models", str(models), "--out",
                     str(tmp_path / "cli"), "--rows", "Ours", *overrides])  # fmt: skip
    assert code == 0
    saved = json.loads((tmp_path / "cli" / "experiment.json").read_text())
    assert list(saved["results"]) == ["Ours"]
    for condition, c in r["results"]["Ours"].items():
        assert saved["results"]["Ours"][condition]["episode_cm"] == c["episode_cm"]
    assert "| Ours |" in (tmp_path / "cli" / "experiment.md").read_text() and "| Ours |" in text.getvalue()
    assert main(["experiment", "--robot", "push", "--device", "cpu", "--models", str(models), "--out",
                 str(tmp_path / "again"), "--resume"]) == 2  # fmt: skip
    assert not (tmp_path / "again").exists()


def test_every_cell_is_measured_and_written(experiment):
    out, r, _, _, lines = experiment
    assert list(r["results"]) == [name for name, _, _ in ROWS]
    for name, cells in r["results"].items():
        assert list(cells) == list(CONDITIONS)
        for condition, c in cells.items():
            assert c["trials"] == 2 and len(c["episode_cm"]) == 2
            assert np.isclose(c["mean_cm"], np.mean(c["episode_cm"]), atol=1e-4)
            assert np.isclose(c["std_cm"], np.std(c["episode_cm"]), atol=1e-4)
            # the minimum over the episode is at most its final distance
            assert c["mean_cm"] <= c["final_cm"] + 1e-4
            cell = json.loads((out / f"{slug(name)}-{condition}.json").read_text())
            assert cell["context"] == condition and cell["episodes"] == 2
    assert len(lines) == len(ROWS) * len(CONDITIONS) + 1


def test_the_sample_column_counts_both_phases(experiment):
    _, r, s1, s2, _ = experiment
    assert s1["training_transitions"] == 16 * 6
    # Phase 2 trained on both datasets; Phase 1's is counted once
    assert s2["data_transitions"] == s2["training_transitions"] == 16 * 6 + 4 * 6
    assert r["extras"]["Ours"]["samples"] == s2["training_transitions"]
    assert r["extras"]["Fixed NODE"]["samples"] == s1["training_transitions"]
    for x in r["extras"].values():
        assert x["compute_ms"] > 0 and x["compute_std_ms"] >= 0


def test_table_obstacle_and_pictures(experiment):
    out, r, _, _, _ = experiment
    md = (out / "experiment.md").read_text()
    for name in ("Ours", "Fixed NODE", "RMA"):
        assert all(v in md for v in PAPER[name]["conditions"])
    ob = r["obstacle"]
    assert ob["trials"] == 2 and 0 <= ob["hits"] <= 2 and np.isfinite(ob["min_clearance_cm"])
    assert f"obstacle hit in {ob['hits']} of 2 trials" in md
    for png in ("trajectories.png", "trajectories-obstacle.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((out / "experiment.json").read_text())
    assert saved["trials_per_cell"] == 2 and saved["results"]["Ours"]["training"] == r["results"]["Ours"]["training"]


def test_summary_names_the_conditions_against_the_claim():
    def cells(values):
        return {c: {"mean_cm": v} for c, v in zip(CONDITIONS, values)}

    lines = summary_lines({"Ours": cells([1, 1, 1, 1, 1]), "Fixed NODE": cells([2, 0.5, 2, 0.5, 2])})
    assert lines[0].startswith("Ours better than Fixed NODE in 3 of 5 conditions (training, extreme, disturbance)")
    assert lines[1] == "not better where the paper is: moderate, time_varying"


def test_datasets_train_together_only_when_they_match(experiment, tmp_path):
    from wpcanode.collect import collect
    from wpcanode.core.config import ConfigError
    from wpcanode.learning.train_job import run_training

    out = experiment[0]
    root = out.parent
    scene = get_robot("push").load_scene(overrides=["task.pushes=3"])
    collect(scene, tmp_path / "short", worlds=2, trajectories=2, steps=4, device="cpu", progress=False)
    with pytest.raises(ConfigError, match="4 steps per trajectory; expected 6"):
        run_training(1, [str(root / "d1"), str(tmp_path / "short")], str(tmp_path / "p"), "push", TINY)
    with pytest.raises(ConfigError, match="--data: expected at least one dataset directory"):
        run_training(1, [], str(tmp_path / "p"), "push", TINY)
    assert not (tmp_path / "p").exists()
