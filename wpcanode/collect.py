"""``wpcanode collect``: transition datasets of any robot's E parallel worlds, random initial states and
random (or on-policy: the oracle MPPI or a learned planner, epsilon-random) actions, fixed-length
trajectories, written in the dataset format of wpcanode.learning.dataset (safetensors shards and a
JSON manifest). A job beside evaluate and training: it uses the planners and the learning layer's
format, which know nothing of it. The dataset directory appears only once complete (built under a
temporary name and renamed); an interrupted run keeps its finished shards for --resume. Under
torchrun each process collects its contiguous share of the trajectory ids into a part directory and
rank 0 merges the parts, in id order, into the dataset."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp
from safetensors.numpy import save_file

from . import __version__
from .core.config import ConfigError, UserError
from .core.distributed import Ranks, restarted
from .core.fileio import (
    alive,
    as_json,
    atomic_write,
    require_new_directory,
    resume_path,
    sha256_file,
    staged_directory,
    write_json,
)
from .core.progress import Progress
from .core.schema import SHA256, TABLE, check_fields, exactly, integer, list_of, number
from .core.seeds import world_seeds
from .kernels import actions as action_kernels
from .kernels.status import FAILED
from .learning.checkpoint import weights_sha256
from .learning.dataset import (
    FORMAT,
    FORMAT_VERSION,
    MANIFEST,
    POLICIES,
    PROGRESS,
    DatasetError,
    check_plausible,
    fields,
    read_manifest,
    read_shard,
)
from .planning.controllers import CONTROLLERS
from .robot import Layout, get_robot


@dataclass(frozen=True)
class Collection:
    """What one collect runs (``collect``'s arguments but the scale-out ones)."""

    scene: Any
    out: Path
    worlds: int
    trajectories: int
    steps: int = 50
    context: str | None = None
    seed: int = 0
    device: str | None = None
    trajectory_offset: int = 0
    progress: bool = True
    policy: str = "random"
    epsilon: float = 0.5
    model: str | None = None


def collect(
    scene,
    out: str | Path,
    worlds: int,
    trajectories: int,
    steps: int = 50,
    context: str | None = None,
    seed: int = 0,
    device: str | None = None,
    trajectory_offset: int = 0,
    progress: bool = True,
    policy: str = "random",
    epsilon: float = 0.5,
    model: str | None = None,
    ranks: Ranks | None = None,
    resume: bool = False,
) -> dict:
    """Collect ``trajectories`` trajectories of ``steps`` transitions of the scene's robot, ``worlds``
    at a time, under ``context`` (default: the robot's training context); returns the manifest.

    policy: "random" (uniform actions in the robot's collect bounds, held for collect.action_hold_steps),
    "mppi-oracle" or "mppi" (on-policy data: MPPI through the oracle, or through the checkpoint
    ``model``, e.g. the paper's Phase 2 data from rollouts of the Phase 1 model, flying the robot's
    tasks in turn, one per round of ``worlds`` trajectories, from the random initial states, its action
    replaced by a random one with probability ``epsilon`` per hold block; every action inside the
    collect bounds, so a model trained on it samples the same range).

    Trajectory i (global id trajectory_offset + i) is seeded from (seed, id) alone, so the data do
    not depend on ``worlds`` or on how ids are split across processes (random policy; the MPPI
    policy's task alternates by round of ``worlds``, so its data depend on the split).

    ranks: under torchrun, this process collects its share of the ids; rank 0 returns the merged
    manifest, the others their part's.

    resume: continue a collect of the same request and ``out`` that was killed, from the shards it
    had written: its work stays in ``.OUT.resume/`` (shards, and progress.json after every shard)
    until the dataset is complete. A worker torchrun restarted resumes without being asked. The
    resumed dataset's shards equal an uninterrupted run's byte for byte.
    """
    robot = get_robot(scene.robot)
    context = context or robot.data.train_context
    if policy not in POLICIES:
        raise ConfigError(f"--policy {policy!r}: expected one of {', '.join(POLICIES)}")
    if not 0.0 <= epsilon <= 1.0:
        raise ConfigError(f"--epsilon {epsilon}: expected a probability in [0, 1]")
    if (policy == "mppi") != (model is not None):
        raise ConfigError(f"--policy {policy} --model {model}: expected --model CKPT exactly with --policy mppi")
    for name, value, low in (("--worlds", worlds, 1), ("--trajectories", trajectories, 1), ("--steps", steps, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ConfigError(f"{name} {value!r}: expected an integer >= {low}")
    ranks = ranks or Ranks()
    if ranks.world > 1:
        job = Collection(scene, Path(out), worlds, trajectories, steps, context, seed, device, trajectory_offset,
                         progress, policy, epsilon, model)  # fmt: skip
        return _collect_sharded(job, ranks, resume)
    out = Path(out)
    if resume_path(out).exists() and not (resume or restarted()):
        raise ConfigError(
            f"--out {out}: an interrupted collect left its work in {resume_path(out)}; "
            "expected --resume to continue it (or that directory removed)"
        )
    worlds = min(worlds, trajectories)
    env = robot.make_env(scene, worlds, context=context, device=device, max_steps=steps)
    layout = robot.layout
    low, high = robot.data.collect_bounds(scene)
    low_d = wp.array(np.asarray(low, np.float32), dtype=float, device=env.device)
    high_d = wp.array(np.asarray(high, np.float32), dtype=float, device=env.device)
    actions = wp.zeros((worlds, layout.nu), dtype=float, device=env.device)
    planners = []  # one per task (its obstacles are the planner's)
    if policy != "random":
        tasks = [robot.make_task(scene, name, worlds, env.device) for name in robot.tasks]
        planners = [CONTROLLERS[policy](env, task, model) for task in tasks]
    xs = wp.zeros((steps + 1, worlds, layout.nx), dtype=float, device=env.device)
    us = wp.zeros((steps, worlds, layout.nu), dtype=float, device=env.device)
    es = wp.zeros((steps, worlds, layout.ne), dtype=float, device=env.device)
    shard_size = scene.collect.shard_transitions
    hold = scene.collect.action_hold_steps
    rounds = math.ceil(trajectories / worlds)
    bar = Progress(trajectories, "collect", "trajectories", enabled=progress)
    t0 = time.perf_counter()
    shards: list[dict] = []
    spec = fields(layout)
    pending: dict[str, list[np.ndarray]] = {k: [] for k in spec}
    pending_count = 0
    dropped = 0
    request = {
        "scene": dataclasses.asdict(scene),
        "context": context,
        "seed": seed,
        "worlds": worlds,
        "trajectories": trajectories,
        "steps": steps,
        "trajectory_offset": trajectory_offset,
        "policy": policy,
        "epsilon": epsilon,
        "model_weights_sha256": weights_sha256(model),
        "device": str(env.device),
    }

    ranges = robot.data.plausible_ranges(scene)
    with staged_directory(out, resumable=True) as stage:
        progress_file = stage / PROGRESS
        saved = _saved_progress(stage, request, layout, ranges, len(planners))
        first_round = saved["next_round"] if saved else 0
        if saved:
            shards, dropped = saved["shards"], saved["dropped"]
            for ctrl, count in zip(planners, saved["noise_counters"]):
                ctrl.planner.counter.assign(np.array([count], np.int32))  # the planners' noise streams go on
            bar.update(min(first_round * worlds, trajectories))
            print(f"collect: resuming {out} after {first_round * worlds} trajectories ({stage})", file=sys.stderr)
        resumes = saved["resumed_after_trajectories"] + [first_round * worlds] if saved else []
        wall_before = saved["collect_wall_time_s"] if saved else 0.0

        def save_progress(next_round: int) -> None:
            state = {
                "fingerprint": request,
                "pid": os.getpid(),
                "next_round": next_round,
                "shards": shards,
                "dropped": dropped,
                "noise_counters": [int(ctrl.planner.counter.numpy()[0]) for ctrl in planners],
                "resumed_after_trajectories": resumes,
                "collect_wall_time_s": wall_before + time.perf_counter() - t0,
            }
            write_json(progress_file, state)

        save_progress(first_round)  # from now on this process owns the stage

        def flush(next_round: int) -> None:
            nonlocal pending, pending_count
            arrays = {k: np.concatenate(v) for k, v in pending.items()}
            name = f"shard-{len(shards):05d}.safetensors"
            check_plausible(arrays, layout, ranges, f"collect {out}: {name} (not written)")
            metadata = {"format": FORMAT}  # one key: safetensors writes a map's keys in a random order (dt: manifest)
            atomic_write(stage / name, lambda path: save_file(arrays, str(path), metadata=metadata))
            ids = arrays["trajectory_id"]
            shards.append(
                {
                    "file": name,
                    "transitions": int(len(ids)),
                    "first_trajectory": int(ids[0]),
                    "last_trajectory": int(ids[-1]),
                    "sha256": sha256_file(stage / name),
                }
            )
            pending = {k: [] for k in spec}
            pending_count = 0
            save_progress(next_round)

        for r in range(first_round, rounds):
            ids = trajectory_offset + r * worlds + np.arange(worlds)
            env.reset(world_seeds(seed, ids))
            planner = planners[r % len(planners)] if planners else None
            if planner:
                planner.task.reset()
                planner.reset()
            for k in range(steps):
                stream = k // hold
                if planner:
                    wp.launch(
                        action_kernels.epsilon_policy_actions,
                        dim=worlds,
                        inputs=[low_d, high_d, epsilon, env.seed, stream, planner()],
                        outputs=[actions],
                        device=env.device,
                    )
                else:
                    wp.launch(
                        action_kernels.uniform_random_actions,
                        dim=worlds,
                        inputs=[low_d, high_d, env.seed, stream],
                        outputs=[actions],
                        device=env.device,
                    )
                wp.copy(xs, env.x, dest_offset=k * env.x.size, count=env.x.size)
                wp.copy(us, actions, dest_offset=k * actions.size, count=actions.size)
                wp.copy(es, env.privileged, dest_offset=k * env.privileged.size, count=env.privileged.size)
                env.step(actions)
            wp.copy(xs, env.x, dest_offset=steps * env.x.size, count=env.x.size)
            n = min(worlds, trajectories - r * worlds)
            keep = (env.status.numpy()[:n] & FAILED) == 0
            dropped += int(n - keep.sum())
            x_all, u_all, e_all = xs.numpy()[:, :n][:, keep], us.numpy()[:, :n][:, keep], es.numpy()[:, :n][:, keep]
            m = int(keep.sum())
            # (steps, m, w) -> (m * steps, w), ordered by trajectory then step.
            pending["x"].append(x_all[:-1].transpose(1, 0, 2).reshape(-1, layout.nx))
            pending["x_next"].append(x_all[1:].transpose(1, 0, 2).reshape(-1, layout.nx))
            pending["u"].append(u_all.transpose(1, 0, 2).reshape(-1, layout.nu))
            pending["e"].append(e_all.transpose(1, 0, 2).reshape(-1, layout.ne))
            pending["trajectory_id"].append(np.repeat(ids[:n][keep].astype(np.int64), steps))
            pending["step"].append(np.tile(np.arange(steps, dtype=np.int32), m))
            pending_count += m * steps
            if pending_count >= shard_size:
                flush(r + 1)
            bar.update(n)
        if pending_count:
            flush(rounds)
        progress_file.unlink()
        manifest = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "robot": robot.name,
            "scene": scene.name,
            **robot.data.describe(scene),
            "context": context,
            "seed": seed,
            "trajectory_offset": trajectory_offset,
            "trajectories": trajectories - dropped,
            "dropped_trajectories": dropped,
            "steps_per_trajectory": steps,
            "transitions": sum(s["transitions"] for s in shards),
            "dt_s": scene.dt,
            "layout": layout.to_dict(),
            "plausible_ranges": {
                name: list(r) for name, r in ranges.items()
            },  # checked on load (Robot.data.plausible_ranges)
            "random_actions": {"low": np.asarray(low).tolist(), "high": np.asarray(high).tolist(), "hold_steps": hold},
            "policy": {"name": policy, "epsilon": epsilon if planners else 1.0, "model": model},
            "shards": shards,
            "device": str(env.device),
            "collect_wall_time_s": wall_before + time.perf_counter() - t0,
            "resumed_after_trajectories": resumes,  # where a killed run of this collect was continued (--resume)
            "wpcanode_version": __version__,
            "warp_version": wp.__version__,
        }
        write_json(stage / MANIFEST, manifest)
    return manifest


def _collect_sharded(job: Collection, ranks: Ranks, resume: bool) -> dict:
    """collect() across processes: rank r writes its ids to a part directory beside ``out``; after
    a barrier rank 0 moves every part's shards, in rank (= id) order, into the dataset and writes
    the merged manifest."""
    scene, out, trajectories, steps, context, seed = (
        job.scene,
        job.out,
        job.trajectories,
        job.steps,
        job.context,
        job.seed,
    )
    trajectory_offset, policy = job.trajectory_offset, job.policy
    start, stop = ranks.shard(trajectories)
    if stop == start:
        raise ConfigError(
            f"--trajectories {trajectories}: expected at least one trajectory per process ({ranks.world} processes)"
        )
    require_new_directory(out)  # every rank fails alike, before collecting
    t0 = time.perf_counter()
    parts = [out.parent / f".{out.name}.rank{r}-of-{ranks.world}" for r in range(ranks.world)]
    request = {"scene": scene.name, "context": context, "seed": seed, "steps_per_trajectory": steps}
    request |= {"trajectory_offset": trajectory_offset + start, "policy": policy, "ids": stop - start}
    mine = _finished_part(parts[ranks.rank], request)
    reused = mine is not None
    if reused:  # an earlier attempt of this job (torchrun --max-restarts) finished this share: keep it
        print(f"collect: rank {ranks.rank}: reusing its finished part {parts[ranks.rank]}", file=sys.stderr)
    else:
        shutil.rmtree(parts[ranks.rank], ignore_errors=True)  # another job's part under the same name
        share = dataclasses.replace(job, out=parts[ranks.rank], trajectories=stop - start,
                                    trajectory_offset=trajectory_offset + start,
                                    progress=job.progress and ranks.rank == 0)  # fmt: skip
        mine = collect(**{f.name: getattr(share, f.name) for f in dataclasses.fields(share)}, resume=resume)
    reused_ranks = [r for r, flag in enumerate(ranks.gather(reused)) if flag]  # also the barrier
    if ranks.rank != 0:
        return mine
    with staged_directory(out) as stage:
        manifests = [read_manifest(p) for p in parts]
        shards = []
        for part, m in zip(parts, manifests):
            for shard in m["shards"]:
                name = f"shard-{len(shards):05d}.safetensors"
                os.replace(part / shard["file"], stage / name)
                shards.append({**shard, "file": name})
        manifest = {
            **manifests[0],
            "trajectory_offset": trajectory_offset,
            "shards": shards,
            "processes": ranks.world,
            "reused_parts": reused_ranks,  # ranks whose share an earlier, interrupted attempt had finished
            **{k: sum(m[k] for m in manifests) for k in ("trajectories", "dropped_trajectories", "transitions")},
            "collect_wall_time_s": time.perf_counter() - t0,
        }
        write_json(stage / MANIFEST, manifest)
    for part in parts:
        shutil.rmtree(part)
    return manifest


def _saved_progress(stage: Path, request: dict, layout: Layout, ranges: dict, planners: int) -> dict | None:
    """The progress of an interrupted collect in ``stage`` (None: nothing to continue), read as
    untrusted input: every field typed and ranged, the counters consistent with each other and with
    the request, every shard the one its index names (``shard-NNNNN.safetensors``, a regular file of
    the stage) with its hash, its rows and its trajectory ids. Files it had not finished (a shard
    being written when it was killed) are removed."""
    path = stage / PROGRESS
    saved = None
    if path.exists():
        damaged = f"; the state is damaged or was edited: remove {stage} to start again"
        try:
            saved = json.loads(path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as err:
            raise DatasetError(f"{path}: not valid JSON ({err}); expected the progress of an interrupted collect")
        if not isinstance(saved, dict) or saved.get("fingerprint") != as_json(request):
            raise ConfigError(
                f"{stage}: the interrupted collect there had another request (scene, context, seed, sizes, policy, "
                "model or device); expected the same command line to resume it (or that directory removed)"
            )
        _check_progress(path, saved, request, layout, ranges, planners, damaged)
        if saved["pid"] != os.getpid() and alive(saved["pid"]):
            raise UserError(f"{stage}: process {saved['pid']} is still collecting into it; expected it to finish")
    keep = {PROGRESS} | {shard["file"] for shard in (saved["shards"] if saved else [])}
    for leftover in stage.iterdir():
        if leftover.name not in keep:
            shutil.rmtree(leftover) if leftover.is_dir() and not leftover.is_symlink() else leftover.unlink()
    return saved


def _check_progress(
    path: Path, saved: dict, request: dict, layout: Layout, ranges: dict, planners: int, damaged: str
) -> None:
    worlds, total, steps = request["worlds"], request["trajectories"], request["steps"]
    first_id = request["trajectory_offset"]
    check_fields(saved, {
        "pid": integer(1),
        "next_round": integer(0, math.ceil(total / worlds)),
        "shards": list_of(TABLE),
        "dropped": integer(0, total),
        "noise_counters": list_of(integer(0), length=planners),
        "resumed_after_trajectories": list_of(integer(0, total)),
        "collect_wall_time_s": number(0),
    }, str(path), DatasetError, damaged)  # fmt: skip
    done = min(saved["next_round"] * worlds, total)  # every round before next_round is in the shards
    if saved["dropped"] > done:
        raise DatasetError(
            f"{path}: dropped = {saved['dropped']}; expected at most the {done} trajectories done{damaged}"
        )
    last = first_id - 1
    for i, shard in enumerate(saved["shards"]):
        where = f"{path}: shards[{i}]"
        check_fields(shard, {
            "file": exactly(f"shard-{i:05d}.safetensors"),
            "transitions": integer(steps),
            "first_trajectory": integer(last + 1),
            "last_trajectory": integer(last + 1),
            "sha256": SHA256,
        }, where, DatasetError, damaged)  # fmt: skip
        a, b = shard["first_trajectory"], shard["last_trajectory"]
        if a > b or b >= first_id + done or shard["transitions"] % steps:
            raise DatasetError(
                f"{where}: trajectories {a}-{b} in {shard['transitions']} transitions; expected whole trajectories of "
                f"{steps} steps, in order, below {first_id + done} (next_round = {saved['next_round']}){damaged}"
            )
        last = shard["last_trajectory"]
        _check_saved_shard(path.parent / shard["file"], shard, layout, ranges, damaged)
    held = sum(s["transitions"] for s in saved["shards"])
    if held != (done - saved["dropped"]) * steps:
        raise DatasetError(
            f"{path}: the shards hold {held} transitions; expected {(done - saved['dropped']) * steps} "
            f"({done} trajectories done, {saved['dropped']} dropped, {steps} steps each){damaged}"
        )


def _check_saved_shard(spath: Path, shard: dict, layout: Layout, ranges: dict, damaged: str) -> None:
    """A shard an interrupted collect wrote, read and checked as a dataset's shard is (read_shard,
    check_plausible), its trajectory ids the ones the progress file names."""
    arrays = read_shard(spath, shard, fields(layout), advice=damaged)
    check_plausible(arrays, layout, ranges, str(spath))
    ids = arrays["trajectory_id"]
    if ids[0] != shard["first_trajectory"] or ids[-1] != shard["last_trajectory"] or (np.diff(ids) < 0).any():
        raise DatasetError(
            f"{spath}: trajectory ids {ids[0]}-{ids[-1]}; expected {shard['first_trajectory']}-"
            f"{shard['last_trajectory']} in order, as the progress file says{damaged}"
        )


def _finished_part(part: Path, request: dict) -> dict | None:
    """The manifest of ``part`` if it is a complete part of this very request (same scene, context,
    seed, steps, ids and policy; every shard present with its hash), else None."""
    if not (part / MANIFEST).exists():
        return None
    try:
        m = read_manifest(part)
    except DatasetError:
        return None
    found = {k: m.get(k) for k in request if k != "ids"} | {
        "ids": m["trajectories"] + m.get("dropped_trajectories", 0),
        "policy": m.get("policy", {}).get("name"),
    }
    if found != request:
        return None
    for shard in m["shards"]:
        if not (part / shard["file"]).is_file() or sha256_file(part / shard["file"]) != shard["sha256"]:
            return None
    return m
