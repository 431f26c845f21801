"""Closed-loop evaluation of any robot: every episode of a condition (the task's starts x seeds) in
parallel, one world each, with the task's metrics accumulated on the device."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from . import __version__
from .core.config import ConfigError
from .core.distributed import Ranks
from .kernels import status as sk
from .planning.controllers import CONTROLLERS, LearnedMPPI
from .robot import Robot, get_robot

__all__ = ["Rollout", "controllers", "evaluate", "make_controller"]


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
    return {**robot.reference_controllers(), **CONTROLLERS}


def make_controller(name: str, env, task, model: str | None = None):
    known = controllers(get_robot(env.scene.robot))
    if name not in known:
        raise ConfigError(f"--controller {name!r}: unknown controller; expected one of {', '.join(known)}")
    return known[name](env, task, model)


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
) -> tuple[dict, Rollout | None]:
    """Run every episode of ``task_name`` (its starts_per_seed x seeds) of the scene's robot under
    ``context``; returns (metrics dict, rollout).

    controller: a name of ``controllers(robot)`` (default the robot's).
    capture: replay the whole control step (reference, controller, world step, metrics) as one
    captured graph (not with record: the recording copies differ per step).
    online: a wpcanode.learning.online.OnlineConfig to fine-tune a learned model during the episodes
    (--controller mppi / mppi-fixed; eager).
    ranks: under torchrun (wpcanode.core.distributed), this process runs its contiguous share of the
    episodes as worlds [start, stop) of the whole set (world seeds and planner noise follow the
    global index) and the metrics of every rank are gathered: the same result for any process count."""
    robot = get_robot(scene.robot)
    controller = controller or robot.default_controller
    if task_name not in robot.tasks:
        raise ConfigError(f"--task {task_name!r}: unknown task; expected one of {', '.join(robot.tasks)}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"--seeds {seeds!r}: expected an integer >= 1")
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
    num = stop - start
    env = robot.make_env(scene, num, context=context, device=device, world_offset=start)
    task = robot.make_task(scene, task_name, num, env.device)
    ctrl = make_controller(controller, env, task, model)
    starts = task.episode_starts(seeds, seed)  # every episode's initial state, of all ranks
    env.reset(seed, initial_state=starts[start:stop])
    task.reset()
    ctrl.reset()
    learner = None
    if online is not None:
        from .learning.online import OnlineLearning

        if not isinstance(ctrl, LearnedMPPI):
            raise ConfigError(f"--online: expected a learned controller (mppi, mppi-fixed), got {controller!r}")
        if capture:
            raise ConfigError("--online and --graph are exclusive (fine-tuning steps are eager torch work)")
        learner = OnlineLearning(ctrl, online)
    if capture and not ctrl.capturable:
        raise ConfigError(
            "--graph: this controller's rollouts run in torch (mppi.rollouts = auto on the CPU device, or torch); "
            "expected --set mppi.rollouts=warp to capture the control step"
        )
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

    def control_step(k: int) -> None:
        task.write_reference(env.step_count)
        snapshot(k)  # records x_k and its reference (nothing unless record)
        if learner is None:
            env.step(ctrl())
        else:
            live = (env.status.numpy() & int(sk.STATUS_TERMINATED)) == 0
            u = ctrl()
            x, z, u_t = (wp.to_torch(a).clone() for a in (ctrl.state, ctrl.z, u))
            env.step(u)
            live &= (env.status.numpy() & int(sk.STATUS_TERMINATED)) == 0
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
    metrics = task.metrics()
    wall = time.perf_counter() - t0
    local_status = env.status.numpy()
    planner = getattr(ctrl, "planner", None)  # MPPI: environments whose inputs or costs were not finite held
    local_flagged = planner.flagged_steps.numpy() if planner is not None else np.zeros(len(local_status), np.int32)
    parts = ranks.gather((metrics, local_status, wall, local_flagged))  # in rank order = global episode order
    metrics = {name: np.concatenate([p[0][name] for p in parts]) for name in metrics}
    status = np.concatenate([p[1] for p in parts])
    wall = max(p[2] for p in parts)
    flagged = np.concatenate([p[3] for p in parts])
    failed = ((status & sk.FAILED) != 0) | (flagged > 0)  # a planner that held on non-finite values failed too
    result = {
        "robot": robot.name,
        "scene": scene.name,
        **robot.describe(scene),
        "task": task_name,
        "context": context,
        robot.context_flag: context,  # the robot's own name for it (the quadrotor's wind)
        "controller": controller,
        "model": model,
        "device": str(env.device),
        "episodes": total,
        "processes": ranks.world,
        "seeds": seeds,
        "seed": seed,
        "dt_s": scene.dt,
        **probe.describe(),
        "metric": next(iter(metrics)),
    }
    for (
        name,
        values,
    ) in metrics.items():  # over the episodes that finished (a failed one's value is null; failed_episodes counts them)
        result[f"{name}_mean_m"] = _finite_mean(values)
        result[f"{name}_std_m"] = _finite_std(values)
        result[f"{name}_episode_m"] = [float(v) for v in values]
    result.update(
        {
            "failed_episodes": int(failed.sum()),
            "planner_flagged_episodes": int((flagged > 0).sum()),
            "planner_flagged_steps_episode": [int(v) for v in flagged],
            "wall_time_s": wall,
            "graph_captured": capture,
            "online": learner.summary() if learner else None,
            "wpcanode_version": __version__,
            "warp_version": wp.__version__,
        }
    )
    rollout = None
    if record:
        rollout = Rollout(states.numpy(), refs.numpy()[:, :, :npos], contexts.numpy(), scene.dt, local_status)
    return result, rollout
