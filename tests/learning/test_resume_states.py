"""Resume states as untrusted input (issue 39, item 2): an interrupted collect's progress.json and an
interrupted training run's state.json, edited as a careless or hostile user would, are refused by
--resume with one line naming the field (and that removing the state starts again); nothing outside
the stage is read or removed, nothing incomplete or duplicated is written as complete. Before: a
shard name read a system file and deleted the real shard, an edited counter or a shard listed twice
wrote an incomplete dataset with exit 0, a NaN state marked stopped wrote a NaN checkpoint, and many
edits ended in a traceback. The untouched states resume to the uninterrupted result."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from conftest import RESUME_COLLECT, RESUME_TRAIN, small_shards
from safetensors.torch import load_file, save_file

from wpcanode.collect import collect
from wpcanode.core.config import UserError
from wpcanode.core.fileio import sha256_file
from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.learning.dataset import load_dataset, read_manifest
from wpcanode.learning.train_job import run_training


def stage_copy(resume_states, job: str, tmp_path):
    """A copy of ``job``'s interrupted stage beside a fresh output path; returns (out, stage)."""
    stage = tmp_path / f".{job}.resume"
    shutil.copytree(resume_states / f".{job}.resume", stage)
    return tmp_path / job, stage


def edit_json(path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def resume_collect(scene, out):
    return collect(small_shards(scene), out, **RESUME_COLLECT, resume=True)


def resume_train(resume_states, out):
    return run_training(1, str(resume_states / "collect_ref"), str(out), "quadrotor-small", RESUME_TRAIN,
                        echo=lambda *_: None, resume=True)  # fmt: skip


def test_untouched_states_resume_to_the_uninterrupted_result(resume_states, scene, tmp_path):
    out, _ = stage_copy(resume_states, "collect", tmp_path)
    resume_collect(scene, out)
    ref = read_manifest(resume_states / "collect_ref")
    assert [s["sha256"] for s in read_manifest(out)["shards"]] == [s["sha256"] for s in ref["shards"]]
    out, _ = stage_copy(resume_states, "train", tmp_path)
    resume_train(resume_states, out)
    run_training(1, str(resume_states / "collect_ref"), str(tmp_path / "ref"), "quadrotor-small", RESUME_TRAIN,
                 echo=lambda *_: None)  # fmt: skip

    def rows(run):  # every epoch's losses, the wall times aside
        lines = (run / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(line).items() if k != "epoch_time_s"} for line in lines]

    assert len(rows(out)) == 4 and rows(out) == rows(tmp_path / "ref")
    resumed, reference = load_checkpoint(out)[0].state_dict(), load_checkpoint(tmp_path / "ref")[0].state_dict()
    for key in reference:
        torch.testing.assert_close(resumed[key], reference[key], rtol=0, atol=0, msg=key)


def _shard(doc, **values):
    doc["shards"][0].update(values)


def _truncate_and_rehash(stage):
    """The first shard cut to half its bytes, its hash in progress.json fixed to match."""
    shard = stage / "shard-00000.safetensors"
    shard.write_bytes(shard.read_bytes()[: shard.stat().st_size // 2])
    edit_json(stage / "progress.json", lambda d: _shard(d, sha256=sha256_file(shard)))


def _copy_as_second(stage):
    """Shard 0's bytes as shard 1 too, with its hash and trajectory ids: a shard listed twice."""
    shutil.copy(stage / "shard-00000.safetensors", stage / "shard-00001.safetensors")
    edit_json(
        stage / "progress.json",
        lambda d: d["shards"].__setitem__(1, {**d["shards"][0], "file": "shard-00001.safetensors"}),
    )


COLLECT_EDITS = {
    "shard outside the stage": (lambda d: _shard(d, file="../../../../etc/hostname"), "shards\\[0\\]: file = "),
    "absolute shard": (lambda d: _shard(d, file="/etc/hostname"), "shards\\[0\\]: file = "),
    "shard listed twice": (lambda d: d["shards"].__setitem__(1, d["shards"][0]), "shards\\[1\\]: file = "),
    "shard count past next_round": (lambda d: d["shards"].append(d["shards"][1]), "shards\\[2\\]: file = "),
    "next_round past the shards": (lambda d: d.__setitem__("next_round", 3), "the shards hold 40 transitions"),
    "next_round before the shards": (
        lambda d: d.__setitem__("next_round", 1),
        "shards\\[1\\]: trajectories 2-3 in 20 transitions; expected whole trajectories of 10 steps, in order, below 2",
    ),
    "next_round past the end": (
        lambda d: d.__setitem__("next_round", 10**9),
        "next_round = 1000000000; expected an integer in",
    ),
    "next_round a string": (lambda d: d.__setitem__("next_round", "2"), "next_round = '2'"),
    "transitions edited": (
        lambda d: _shard(d, transitions=30),
        "expected i32\\[30\\]|expected int64\\[30\\]|is float32",
    ),
    "transitions not whole trajectories": (
        lambda d: _shard(d, transitions=15),
        "0-1 in 15 transitions; expected whole trajectories",
    ),
    "trajectory ids edited": (lambda d: _shard(d, first_trajectory=1), "trajectory ids 0-1; expected 1-1"),
    "dropped negative": (lambda d: d.__setitem__("dropped", -1), "dropped = -1"),
    "dropped past done": (lambda d: d.__setitem__("dropped", 8), "dropped = 8; expected at most the 4"),
    "noise counters": (lambda d: d.__setitem__("noise_counters", [3]), "noise_counters = \\[3\\]"),
    "pid": (lambda d: d.__setitem__("pid", None), "pid = None"),
    "wall time": (lambda d: d.__setitem__("collect_wall_time_s", -1.0), "collect_wall_time_s = -1.0"),
    "shards a table": (lambda d: d.__setitem__("shards", {"a": 1}), "shards = {'a': 1}"),
    "not a table": (lambda d: d.clear(), "another request"),
    "hash changed": (lambda d: _shard(d, sha256="0" * 64), "sha256 differs from the one recorded"),
}


@pytest.mark.parametrize("edit, message", COLLECT_EDITS.values(), ids=COLLECT_EDITS.keys())
def test_an_edited_collect_state_is_refused(resume_states, scene, tmp_path, edit, message):
    out, stage = stage_copy(resume_states, "collect", tmp_path)
    edit_json(stage / "progress.json", edit)
    before = sorted(p.name for p in stage.iterdir())
    with pytest.raises(UserError, match=message) as err:
        resume_collect(scene, out)
    assert "\n" not in str(err.value) and not out.exists()
    if "another request" not in message:
        assert f"remove {stage} to start again" in str(err.value)
    assert sorted(p.name for p in stage.iterdir()) == before  # nothing removed: not the real shards either


@pytest.mark.parametrize(
    "damage, message",
    [
        (_truncate_and_rehash, "not a readable safetensors file"),
        (_copy_as_second, "shards\\[1\\]: first_trajectory = 0"),
        (lambda s: (s / "shard-00001.safetensors").unlink(), "missing or not a regular file"),
        (
            lambda s: (
                (s / "shard-00001.safetensors").unlink(),
                (s / "shard-00001.safetensors").symlink_to("/dev/zero"),
            ),
            "missing or not a regular file",
        ),
        (lambda s: (s / "progress.json").write_text('{"fingerprint": '), "not valid JSON"),
    ],
    ids=["truncated with its hash fixed", "a shard's bytes twice", "shard removed", "shard a link", "truncated json"],
)
def test_a_damaged_collect_stage_is_refused(resume_states, scene, tmp_path, damage, message):
    out, stage = stage_copy(resume_states, "collect", tmp_path)
    damage(stage)
    with pytest.raises(UserError, match=message) as err:
        resume_collect(scene, out)
    assert "\n" not in str(err.value) and not out.exists()


def _rows(d, **values):
    d["history"][-1].update(values)


def _retensor(stage, change):
    """state.json's tensor file rewritten by ``change`` (a dict of tensors, edited in place), its hash fixed."""
    meta = json.loads((stage / "state.json").read_text())
    path = stage / meta["tensors"]
    tensors = load_file(str(path))
    change(tensors)
    save_file(tensors, str(path))
    edit_json(stage / "state.json", lambda d: d.__setitem__("tensors_sha256", sha256_file(path)))


def _nan_model(t):
    name = next(k for k in t if k.startswith("model.") and t[k].is_floating_point())
    t[name] = torch.full_like(t[name], float("nan"))


TRAIN_EDITS = {
    "tensor file outside the stage": (lambda d: d.__setitem__("tensors", "../../../../etc/hostname"), "tensors = "),
    "tensor file of another epoch": (lambda d: d.__setitem__("tensors", "state-1.safetensors"), "tensors = "),
    "epoch past the end": (lambda d: _rows(d, epoch=99), "history\\[1\\].epoch = 99; expected 1"),
    "history past the end": (
        lambda d: d["history"].extend([d["history"][0]] * 4),
        "history holds 6 epochs; expected at most",
    ),
    "history row twice": (lambda d: d["history"].append(d["history"][1]), "history\\[2\\].epoch = 1; expected 2"),
    "horizon edited": (lambda d: _rows(d, horizon=2), "history\\[1\\].horizon = 2; expected 1"),
    "lr edited": (lambda d: _rows(d, lr=1.0), "history\\[1\\].lr = 1.0"),
    "loss not a number": (lambda d: _rows(d, val_loss="x"), "history\\[1\\]: val_loss = 'x'"),
    "phase edited": (lambda d: _rows(d, phase=2), "history\\[1\\]: phase = 2; expected 1"),
    "marked stopped": (lambda d: d.__setitem__("stopped", True), "stopped = True; expected False"),
    "since_best edited": (lambda d: d.__setitem__("since_best", 5), "since_best = 5; expected 0"),
    "best edited": (lambda d: d.__setitem__("best", 0.5), "best = 0.5; expected None"),
    "has_best edited": (lambda d: d.__setitem__("has_best", True), "has_best = True; expected False"),
    "hash edited": (lambda d: d.__setitem__("tensors_sha256", "0" * 64), "changed since it was written"),
    "weight decay edited": (lambda d: d["param_groups"][0].__setitem__("weight_decay", 7.0), "param_groups differ"),
    "optimizer state listed twice": (
        lambda d: d.__setitem__("optimizer_state", [0, 0]),
        "optimizer_state = \\[0, 0\\]",
    ),
    "optimizer state past the parameters": (lambda d: d.__setitem__("optimizer_state", [10**6]), "optimizer_state = "),
    "history a string": (lambda d: d.__setitem__("history", "all"), "history = 'all'"),
    "fingerprint": (lambda d: d.pop("fingerprint"), "another training run"),
}


@pytest.mark.parametrize("edit, message", TRAIN_EDITS.values(), ids=TRAIN_EDITS.keys())
def test_an_edited_training_state_is_refused(resume_states, tmp_path, edit, message):
    out, stage = stage_copy(resume_states, "train", tmp_path)
    edit_json(stage / "state.json", edit)
    with pytest.raises(UserError, match=message) as err:
        resume_train(resume_states, out)
    assert "\n" not in str(err.value) and not out.exists()


@pytest.mark.parametrize(
    "change, message",
    [
        (_nan_model, "non-finite values; expected"),
        (lambda t: t.__setitem__("rng", t["rng"][:10]), "rng is not a generator state"),
        (lambda t: t.pop(next(k for k in t if k.startswith("model."))), "the model tensors differ"),
        (lambda t: t.__setitem__("opt.0.exp_avg", torch.zeros(3)), "opt.0.exp_avg is \\[3\\]"),
        (lambda t: t.__setitem__("opt.99.exp_avg", torch.zeros(3)), "opt.99.exp_avg: a tensor of no listed parameter"),
    ],
    ids=["NaN weights", "rng cut", "a weight missing", "moment of the wrong shape", "moment of no parameter"],
)
def test_edited_training_tensors_are_refused(resume_states, tmp_path, change, message):
    out, stage = stage_copy(resume_states, "train", tmp_path)
    _retensor(stage, change)
    with pytest.raises(UserError, match=message) as err:
        resume_train(resume_states, out)
    assert "\n" not in str(err.value) and not out.exists()


def test_the_cli_answers_a_damaged_state_with_one_line(resume_states, tmp_path, capsys):
    from wpcanode.cli import main

    out, stage = stage_copy(resume_states, "train", tmp_path)
    edit_json(stage / "state.json", lambda d: d.__setitem__("stopped", True))
    sets = [a for o in RESUME_TRAIN for a in ("--set", o)]
    args = ["train", "--phase", "1", "--data", str(resume_states / "collect_ref"), "--out", str(out), "--config",
            "quadrotor-small", "--device", "cpu", "--quiet", "--resume", *sets]  # fmt: skip
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "stopped = True" in err[0] and "Traceback" not in err[0]
    assert load_dataset(resume_states / "collect_ref")  # the data were never touched
