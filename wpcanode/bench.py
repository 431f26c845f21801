"""Benchmarks of any robot with a baseline measured in the same run on the same device: ``bench_sim``
(physics substeps and control steps per second against the number of worlds, the robot's plain
torch step as the baseline) and ``bench_mppi`` (one MPPI iteration with a NODE State Net on the
robot's layout and cost: Warp planner against plain torch, torch with CUDA graphs and pytorch_mppi);
``bench_controller``: the compute time per control step of controllers in the loop (the paper's
compute-time column)."""

from __future__ import annotations

import contextlib
import platform
import time
from dataclasses import replace

import numpy as np
import torch
import warp as wp

from . import __version__
from .kernels import node as node_kernels
from .learning.models import ContextDynamics, ModelConfig
from .planning.mppi import MPPI, MPPIConfig, TorchDynamics, mppi_step_torch
from .planning.warp_dynamics import WarpStateNet
from .robot import Robot, SimBaseline

__all__ = ["bench_controller", "bench_mppi", "bench_sim", "device_name"]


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
    env.reset(0, initial_state=robot.bench.bench_state(scene, worlds))
    command = wp.array(
        np.tile(np.asarray(robot.bench.bench_action(scene), np.float32), (worlds, 1)), dtype=float, device=env.device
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
    baseline = robot.bench.sim_baseline(scene, worlds, wp.get_device(device))
    with torch.no_grad():
        seconds, reps = _time_loop(baseline.step, baseline.sync, min_time, 3)
    return {"seconds_per_control_step": seconds, "reps": reps}, baseline


def bench_sim(
    robot: Robot, scene, device, worlds: list[int], baseline_max_worlds: int, min_time: float = 1.0, log=print
) -> dict:
    """Time the Warp world (eager, and graph-captured on CUDA) and the robot's baseline for each E."""
    d = wp.get_device(device)
    sub = robot.bench.substeps(scene)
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
        **robot.data.describe(scene),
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
    x = robot.bench.bench_state(scene, e)[:, model.layout.columns_in(robot.layout)]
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


def _warp_planner(model, config: MPPIConfig, e: int, device, problem, layout=None, precision: str = "fp32",
                  torch_rollouts: bool = False):  # fmt: skip
    """The Warp planner of ``model`` on a _problem (its reference filled) and the problem's x, z arrays;
    its rollouts in the fused kernel, or with ``torch_rollouts`` in torch (TorchDynamics)."""
    x0, z0, ref, low, high, nominal, cost = problem
    dynamics = TorchDynamics(model, device) if torch_rollouts else WarpStateNet(model, device, layout, precision)
    planner = MPPI(dynamics, config, cost, e, low, high, nominal)
    planner.reference.assign(ref)
    return planner, wp.array(x0, dtype=float, device=device), wp.array(z0, dtype=float, device=device)


def bench_mppi_warp(
    robot: Robot,
    scene,
    model,
    config: MPPIConfig,
    e: int,
    device,
    min_time: float,
    graph: bool,
    layout=None,
    precision: str = "fp32",
    torch_rollouts: bool = False,
) -> tuple[float, float]:
    """(seconds per MPPI iteration of the Warp planner, seconds of its first call: building the
    planner and the first command, kernel compilation or cache load included); ``torch_rollouts``:
    its rollouts in torch (eager only)."""
    problem = _problem(robot, scene, model, e, config.horizon, device)
    t0 = time.perf_counter()
    planner, x, z = _warp_planner(model, config, e, device, problem, layout, precision, torch_rollouts)
    planner.command(x, z, planner.reference)  # compiles outside a capture
    wp.synchronize_device(device)
    first = time.perf_counter() - t0
    if graph:
        with wp.ScopedCapture(device=device) as cap:
            planner.command(x, z, planner.reference)
        step = lambda: wp.capture_launch(cap.graph)  # noqa: E731
    else:
        step = lambda: planner.command(x, z, planner.reference)  # noqa: E731
    return _time_loop(step, lambda: wp.synchronize_device(device), min_time, 3)[0], first


def kernel_times(robot: Robot, scene, model, config: MPPIConfig, e: int, device, layout, precision: str,
                 reps: int = 5) -> dict:  # fmt: skip
    """Where one Warp MPPI iteration's GPU time goes (CUDA): each kernel's mean milliseconds per
    iteration over ``reps`` eager iterations, from Warp's CUDA activity timing (wp.ScopedTimer with
    cuda_filter=TIMING_KERNEL); kernels by name, launches of one name summed."""
    problem = _problem(robot, scene, model, e, config.horizon, device)
    planner, x, z = _warp_planner(model, config, e, device, problem, layout, precision)
    planner.command(x, z, planner.reference)  # compiled and warm before the timing
    wp.synchronize_device(device)
    with wp.ScopedTimer("mppi", print=False, cuda_filter=wp.TIMING_KERNEL, synchronize=True) as timer:
        for _ in range(reps):
            planner.command(x, z, planner.reference)
    out: dict[str, float] = {}
    for r in timer.timing_results:
        out[r.name] = out.get(r.name, 0.0) + r.elapsed / reps
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def matmul_flops(model) -> int:
    """Multiply-add FLOPs (2 per multiply-add) of one State Net evaluation: the GEMMs alone."""
    linears = [m for m in model.state_net if isinstance(m, torch.nn.Linear)]
    return sum(2 * m.in_features * m.out_features for m in linears)


def precision_accuracy(
    robot: Robot, scene, model, config: MPPIConfig, e: int, device, precision: str, layout=None
) -> dict:
    """The accuracy check of a rollout precision against fp32 on one MPPI iteration with the same
    state, noise (same seed), nominal and tile layout: the samples' costs (relative error: median,
    99th percentile, max) and the chosen action (largest difference in units of the noise's sigma)."""
    problem = _problem(robot, scene, model, e, config.horizon, device)
    costs, actions = [], []
    for p in ("fp32", precision):
        planner, x, z = _warp_planner(model, config, e, device, problem, layout, p)
        actions.append(planner.command(x, z, planner.reference).numpy().astype(np.float64))
        costs.append(planner.cost.numpy().astype(np.float64))
    rel = np.abs(costs[1] - costs[0]) / np.maximum(np.abs(costs[0]), 1e-12)
    sigma = np.asarray(config.noise_sigma, np.float64)
    return {
        "cost_rel_error_median": float(np.median(rel)),
        "cost_rel_error_p99": float(np.percentile(rel, 99)),
        "cost_rel_error_max": float(rel.max()),
        "action_error_in_sigma_max": float((np.abs(actions[1] - actions[0]) / sigma).max()),
    }


@contextlib.contextmanager
def torch_precision(precision: str, dev: torch.device):
    """torch's matmuls at a rollout precision: fp32 as is, TF32 (allow_tf32), or fp16/bf16 autocast."""
    if precision == "tf32":
        before = torch.backends.cuda.matmul.allow_tf32
        torch.backends.cuda.matmul.allow_tf32 = True
        try:
            yield
        finally:
            torch.backends.cuda.matmul.allow_tf32 = before
    elif precision in ("fp16", "bf16"):
        half = torch.float16 if precision == "fp16" else torch.bfloat16
        with torch.autocast(dev.type, dtype=half, cache_enabled=False):  # no weight cache across a graph
            yield
    else:
        yield


def bench_mppi_torch(
    robot: Robot,
    scene,
    model,
    config: MPPIConfig,
    e: int,
    device,
    min_time: float,
    graph: bool,
    precision: str = "fp32",
    compiled: bool = False,
) -> float:
    """The same MPPI step (wpcanode.planning.mppi.mppi_step_torch) with torch's RNG, eager or in a
    CUDA graph, at a precision (torch_precision), optionally torch.compile'd (then captured too)."""
    dev = _torch_device(device)
    x0, z0, ref0, low, high, u_nominal, cost = _problem(robot, scene, model, e, config.horizon, device)
    k, h, nu = config.num_samples, config.horizon, model.nu
    t = lambda a: torch.tensor(np.asarray(a, np.float32), device=dev)  # noqa: E731
    x, z, u_low, u_high, u_ref, sigma, ref = t(x0), t(z0), t(low), t(high), t(u_nominal), t(config.noise_sigma), t(ref0)
    nominal, last = u_ref.repeat(e, h, 1), u_ref.repeat(e, 1)

    def plan(noise):
        with torch_precision(precision, dev):
            action, next_nominal, _ = mppi_step_torch(
                model, config, cost.torch, x, z, nominal, last, noise, ref, u_low, u_high, u_ref
            )
        return action.float(), next_nominal.float()

    plan = torch.compile(plan) if compiled else plan

    def step():
        action, next_nominal = plan(torch.randn(e, k, h, nu, device=dev) * sigma)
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


def tag_of(layout) -> str:
    """A tile layout's name in the benchmark's keys ("auto": the one WarpStateNet picks)."""
    if layout is None:
        return "auto"
    return f"rows{layout.rows}_threads{layout.threads}_{'preload' if layout.preload else 'per_layer'}"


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
    precisions: tuple[str, ...] = ("fp32",),
    torch_compile: tuple[str, ...] = (),
    log=print,
) -> dict:
    """Per-step latency and NODE evaluations per second of one MPPI iteration for each (E, K, H):
    the Warp planner at each of ``precisions`` (eager, and graph-captured on CUDA; ``variants``:
    kernels/node.py TileLayouts on CUDA) with its first-call time and, for the reduced precisions,
    its accuracy against fp32 (precision_accuracy); the same step in plain torch (eager fp32; on CUDA
    a CUDA graph at each precision; torch.compile + graph at each of ``torch_compile``) and pytorch_mppi."""
    d = wp.get_device(device)
    model = _bench_model(robot, tuple(hidden), integrator, d, scene.dt)
    stages = len(node_kernels.RK_STAGES[integrator][0])
    variants = variants or [None]  # the layout WarpStateNet picks for the device
    flops = matmul_flops(model)
    rows_out = []
    for e, k, h in cases:
        config = replace(scene.mppi, num_samples=k, horizon=h)
        evals = e * k * h * stages
        row: dict = {"envs": e, "samples": k, "horizon": h, "node_evals_per_step": evals}
        row["matmul_flops_per_eval"] = flops
        timings: dict[str, float] = {}
        layout_of: dict[str, object] = {}  # timing name -> its tile layout
        for prec in precisions:
            modes = (("eager", False), ("graph", True)) if d.is_cuda else (("eager", False),)
            if d.is_cuda:
                row[f"auto_layout_{prec}"] = list(WarpStateNet(model, d, precision=prec).layout)
            for lay in variants:
                tag = tag_of(lay)
                for mode, graph in modes:
                    name = f"warp_{mode}_{prec}_{tag}"
                    layout_of[name] = lay
                    try:
                        timings[name], first = bench_mppi_warp(
                            robot, scene, model, config, e, d, min_time, graph, lay, prec
                        )
                        row.setdefault(f"first_call_s_{prec}", first)  # the first build of this precision
                        # as it comes: a run cut off later keeps what it measured in its log
                        log(f"  {e}x{k}x{h} {name}: {1e3 * timings[name]:.4g} ms per step (first call {first:.2f} s)")
                    except Exception as err:  # a tile layout the GPU cannot hold: recorded, not fatal
                        row[f"{name}_error"] = f"{type(err).__name__}: {err}"[:300]
                        log(f"  {e}x{k}x{h} {name}: {row[f'{name}_error']}")
            if d.is_cpu and prec == "fp32":  # the planner as the controllers run it here (mppi.rollouts = auto)
                timings["warp_eager_fp32_torch_rollouts"] = bench_mppi_warp(
                    robot, scene, model, config, e, d, min_time, False, torch_rollouts=True
                )[0]
            if prec != "fp32":  # in the first layout that ran at this precision
                ran = [layout_of[n] for n in timings if n.startswith(f"warp_eager_{prec}_")]
                try:
                    row[f"accuracy_{prec}"] = precision_accuracy(
                        robot, scene, model, config, e, d, prec, ran[0] if ran else variants[0]
                    )
                except Exception as err:  # no layout fits: recorded, not fatal
                    row[f"accuracy_{prec}_error"] = f"{type(err).__name__}: {err}"[:300]
        if baselines:
            timings["torch_eager_fp32"] = bench_mppi_torch(robot, scene, model, config, e, d, min_time, False)
            for prec in precisions if d.is_cuda else ():
                timings[f"torch_graph_{prec}"] = bench_mppi_torch(
                    robot, scene, model, config, e, d, min_time, True, prec
                )
            for prec in torch_compile if d.is_cuda else ():
                try:
                    timings[f"torch_compile_graph_{prec}"] = bench_mppi_torch(
                        robot, scene, model, config, e, d, min_time, True, prec, compiled=True
                    )
                except Exception as err:  # recorded, not fatal
                    row[f"torch_compile_graph_{prec}_error"] = f"{type(err).__name__}: {err}"[:300]
            try:
                timings["pytorch_mppi"] = bench_pytorch_mppi(robot, scene, model, config, e, d, min_time)
            except ImportError:
                row["pytorch_mppi_error"] = "pytorch_mppi is not installed (pip install pytorch_mppi)"
        for name, seconds in timings.items():
            row[f"{name}_ms_per_step"] = 1e3 * seconds
            row[f"{name}_node_evals_per_s"] = evals / seconds
        for prec in ("", *precisions):  # the best Warp variant overall, then per precision
            warp = {n: s for n, s in timings.items() if n.startswith("warp") and (not prec or f"_{prec}_" in n)}
            if not warp:
                continue
            best = min(warp, key=warp.get)
            suffix = f"_{prec}" if prec else ""
            row[f"warp_best{suffix}"], row[f"warp_best{suffix}_ms_per_step"] = best, 1e3 * warp[best]
            row[f"warp_best{suffix}_matmul_tflops"] = evals * flops / warp[best] / 1e12
            if prec and d.is_cuda:  # where the best layout's iteration goes, kernel by kernel
                try:
                    row[f"kernels_ms_{prec}"] = kernel_times(robot, scene, model, config, e, d, layout_of[best], prec)
                except Exception as err:  # recorded, not fatal
                    row[f"kernels_ms_{prec}_error"] = f"{type(err).__name__}: {err}"[:300]
            against = (
                (f"torch_graph_{prec}", f"torch_compile_graph_{prec}") if prec else ("torch_eager_fp32", "pytorch_mppi")
            )
            for name in against:
                if name in timings:
                    row[f"speedup_vs_{name}"] = timings[name] / warp[best]
        rows_out.append(row)
        log(format_row({k: v for k, v in row.items() if not isinstance(v, dict)}))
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
        "matmul_tflops": "State Net GEMM FLOPs per iteration (node_evals_per_step x matmul_flops_per_eval) / its "
        "time: the rate the whole iteration reaches, to hold against the GPU's peak at that precision",
        "kernels_ms_P": "CUDA: the best layout's eager iteration, each kernel's mean ms (Warp activity timing)",
        "precisions": {
            "fp32": "Warp's own tile GEMM, fp32 (no MathDx)",
            "tf32": "cuBLASDx GEMMs, fp32 tiles, TF32 operands, fp32 accumulation",
            "fp16": "cuBLASDx GEMMs, fp16 weights and layer inputs; fp32 accumulation, bias, activation, state, cost",
            "bf16": "as fp16 with bf16",
        },
        "warp_eager_fp32_torch_rollouts": "CPU: the planner as the controllers run it there (mppi.rollouts = auto): "
        "the same MPPI, its rollouts as batched torch GEMMs (TorchDynamics)",
        "baselines": {
            "torch_eager_fp32": "wpcanode.planning.mppi.mppi_step_torch, same model and costs, torch.randn noise",
            "torch_graph_P": "the same step captured in torch.cuda.CUDAGraph at precision P: fp32; tf32 "
            "(torch.backends.cuda.matmul.allow_tf32); fp16 / bf16 (torch.autocast)",
            "torch_compile_graph_P": "the same step through torch.compile (default mode), then captured",
            "pytorch_mppi": "pytorch_mppi.MPPI (E = 1) / MPPI_Batched, same model as dynamics, the robot's state cost",
        },
        "results": rows_out,
        "warp_version": wp.__version__,
        "torch_version": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "wpcanode_version": __version__,
    }


# -- controllers -------------------------------------------------------------------------------------


def bench_controller(robot: Robot, scene, controllers: list[tuple[str, str | None]], device, envs: int = 1,
                     steps: int = 100, log=print) -> dict:  # fmt: skip
    """Per control step, the time of each controller's call (observation, inference or planning, the
    action on the device; not the world step) in a closed loop of ``envs`` episodes of the robot's
    first task in its default context: median and 90th percentile over ``steps`` steps after 5
    warm-up steps (kernel and module loads)."""
    from .evaluate import make_controller

    d = wp.get_device(device)
    sync = lambda: wp.synchronize_device(d)  # noqa: E731
    rows = []
    for name, model in controllers:
        env = robot.make_env(scene, envs, context=robot.cli.default_context, device=d, max_steps=steps + 10)
        task = robot.make_task(scene, robot.tasks[0], envs, d)
        ctrl = make_controller(name, env, task, model)
        env.reset(0, initial_state=task.episode_starts(-(-envs // task.starts_per_seed))[:envs])
        ctrl.reset()
        times = []
        for k in range(steps + 5):
            task.write_reference(env.step_count)
            sync()
            t0 = time.perf_counter()
            u = ctrl()
            sync()
            times.append(time.perf_counter() - t0)
            env.step(u)
        t = np.array(times[5:]) * 1e3
        row = {"controller": name, "model": model, "envs": envs, "steps": steps,
               "ms_per_step_median": float(np.median(t)), "ms_per_step_p90": float(np.percentile(t, 90))}  # fmt: skip
        rows.append(row)
        log(format_row(row))
    return {
        "benchmark": "controller",
        "robot": robot.name,
        "device": str(d),
        "device_name": device_name(d),
        "scene": scene.name,
        "task": robot.tasks[0],
        "context": robot.cli.default_context,
        "mppi": {"num_samples": scene.mppi.num_samples, "horizon": scene.mppi.horizon, "rollouts": scene.mppi.rollouts},
        "results": rows,
        "torch_threads": torch.get_num_threads(),
        "warp_version": wp.__version__,
        "torch_version": torch.__version__,
        "wpcanode_version": __version__,
    }
