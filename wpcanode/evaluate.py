"""Closed-loop evaluation: every episode of a condition (8 vertex starts x seeds) in parallel."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import warp as wp

from . import __version__
from .config import ConfigError
from .controllers import CascadedPID, FixedNODEMPPI, LearnedMPPI, OracleMPPI
from .distributed import Ranks
from .kernels import quadrotor as qk
from .quadrotor import QuadrotorEnv
from .scene import QuadrotorScene
from .tasks import Task

CONTROLLERS = {"pid": CascadedPID, "mppi-oracle": OracleMPPI, "mppi": LearnedMPPI, "mppi-fixed": FixedNODEMPPI}


@dataclass
class Rollout:
    """Recorded episodes: states (T+1, E, 10), reference positions (T+1, E, 3), wind (T+1, E, 3)."""

    states: np.ndarray
    reference: np.ndarray
    wind: np.ndarray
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


def make_controller(name: str, env: QuadrotorEnv, task: Task, model: str | None = None):
    if name not in CONTROLLERS:
        raise ConfigError(f"--controller {name!r}: unknown controller; expected one of {', '.join(CONTROLLERS)}")
    return CONTROLLERS[name](env, task, model)


def evaluate(
    scene: QuadrotorScene,
    task_name: str,
    wind: str,
    controller: str = "pid",
    seeds: int = 1,
    seed: int = 0,
    device: str | None = None,
    record: bool = False,
    model: str | None = None,
    capture: bool = False,
    online=None,
    ranks: Ranks | None = None,
) -> tuple[dict, Rollout | None]:
    """Run 8 * seeds episodes of ``task_name`` under ``wind``; returns (metrics dict, rollout).

    capture: replay the whole control step (reference, controller, world step, metrics) as one
    captured graph (not with record: the recording copies differ per step).
    online: a wpcanode.online.OnlineConfig to fine-tune a learned model during the episodes
    (--controller mppi / mppi-fixed; eager).
    ranks: under torchrun (wpcanode.distributed), this process runs its contiguous share of the
    episodes as worlds [start, stop) of the whole set (world seeds and planner noise follow the
    global index) and the metrics of every rank are gathered: the same result for any process count."""
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"--seeds {seeds!r}: expected an integer >= 1")
    ranks = ranks or Ranks()
    total = 8 * seeds
    start, stop = ranks.shard(total)
    if stop <= start:
        raise ConfigError(f"{ranks.world} processes for {total} episodes: expected at most one process per episode (raise --seeds)")
    if record and ranks.world > 1:
        raise ConfigError("evaluate: recording (--png, render) runs in one process, not under torchrun")
    num = stop - start
    env = QuadrotorEnv(scene, num, wind=wind, device=device, world_offset=start)
    task = Task(scene, task_name, num, env.device)
    ctrl = make_controller(controller, env, task, model)
    x0 = np.zeros((num, qk.STATE_WIDTH), np.float32)
    starts = task.initial_positions(seeds)  # every episode's start (8 vertices x seeds), of all ranks
    x0[:, :3] = starts[start:stop]
    x0[:, 9] = 1.0
    env.reset(seed, initial_state=x0)
    task.reset()
    ctrl.reset()
    learner = None
    if online is not None:
        from .online import OnlineLearning

        if not isinstance(ctrl, LearnedMPPI):
            raise ConfigError(f"--online: expected a learned controller (mppi, mppi-fixed), got {controller!r}")
        if capture:
            raise ConfigError("--online and --graph are exclusive (fine-tuning steps are eager torch work)")
        learner = OnlineLearning(ctrl, online)
    steps = env.max_steps
    frames = steps + 1 if record else 0
    states = wp.zeros((frames, num, qk.STATE_WIDTH), dtype=float, device=env.device)
    refs = wp.zeros((frames, num, task.reference.shape[1]), dtype=float, device=env.device)
    winds = wp.zeros((frames, num, qk.PRIVILEGED_WIDTH), dtype=float, device=env.device)

    def snapshot(k: int) -> None:
        if record:
            wp.copy(states, env.x, dest_offset=k * env.x.size, count=env.x.size)
            wp.copy(refs, task.reference, dest_offset=k * task.reference.size, count=task.reference.size)
            wp.copy(winds, env.privileged, dest_offset=k * env.privileged.size, count=env.privileged.size)

    def control_step(k: int) -> None:
        task.write_reference(env.step_count)
        snapshot(k)  # records x_k and its reference (nothing unless record)
        if learner is None:
            env.step(ctrl())
        else:
            live = (env.status.numpy() & int(qk.STATUS_TERMINATED)) == 0
            u = ctrl()
            x, z, u_t = (wp.to_torch(a).clone() for a in (ctrl.state, ctrl.z, u))
            env.step(u)
            live &= (env.status.numpy() & int(qk.STATUS_TERMINATED)) == 0
            learner.record(x, u_t, z, wp.to_torch(ctrl.observe()).clone(), live)
        task.accumulate(env.x, env.step_count)

    if capture and record:
        raise ConfigError("evaluate: capture and record are exclusive (the recording copies differ per step)")
    if capture and not ctrl.capturable:
        raise ConfigError("--graph: this controller's rollouts run in torch (mppi.rollouts = auto on the CPU device, or torch); "
                          "expected --set mppi.rollouts=warp to capture the control step")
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
    final, whole = task.rmse()
    wall = time.perf_counter() - t0
    status = env.status.numpy()
    local_status = status
    parts = ranks.gather((final, whole, status, wall))  # in rank order = global episode order
    final, whole, status = (np.concatenate([p[i] for p in parts]) for i in range(3))
    wall = max(p[3] for p in parts)
    failed = (status & (int(qk.STATUS_OUT_OF_BOUNDS) | int(qk.STATUS_NONFINITE_STATE))) != 0
    result = {
        "scene": scene.name,
        "vehicle": scene.vehicle.name,
        "task": task_name,
        "wind": wind,
        "controller": controller,
        "model": model,
        "device": str(env.device),
        "episodes": total,
        "processes": ranks.world,
        "seeds": seeds,
        "seed": seed,
        "dt_s": scene.simulation.dt,
        "substeps": scene.simulation.substeps,
        "duration_s": scene.task.duration,
        "final_window_s": scene.task.final_window,
        # over the episodes that finished (a failed one's RMSE is null; failed_episodes counts them)
        "rmse_mean_m": _finite_mean(final),
        "rmse_std_m": _finite_std(final),
        "rmse_episode_m": [float(v) for v in final],
        "rmse_whole_mean_m": float(np.mean(whole)),
        "rmse_whole_std_m": float(np.std(whole)),
        "rmse_whole_episode_m": [float(v) for v in whole],
        "failed_episodes": int(failed.sum()),
        "starts_m": starts[:8].tolist(),
        "wall_time_s": wall,
        "graph_captured": capture,
        "online": learner.summary() if learner else None,
        "wpcanode_version": __version__,
        "warp_version": wp.__version__,
    }
    rollout = None
    if record:
        rollout = Rollout(states.numpy(), refs.numpy()[:, :, :3], winds.numpy(), scene.simulation.dt, local_status)
    return result, rollout
