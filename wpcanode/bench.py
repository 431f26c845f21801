"""Simulation benchmark: physics substeps and control steps per second against the number of
worlds, with the plain torch implementation of the same step on the same device as the baseline."""

from __future__ import annotations

import platform
import time

import numpy as np
import torch
import warp as wp

from . import __version__
from .quadrotor import QuadrotorEnv
from .scene import QuadrotorScene
from .torch_reference import TorchQuadrotor


def device_name(device) -> str:
    d = wp.get_device(device)
    if d.is_cuda:
        return torch.cuda.get_device_name(d.ordinal)
    return platform.processor() or platform.machine()


def _time_loop(step, sync, min_time: float, min_reps: int) -> tuple[float, int]:
    """Seconds per call of ``step`` after one warm-up call: repeat until min_time has passed."""
    step()
    sync()
    reps, t0 = 0, time.perf_counter()
    while True:
        step()
        reps += 1
        if reps >= min_reps:
            sync()
            elapsed = time.perf_counter() - t0
            if elapsed >= min_time:
                return elapsed / reps, reps


def bench_warp(scene: QuadrotorScene, worlds: int, device, min_time: float, graph: bool) -> dict:
    env = QuadrotorEnv(scene, worlds, wind="none", device=device, max_steps=2**30)
    x0 = np.zeros((worlds, 10), np.float32)
    x0[:, 9] = 1.0
    env.reset(0, initial_state=x0)
    command = wp.array(env.hover_command(), dtype=float, device=env.device)
    if graph:
        g = env.capture_step(command)
        step = lambda: wp.capture_launch(g)  # noqa: E731
    else:
        step = lambda: env.step(command)  # noqa: E731
    seconds, reps = _time_loop(step, lambda: wp.synchronize_device(env.device), min_time, 10)
    return {"seconds_per_control_step": seconds, "reps": reps}


def bench_torch(scene: QuadrotorScene, worlds: int, device, min_time: float) -> dict:
    d = wp.get_device(device)
    dev = torch.device(f"cuda:{d.ordinal}" if d.is_cuda else "cpu")
    sim = TorchQuadrotor(scene.vehicle, scene.simulation.dt, scene.simulation.substeps, device=dev)
    x = torch.zeros(worlds, 10, device=dev)
    x[:, 9] = 1.0
    hover_speed = float(np.sqrt(scene.vehicle.hover_thrust / (4 * scene.vehicle.thrust_coefficient)))
    state = [x, torch.zeros(worlds, 3, device=dev), torch.full((worlds, 4), hover_speed, device=dev), torch.zeros(worlds, 3, device=dev)]
    cmd = torch.zeros(worlds, 4, device=dev)
    cmd[:, 0] = scene.vehicle.hover_thrust
    wind = torch.zeros(worlds, 3, device=dev)

    def step():
        state[:] = sim.step(*state, cmd, wind)

    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    with torch.no_grad():
        seconds, reps = _time_loop(step, sync, min_time, 3)
    return {"seconds_per_control_step": seconds, "reps": reps}


def bench_sim(scene: QuadrotorScene, device, worlds: list[int], torch_max_worlds: int, min_time: float = 1.0, log=print) -> dict:
    """Time the Warp world (eager, and graph-captured on CUDA) and the torch baseline for each E."""
    d = wp.get_device(device)
    sub = scene.simulation.substeps
    rows = []
    for e in worlds:
        row = {"worlds": e}
        for mode, graph in (("warp_eager", False), ("warp_graph", True)) if d.is_cuda else (("warp_eager", False),):
            r = bench_warp(scene, e, d, min_time, graph)
            row[f"{mode}_control_steps_per_s"] = e / r["seconds_per_control_step"]
            row[f"{mode}_substeps_per_s"] = e * sub / r["seconds_per_control_step"]
            row[f"{mode}_ms_per_step"] = 1e3 * r["seconds_per_control_step"]
        if e <= torch_max_worlds:
            r = bench_torch(scene, e, d, min_time)
            row["torch_control_steps_per_s"] = e / r["seconds_per_control_step"]
            row["torch_substeps_per_s"] = e * sub / r["seconds_per_control_step"]
            row["torch_ms_per_step"] = 1e3 * r["seconds_per_control_step"]
            best = max(v for k, v in row.items() if k.startswith("warp") and k.endswith("_control_steps_per_s"))
            row["speedup_vs_torch"] = best / row["torch_control_steps_per_s"]
        rows.append(row)
        log("  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
    return {
        "benchmark": "sim",
        "device": str(d),
        "device_name": device_name(d),
        "scene": scene.name,
        "vehicle": scene.vehicle.name,
        "substeps_per_control_step": sub,
        "dt_s": scene.simulation.dt,
        "wind": "none (hovering worlds: no world terminates while timed)",
        "baseline": "wpcanode.torch_reference.TorchQuadrotor (plain torch, eager), same device",
        "results": rows,
        "warp_version": wp.__version__,
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "wpcanode_version": __version__,
        "numpy_version": np.__version__,
    }
