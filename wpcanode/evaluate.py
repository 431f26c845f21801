"""Closed-loop evaluation of any robot: every episode of a condition (the task's starts x seeds) in
parallel, one world each, with the task's metrics accumulated on the device."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import warp as wp

from . import __version__
from .core.config import ConfigError
from .core.distributed import Ranks, restarted
from .core.fileio import as_json, require_new_directory, write_json
from .kernels import status as status_kernels
from .learning.checkpoint import weights_sha256
from .planning.controllers import CONTROLLERS, LearnedMPPI
from .robot import Robot, get_robot

__all__ = ["Evaluation", "Rollout", "controllers", "evaluate", "make_controller"]


@dataclass
class Rollout:
    """Recorded episodes: states (T+1, E, nx), reference positions (T+1, E, npos), privileged
    information (T+1, E, ne), the control step, the final status bits (E,)."""

    states: np.ndarray
    reference: np.ndarray
    privileged: np.ndarray
    dt: float
    status: np.ndarray

    @property
    def time(self) -> np.ndarray:
        return np.arange(self.states.shape[0]) * self.dt


def _finite_mean(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.mean()) if len(a) else float("nan")


def _finite_std(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(a.std()) if len(a) else float("nan")


def controllers(robot: Robot) -> dict[str, type]:
    """Every controller name of a robot: its reference controllers, then the generic planners."""
    return {**robot.control.reference_controllers(), **CONTROLLERS}


def make_controller(name: str, env, task, model: str | None = None):
    """The controller ``name`` of the env's robot for ``task`` (a Controller; ``model``: its checkpoint)."""
    known = controllers(get_robot(env.scene.robot))
    if name not in known:
        raise ConfigError(f"--controller {name!r}: unknown controller; expected one of {', '.join(known)}")
    return known[name](env, task, model)


@dataclass(frozen=True)
class Evaluation:
    """What one evaluation runs (``evaluate``'s arguments but the scale-out ones): every episode of ``task``
    (its starts_per_seed x seeds) of the scene's robot under ``context`` with ``controller``."""

    scene: Any
    task: str
    context: Any
    controller: str
    seeds: int = 1
    seed: int = 0
    device: str | None = None
    record: bool = False
    model: str | None = None
    capture: bool = False
    online: Any = None
    pre_roll: int = 0
    on_step: Callable | None = None
    view: Any = None


def evaluate(
    scene,
    task_name: str,
    context: str,
    controller: str | None = None,
    seeds: int = 1,
    seed: int = 0,
    device: str | None = None,
    record: bool = False,
    model: str | None = None,
    capture: bool = False,
    online=None,
    ranks: Ranks | None = None,
    parts: str | Path | None = None,
    resume: bool = False,
    pre_roll: int = 0,
    on_step=None,
    view=None,
) -> tuple[dict, Rollout | None]:
    """Run every episode of ``task_name`` (its starts_per_seed x seeds) of the scene's robot under
    ``context``; returns (metrics dict, rollout).

    controller: a name of ``controllers(robot)`` (default the robot's).
    capture: replay the whole control step (reference, controller, world step, metrics) as one
    captured graph (not with record: the recording copies differ per step).
    pre_roll: control steps before each episode in which the robot's hold controller
    (Robot.control.hold_controller) holds the start while the
    controller watches (a Phase 2 planner's history fills with them); the episode, its clock and its
    metrics begin after them, from where each world then is.
    online: a wpcanode.learning.online.OnlineConfig to fine-tune a learned model during the episodes
    (--controller mppi / mppi-fixed; eager).
    ranks: under torchrun (wpcanode.core.distributed), this process runs its contiguous share of the
    episodes as worlds [start, stop) of the whole set (world seeds and planner noise follow the
    global index) and the metrics of every rank are gathered: the same result for any process count.
    parts: under torchrun, each rank saves its finished share to ``.NAME.rankR-of-W`` beside this path
    (the output); in a worker torchrun restarted, or with ``resume``, a rank whose share an earlier
    attempt of the same request finished reuses it instead of running it again (remove_parts clears
    them once the output is written).
    on_step: a callable ``on_step(k, env)`` run on the host before every control step k of the episode
    (after the pre-roll): it may read the state and write the context through the robot's env. Eager
    only (not with capture).
    view: a wpcanode.viewer.ViewerConfig: every world in the 3-D viewer as it runs (a Rerun recording or a served
    web viewer), the picked world's planner with it; one process, eager (not with capture).
    context: the robot's context spec, or a context object its make_env takes (one named by a ``text``),
    or a sequence of one per episode (in the order of task.episode_starts)."""
    robot = get_robot(scene.robot)
    controller = controller or robot.cli.default_controller
    if task_name not in robot.tasks:
        raise ConfigError(f"--task {task_name!r}: unknown task; expected one of {', '.join(robot.tasks)}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"--seeds {seeds!r}: expected an integer >= 1")
    if isinstance(pre_roll, bool) or not isinstance(pre_roll, int) or pre_roll < 0:
        raise ConfigError(f"--pre-roll {pre_roll!r}: expected an integer >= 0 (control steps)")
    if online is not None and online.save is not None:
        if ranks is not None and ranks.world > 1:
            raise ConfigError("--online-save: one process fine-tunes one model; expected no torchrun")
        require_new_directory(online.save)
    ranks = ranks or Ranks()
    probe = robot.make_task(scene, task_name, 1, device)
    total = probe.starts_per_seed * seeds
    start, stop = ranks.shard(total)
    if stop <= start:
        raise ConfigError(
            f"{ranks.world} processes for {total} episodes: expected at most one process per episode (raise --seeds)"
        )
    if record and ranks.world > 1:
        raise ConfigError("evaluate: recording (--png, render) runs in one process, not under torchrun")
    if capture and record:
        raise ConfigError("evaluate: capture and record are exclusive (the recording copies differ per step)")
    if view is not None and (capture or ranks.world > 1):
        raise ConfigError(
            "--view: the viewer reads every step on the host in one process; expected no --graph, no torchrun"
        )
    if on_step is not None and (capture or not callable(on_step)):
        raise ConfigError("evaluate: on_step is a callable run on the host each step, not with capture (--graph)")
    # a spec given as data is named by its text; one per world: the list of them
    context_name = (
        [getattr(c, "text", c) for c in context]
        if isinstance(context, (list, tuple))
        else (getattr(context, "text", context))
    )
    part = None
    if parts is not None and ranks.world > 1:
        request = {
            "scene": dataclasses.asdict(scene),
            **{"task": task_name, "context": context_name, "controller": controller, "seeds": seeds, "seed": seed},
            "model_weights_sha256": weights_sha256(model),
            **{"device": str(device), "graph": capture, "online": dataclasses.asdict(online) if online else None},
            "pre_roll": pre_roll,
            **{"rank": ranks.rank, "processes": ranks.world, "wpcanode_version": __version__},
        }
        part = _Part(_part_path(parts, ranks.rank, ranks.world), request, stop - start)
    share = part.load() if part is not None and (resume or restarted()) else None
    reused = share is not None
    rollout = None
    if share is None:
        request = Evaluation(scene, task_name, context, controller, seeds, seed, device, record, model, capture, online,
                             pre_roll, on_step, view)  # fmt: skip
        share, rollout = _run_share(robot, request, start, stop)
        if part is not None:
            part.save(share)
    else:
        print(f"eval: rank {ranks.rank}: reusing its finished share {part.path}", file=sys.stderr)
    shares = ranks.gather((share, reused))  # in rank order = global episode order
    metrics = {name: np.concatenate([p["metrics"][name] for p, _ in shares]) for name in share["metrics"]}
    status = np.concatenate([p["status"] for p, _ in shares])
    wall = max(p["wall_time_s"] for p, _ in shares)
    flagged = np.concatenate([p["flagged_steps"] for p, _ in shares])
    ess = np.concatenate([p["effective_sample_size"] for p, _ in shares])
    # failed: out of bounds or non-finite, a planner that held on non-finite values, or a metric beyond
    # one of the task's failure limits (Task.failure_limits: e.g. the paper's 0.2 m RMSE line, a collision)
    reasons = {"status": (status & status_kernels.FAILED) != 0, "planner_flagged": flagged > 0}
    with np.errstate(invalid="ignore"):
        for name, side, value in probe.failure_limits:
            reasons[f"{name} {side} {value:g}"] = metrics[name] > value if side == ">" else metrics[name] < value
    failed = np.logical_or.reduce(list(reasons.values()))
    result = {
        "robot": robot.name,
        "scene": scene.name,
        **robot.data.describe(scene),
        "task": task_name,
        "context": context_name,
        robot.cli.context_flag: context_name,  # the robot's own name for it (the quadrotor's wind)
        "controller": controller,
        "model": model,
        "device": share["device"],
        "episodes": total,
        "processes": ranks.world,
        "seeds": seeds,
        "seed": seed,
        "dt_s": scene.dt,
        **probe.describe(),
        "metric": next(iter(metrics)),
    }
    for name, values in metrics.items():  # over every episode with a finite value, failed ones included
        result[f"{name}_mean_m"] = _finite_mean(values)
        result[f"{name}_std_m"] = _finite_std(values)
        result[f"{name}_episode_m"] = [float(v) for v in values]
    result.update(
        {
            "failed_episodes": int(failed.sum()),
            "failed_by": {reason: int(hit.sum()) for reason, hit in reasons.items()},  # an episode may count twice
            "failure_limits": [{"metric": n, "side": side, "value_m": v} for n, side, v in probe.failure_limits],
            "mean_includes_failed": True,  # means and stds: every episode with a finite value (null: none)
            "planner_flagged_episodes": int(reasons["planner_flagged"].sum()),
            "planner_flagged_steps_episode": [int(v) for v in flagged],
            # MPPI's weights: (sum w)^2 / sum w^2 per call, its mean per episode (null: no sampling planner)
            "samples": share["samples"],
            "effective_sample_size_mean": _finite_mean(ess),
            "effective_sample_size_episode": [float(v) if np.isfinite(v) else None for v in ess],
            "wall_time_s": wall,
            "graph_captured": capture,
            "pre_roll_steps": pre_roll,
            "online": share["online"],
            "reused_parts": [r for r, (_, flag) in enumerate(shares) if flag],  # finished by an interrupted attempt
            "wpcanode_version": __version__,
            "warp_version": wp.__version__,
        }
    )
    return result, rollout


def _run_share(robot, request: Evaluation, start: int, stop: int) -> tuple[dict, Rollout | None]:
    """Episodes [start, stop) of the whole set: their metrics, final status, planner flags, wall time."""
    r = request
    scene, task_name, context, controller, seeds, seed = r.scene, r.task, r.context, r.controller, r.seeds, r.seed
    device, record, model, capture, online, pre_roll, on_step = (r.device, r.record, r.model, r.capture, r.online,
                                                                   r.pre_roll, r.on_step)  # fmt: skip
    viewer = None
    num = stop - start
    if isinstance(context, (list, tuple)):  # one spec per episode of the whole set: this share's
        context = context[start:stop]
    env = robot.make_env(scene, num, context=context, device=device, world_offset=start)
    task = robot.make_task(scene, task_name, num, env.device)
    ctrl = make_controller(controller, env, task, model)
    starts = task.episode_starts(seeds, seed)  # every episode's initial state, of all ranks
    env.reset(seed, initial_state=starts[start:stop])
    ctrl.reset()
    if pre_roll:
        hold = robot.control.hold_controller(env, starts[start:stop])
        if hold is None:
            raise ConfigError(f"--pre-roll {pre_roll}: the {robot.name} robot has no hold controller; expected 0")
        for _ in range(pre_roll):
            u = hold()
            ctrl.witness(u)
            env.step(u)
        env.step_count.zero_()  # the episode's clock starts here
    task.reset()
    if r.view is not None:
        from .viewer import Viewer

        viewer = Viewer(robot, scene, context, r.view, task_name)
        if viewer.url:
            print(f"eval: the viewer is at {viewer.url}", file=sys.stderr)
    learner = None
    if online is not None:
        from .learning.online import OnlineLearning

        if not isinstance(ctrl, LearnedMPPI):
            raise ConfigError(f"--online: expected a learned controller (mppi, mppi-fixed), got {controller!r}")
        if capture:
            raise ConfigError("--online and --graph are exclusive (fine-tuning steps are eager torch work)")
        learner = OnlineLearning(ctrl, online)
    if capture and not ctrl.capturable:
        raise ConfigError(f"--graph: {ctrl.capture_refusal}")
    steps = env.max_steps
    frames = steps + 1 if record else 0
    position = robot.layout.block("position") or (0, 0)
    npos = position[1] - position[0]
    states = wp.zeros((frames, num, env.x.shape[1]), dtype=float, device=env.device)
    refs = wp.zeros((frames, num, task.reference.shape[1]), dtype=float, device=env.device)
    contexts = wp.zeros((frames, num, env.privileged.shape[1]), dtype=float, device=env.device)

    def snapshot(k: int) -> None:
        if record:
            wp.copy(states, env.x, dest_offset=k * env.x.size, count=env.x.size)
            wp.copy(refs, task.reference, dest_offset=k * task.reference.size, count=task.reference.size)
            wp.copy(contexts, env.privileged, dest_offset=k * env.privileged.size, count=env.privileged.size)

    def frame(k: int, u: wp.array | None) -> None:
        if viewer is not None:
            reference = task.reference.numpy()[:, :npos]
            viewer.frame(k, env.x.numpy(), reference, robot.view.drawn_context(env), None if u is None else u.numpy())

    def control_step(k: int) -> None:
        if on_step is not None:
            on_step(k, env)
        task.write_reference(env.step_count)
        snapshot(k)  # records x_k and its reference (nothing unless record)
        act = ctrl if viewer is None else (lambda: viewer.control(k, env, ctrl))
        if learner is None:
            u = act()
            frame(k, u)
            env.step(u)
        else:
            live = (env.status.numpy() & int(status_kernels.STATUS_TERMINATED)) == 0
            u = act()
            frame(k, u)
            x, z, u_t = (wp.to_torch(a).clone() for a in (*ctrl.planned(), u))
            env.step(u)
            live &= (env.status.numpy() & int(status_kernels.STATUS_TERMINATED)) == 0
            learner.record(x, u_t, z, wp.to_torch(ctrl.observe()).clone(), live)
        task.accumulate(env)

    t0 = time.perf_counter()
    graph = None
    for k in range(steps):
        if graph is not None:
            wp.capture_launch(graph)
            continue
        control_step(k)
        if capture:  # after one eager step (module loads), capture the step (not run) and replay it from then on
            with wp.ScopedCapture(device=env.device) as cap:
                control_step(k)
            graph = cap.graph
    task.write_reference(env.step_count)
    snapshot(steps)
    frame(steps, None)
    if viewer is not None:
        viewer.close()
    if learner is not None and online.save is not None:
        learner.save(online.save)
    metrics = task.metrics()
    wall = time.perf_counter() - t0
    status = env.status.numpy()
    planner = getattr(ctrl, "planner", None)  # MPPI: environments whose inputs or costs were not finite held
    flagged = planner.flagged_steps.numpy() if planner is not None else np.zeros(len(status), np.int32)
    # MPPI: the weights' effective sample size per episode (its mean over the calls), and K
    ess = planner.mean_ess() if planner is not None else np.full(len(status), np.nan)
    samples = planner.cost.shape[1] if planner is not None else None
    rollout = None
    if record:
        rollout = Rollout(states.numpy(), refs.numpy()[:, :, :npos], contexts.numpy(), scene.dt, status)
    share = {"metrics": metrics, "status": status, "flagged_steps": flagged, "wall_time_s": wall}
    share |= {"effective_sample_size": ess, "samples": samples}
    share |= {"device": str(env.device), "online": learner.summary() if learner else None}
    return share, rollout


def protocol(scene, seeds: int, pre_roll: int, device: str, overrides: list[str]) -> dict:
    """What an experiment's JSON records of how its evaluations ran (beside its results)."""
    return {
        "seeds": seeds,
        "pre_roll_steps": pre_roll,
        "device": device,
        "overrides": overrides,
        "mppi": {"num_samples": scene.mppi.num_samples, "horizon": scene.mppi.horizon},
    }


def _part_path(out: str | Path, rank: int, world: int) -> Path:
    out = Path(out)
    return out.parent / f".{out.name}.rank{rank}-of-{world}"


def remove_parts(out: str | Path, world: int) -> None:
    """Once the gathered result is written: every rank's saved share of it."""
    for rank in range(world):
        _part_path(out, rank, world).unlink(missing_ok=True)


class _Part:
    """One rank's finished share of an evaluation (``episodes`` of them), saved as JSON with the
    request it answers; one read back that is not a whole share of this request is run again."""

    def __init__(self, path: Path, request: dict, episodes: int):
        self.path, self.request, self.episodes = path, as_json(request), episodes

    def load(self) -> dict | None:
        try:
            saved = json.loads(self.path.read_text())
        except (OSError, json.JSONDecodeError, UnicodeDecodeError):
            return None
        if not isinstance(saved, dict) or saved.get("request") != self.request:
            return None  # another evaluation's share under the same name: run this one
        try:
            share = saved["share"]
            share["metrics"] = {k: np.asarray(v, dtype=float) for k, v in share["metrics"].items()}  # null: NaN
            share["status"] = np.asarray(share["status"], dtype=np.int32)
            share["flagged_steps"] = np.asarray(share["flagged_steps"], dtype=np.int32)
            share["effective_sample_size"] = np.asarray(share["effective_sample_size"], dtype=float)  # null: NaN
        except (KeyError, TypeError, ValueError, AttributeError):
            return None  # not a share this version wrote: run it again
        arrays = [*share["metrics"].values(), share["status"], share["flagged_steps"], share["effective_sample_size"]]
        if not share["metrics"] or any(a.shape != (self.episodes,) for a in arrays):
            return None  # not one value per episode of this share: run it again
        return share

    def save(self, share: dict) -> None:
        plain = {**share, "metrics": {k: [float(v) for v in a] for k, a in share["metrics"].items()}}
        plain |= {
            "status": [int(v) for v in share["status"]],
            "flagged_steps": [int(v) for v in share["flagged_steps"]],
            "effective_sample_size": [float(v) for v in share["effective_sample_size"]],
        }
        write_json(self.path, {"request": self.request, "share": plain})
