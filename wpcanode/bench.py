"""Benchmarks of any robot with a baseline measured in the same run on the same device: ``bench_sim``
(physics substeps and control steps per second against the number of worlds, the robot's plain
torch step as the baseline) and ``bench_mppi`` (one MPPI iteration with a NODE State Net on the
robot's layout and cost: Warp planner against plain torch, torch with CUDA graphs and pytorch_mppi)."""

from __future__ import annotations

import platform
import time
from dataclasses import replace

import numpy as np
import torch
import warp as wp

from . import __version__
from .kernels import node as nk
from .learning.models import ContextDynamics, ModelConfig
from .planning.mppi import MPPI, MPPIConfig, mppi_step_torch
from .planning.warp_dynamics import WarpStateNet
from .robot import Robot, SimBaseline

__all__ = ["bench_mppi", "bench_sim", "device_name"]


def device_name(device) -> str:
    d = wp.get_device(device)
    if d.is_cuda:
        return torch.cuda.get_device_name(d.ordinal)
    return platform.processor() or platform.machine()


def format_row(row: dict) -> str:
    return "  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items())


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


def bench_warp(robot: Robot, scene, worlds: int, device, min_time: float, graph: bool) -> dict:
    t0 = time.perf_counter()
    env = robot.make_env(scene, worlds, device=device, max_steps=2**30)
    env.reset(0, initial_state=robot.bench_state(scene, worlds))
    command = wp.array(
        np.tile(np.asarray(robot.bench_action(scene), np.float32), (worlds, 1)), dtype=float, device=env.device
    )
    if graph:
        g = env.capture_step(command)
        step = lambda: wp.capture_launch(g)  # noqa: E731
    else:
        step = lambda: env.step(command)  # noqa: E731
    step()
    wp.synchronize_device(env.device)
    first = time.perf_counter() - t0  # making the worlds and the first step: kernel compiles or cache loads
    seconds, reps = _time_loop(step, lambda: wp.synchronize_device(env.device), min_time, 10)
    return {"seconds_per_control_step": seconds, "reps": reps, "first_step_s": first}


def bench_baseline(robot: Robot, scene, worlds: int, device, min_time: float) -> tuple[dict, SimBaseline]:
    baseline = robot.sim_baseline(scene, worlds, wp.get_device(device))
    with torch.no_grad():
        seconds, reps = _time_loop(baseline.step, baseline.sync, min_time, 3)
    return {"seconds_per_control_step": seconds, "reps": reps}, baseline


def bench_sim(
    robot: Robot, scene, device, worlds: list[int], baseline_max_worlds: int, min_time: float = 1.0, log=print
) -> dict:
    """Time the Warp world (eager, and graph-captured on CUDA) and the robot's baseline for each E."""
    d = wp.get_device(device)
    sub = robot.substeps(scene)
    rows, about = [], None
    for e in worlds:
        row = {"worlds": e}
        for mode, graph in (("warp_eager", False), ("warp_graph", True)) if d.is_cuda else (("warp_eager", False),):
            r = bench_warp(robot, scene, e, d, min_time, graph)
            row[f"{mode}_control_steps_per_s"] = e / r["seconds_per_control_step"]
            row[f"{mode}_substeps_per_s"] = e * sub / r["seconds_per_control_step"]
            row[f"{mode}_ms_per_step"] = 1e3 * r["seconds_per_control_step"]
            row[f"{mode}_first_step_s"] = r["first_step_s"]
        if e <= baseline_max_worlds:
            r, baseline = bench_baseline(robot, scene, e, d, min_time)
            name, about = baseline.name, baseline.about
            row[f"{name}_control_steps_per_s"] = e / r["seconds_per_control_step"]
            row[f"{name}_substeps_per_s"] = e * sub / r["seconds_per_control_step"]
            row[f"{name}_ms_per_step"] = 1e3 * r["seconds_per_control_step"]
            best = max(v for k, v in row.items() if k.startswith("warp") and k.endswith("_control_steps_per_s"))
            row[f"speedup_vs_{name}"] = best / row[f"{name}_control_steps_per_s"]
        rows.append(row)
        log(format_row(row))
    return {
        "benchmark": "sim",
        "robot": robot.name,
        "device": str(d),
        "device_name": device_name(d),
        "scene": scene.name,
        **robot.describe(scene),
        "substeps_per_control_step": sub,
        "dt_s": scene.dt,
        "context": "the robot's default (no disturbance): no world terminates while timed",
        "baseline": about,
        "results": rows,
        "warp_version": wp.__version__,
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "wpcanode_version": __version__,
        "numpy_version": np.__version__,
    }


# -- MPPI --------------------------------------------------------------------------------------------


def _torch_device(device) -> torch.device:
    d = wp.get_device(device)
    return torch.device(f"cuda:{d.ordinal}" if d.is_cuda else "cpu")


def _bench_model(robot: Robot, hidden: tuple[int, ...], integrator: str, device, dt: float) -> ContextDynamics:
    """A State Net of the benchmark's architecture on the robot's model layout (seeded initial
    weights: the timing does not depend on training)."""
    torch.manual_seed(0)
    layout = robot.layout.select(robot.model_blocks)
    return (
        ContextDynamics(ModelConfig(hidden=hidden, integrator=integrator), layout, dt=dt)
        .to(_torch_device(device))
        .eval()
    )


def _problem(robot: Robot, scene, model: ContextDynamics, e: int, horizon: int, device):
    """At rest at the robot's bench state, the robot's first task: states (E, nx), latents (E, nz),
    reference (E, H, R), bounds, nominal action."""
    x = robot.bench_state(scene, e)[:, model.layout.columns_in(robot.layout)]
    task = robot.make_task(scene, robot.tasks[0], e, device)
    cost = robot.stage_cost(model.layout)
    ref = wp.zeros((e, horizon, cost.reference_width), dtype=float, device=device)
    task.write_horizon_reference(wp.zeros(e, dtype=wp.int32, device=device), ref)
    low, high = (np.asarray(b, np.float32).tolist() for b in robot.action_bounds(scene))
    return (
        x,
        np.zeros((e, model.nz), np.float32),
        ref.numpy(),
        low,
        high,
        np.asarray(robot.nominal_action(scene), np.float32).tolist(),
        cost,
    )


def bench_mppi_warp(
    robot: Robot, scene, model, config: MPPIConfig, e: int, device, min_time: float, graph: bool, layout=None
) -> float:
    x0, z0, ref, low, high, nominal, cost = _problem(robot, scene, model, e, config.horizon, device)
    planner = MPPI(WarpStateNet(model, device, layout), config, cost, e, low, high, nominal)
    planner.reference.assign(ref)
    x, z = wp.array(x0, dtype=float, device=device), wp.array(z0, dtype=float, device=device)
    if graph:
        planner.command(x, z, planner.reference)  # compile outside the capture
        with wp.ScopedCapture(device=device) as cap:
            planner.command(x, z, planner.reference)
        step = lambda: wp.capture_launch(cap.graph)  # noqa: E731
    else:
        step = lambda: planner.command(x, z, planner.reference)  # noqa: E731
    return _time_loop(step, lambda: wp.synchronize_device(device), min_time, 3)[0]


def bench_mppi_torch(
    robot: Robot, scene, model, config: MPPIConfig, e: int, device, min_time: float, graph: bool
) -> float:
    """The same MPPI step (wpcanode.planning.mppi.mppi_step_torch) with torch's RNG, eager or in a CUDA graph."""
    dev = _torch_device(device)
    x0, z0, ref0, low, high, u_nominal, cost = _problem(robot, scene, model, e, config.horizon, device)
    k, h, nu = config.num_samples, config.horizon, model.nu
    t = lambda a: torch.tensor(np.asarray(a, np.float32), device=dev)  # noqa: E731
    x, z, u_low, u_high, u_ref, sigma, ref = t(x0), t(z0), t(low), t(high), t(u_nominal), t(config.noise_sigma), t(ref0)
    nominal, last = u_ref.repeat(e, h, 1), u_ref.repeat(e, 1)

    def step():
        noise = torch.randn(e, k, h, nu, device=dev) * sigma
        action, next_nominal, _ = mppi_step_torch(
            model, config, cost.torch, x, z, nominal, last, noise, ref, u_low, u_high, u_ref
        )
        nominal.copy_(next_nominal)
        last.copy_(action)

    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    with torch.no_grad():
        if graph:
            side = torch.cuda.Stream(dev)
            side.wait_stream(torch.cuda.current_stream(dev))
            with torch.cuda.stream(side):
                for _ in range(3):
                    step()
            torch.cuda.current_stream(dev).wait_stream(side)
            g = torch.cuda.CUDAGraph()
            with torch.cuda.graph(g):
                step()
            return _time_loop(g.replay, sync, min_time, 3)[0]
        return _time_loop(step, sync, min_time, 3)[0]


def bench_pytorch_mppi(robot: Robot, scene, model, config: MPPIConfig, e: int, device, min_time: float) -> float:
    """pytorch_mppi (MPPI for E = 1, MPPI_Batched otherwise) with the same model as its dynamics and
    the robot's state cost against the first step's reference."""
    import pytorch_mppi

    dev = _torch_device(device)
    x0, z0, ref0, low, high, hover, cost = _problem(robot, scene, model, e, config.horizon, device)
    z = torch.tensor(z0[:1], device=dev)
    ref_row = torch.tensor(ref0[0, 0], device=dev)

    def dynamics(s, a):
        return model.step(s, a, z.expand(s.shape[0], -1))

    def running_cost(s, a):
        return cost.torch(s, ref_row.expand(s.shape[0], -1), config)

    common = dict(
        nx=model.nx,
        noise_sigma=torch.diag(torch.tensor(config.noise_sigma, device=dev) ** 2),
        num_samples=config.num_samples,
        horizon=config.horizon,
        device=dev,
        lambda_=config.lambda_,
        u_min=torch.tensor(low, device=dev),
        u_max=torch.tensor(high, device=dev),
        u_init=torch.tensor(hover, device=dev),
    )
    state = torch.tensor(x0, device=dev)
    if e == 1:
        ctrl = pytorch_mppi.MPPI(dynamics, running_cost, **common)
        state = state[0]
    else:
        ctrl = pytorch_mppi.MPPI_Batched(dynamics, running_cost, num_envs=e, **common)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    with torch.no_grad():
        return _time_loop(lambda: ctrl.command(state), sync, min_time, 3)[0]


def bench_mppi(
    robot: Robot,
    scene,
    device,
    cases: list[tuple[int, int, int]],
    hidden=(128, 128, 128),
    integrator: str = "euler",
    min_time: float = 1.0,
    variants: list | None = None,
    baselines: bool = True,
    log=print,
) -> dict:
    """Per-step latency and NODE evaluations per second of one MPPI iteration for each (E, K, H):
    the Warp planner (eager, and graph-captured on CUDA; ``variants``: kernels/node.py TileLayouts
    on CUDA), the same step in plain torch (eager, CUDA graph) and pytorch_mppi."""
    d = wp.get_device(device)
    model = _bench_model(robot, tuple(hidden), integrator, d, scene.dt)
    stages = len(nk.RK_STAGES[integrator][0])
    variants = variants or [None]  # the layout WarpStateNet picks for the device
    rows_out = []
    for e, k, h in cases:
        config = replace(scene.mppi, num_samples=k, horizon=h)
        evals = e * k * h * stages
        row: dict = {"envs": e, "samples": k, "horizon": h, "node_evals_per_step": evals}
        timings: dict[str, float] = {}
        if d.is_cuda:
            row["auto_layout"] = list(WarpStateNet(model, d).layout)
            for lay in variants:
                tag = (
                    "auto"
                    if lay is None
                    else f"rows{lay.rows}_threads{lay.threads}_{'preload' if lay.preload else 'per_layer'}"
                )
                for mode, graph in (("eager", False), ("graph", True)):
                    try:
                        timings[f"warp_{mode}_{tag}"] = bench_mppi_warp(
                            robot, scene, model, config, e, d, min_time, graph, lay
                        )
                    except Exception as err:  # a tile layout the GPU cannot hold: recorded, not fatal
                        row[f"warp_{mode}_{tag}_error"] = f"{type(err).__name__}: {err}"[:300]
        else:
            timings["warp_eager"] = bench_mppi_warp(robot, scene, model, config, e, d, min_time, False)
        if baselines:
            timings["torch_eager"] = bench_mppi_torch(robot, scene, model, config, e, d, min_time, False)
            if d.is_cuda:
                timings["torch_graph"] = bench_mppi_torch(robot, scene, model, config, e, d, min_time, True)
            try:
                timings["pytorch_mppi"] = bench_pytorch_mppi(robot, scene, model, config, e, d, min_time)
            except ImportError:
                row["pytorch_mppi_error"] = "pytorch_mppi is not installed (pip install pytorch_mppi)"
        for name, seconds in timings.items():
            row[f"{name}_ms_per_step"] = 1e3 * seconds
            row[f"{name}_node_evals_per_s"] = evals / seconds
        warp = {n: s for n, s in timings.items() if n.startswith("warp")}
        if warp:
            best = min(warp, key=warp.get)
            row["warp_best"], row["warp_best_ms_per_step"] = best, 1e3 * warp[best]
            for name in ("torch_eager", "torch_graph", "pytorch_mppi"):
                if name in timings:
                    row[f"speedup_vs_{name}"] = timings[name] / warp[best]
        rows_out.append(row)
        log(format_row(row))
    return {
        "benchmark": "mppi",
        "robot": robot.name,
        "device": str(d),
        "device_name": device_name(d),
        "scene": scene.name,
        "model": {
            "state_net_hidden": list(hidden),
            "activation": model.config.activation,
            "integrator": integrator,
            "nx": model.nx,
            "nu": model.nu,
            "nz": model.nz,
        },
        "step": "one MPPI iteration: noise, E K rollouts over H with costs, softmax weights, update, apply + shift",
        "baselines": {
            "torch_eager": "wpcanode.planning.mppi.mppi_step_torch, same model and costs, torch.randn noise",
            "torch_graph": "the same step captured in torch.cuda.CUDAGraph",
            "pytorch_mppi": "pytorch_mppi.MPPI (E = 1) / MPPI_Batched, same model as dynamics, the robot's state cost",
        },
        "results": rows_out,
        "warp_version": wp.__version__,
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "wpcanode_version": __version__,
    }
