"""Command line: ``wpcanode demo | collect | train | eval | render | bench | fly | vehicle``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .config import ConfigError


def _scene_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default="quadrotor", help="scene name in scenes/ or a .toml path (default: quadrotor)")
    p.add_argument("--vehicle", default=None, help="vehicle name in scenes/vehicles or a .toml path (default: the scene's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scene value, e.g. simulation.substeps=20 or vehicle.mass=1.2")
    p.add_argument("--device", default=None, help="Warp device: cpu, cuda, cuda:N (default: Warp's default)")


def _eval_args(p: argparse.ArgumentParser) -> None:
    _scene_args(p)
    p.add_argument("--task", default="goal", help="goal | circle")
    p.add_argument("--wind", default="sinusoid", help="none | train | constant:F | constant:Fx,Fy,Fz | sinusoid | fan | alpha:A")
    p.add_argument("--controller", default="pid", help="pid | mppi-oracle (MPPI through the true simulator) | mppi (with --model CKPT) | mppi-fixed (Fixed NODE: Phase 1 CKPT, z = g(e_0)); scene [mppi] settings")
    p.add_argument("--model", default=None, help="checkpoint directory for --controller mppi (Phase 1: privileged latent; Phase 2: adaptive module)")
    p.add_argument("--seeds", type=int, default=1, help="episodes per start vertex (default 1: 8 episodes)")
    p.add_argument("--seed", type=int, default=0)


def _link_args(p: argparse.ArgumentParser) -> None:
    """What both ends of the MAVLink link take (wpcanode fly, wpcanode vehicle)."""
    p.add_argument("--max-thrust", type=float, default=None, help="N at normalised thrust 1 (default: the vehicle file's motors' total; "
                   "a real vehicle: m g / MPC_THR_HOVER)")
    p.add_argument("--tlog", default=None, help=".tlog of everything sent and received (fly's default: fly-<time>.tlog)")
    p.add_argument("--signing-key", default=None, help="64 hex digits: MAVLink 2 signing (unsigned packets refused)")
    p.add_argument("--drop", type=float, default=0.0, help="fault injection: drop probability of each packet in and out")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="wpcanode", description="Warp simulation and planning for context-aware Neural ODE dynamics.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("demo", help="the embedded default: the shipped learned model in MPPI (and the PID reference) in the paper's test winds")
    p.add_argument("--device", default=None)
    p.add_argument("--out", default="wpcanode-demo", help="output directory (default: wpcanode-demo)")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--models", default=None, help="directory with phase1/ and phase2/ checkpoints (default: the shipped scenes/models/quadrotor)")
    p.add_argument("--samples", type=int, default=128, help="MPPI samples K (default 128: minutes on 2 CPU cores)")

    p = sub.add_parser("collect", help="collect a transition dataset with random initial states and random actions")
    _scene_args(p)
    p.add_argument("--worlds", type=int, required=True, help="worlds stepped in parallel")
    p.add_argument("--steps", type=int, default=50, help="transitions per trajectory (paper: 50)")
    p.add_argument("--trajectories", type=int, required=True)
    p.add_argument("--wind", default="train")
    p.add_argument("--policy", default="random", help="random | mppi-oracle (on-policy: the oracle MPPI flying the goal task, epsilon-random)")
    p.add_argument("--epsilon", type=float, default=0.5, help="mppi-oracle: probability of a random action per hold block")
    p.add_argument("--out", required=True, help="new dataset directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("train", help="Phase 1 (f and g with privileged e) or Phase 2 (the adaptive module h) training")
    p.add_argument("--phase", type=int, required=True, choices=(1, 2))
    p.add_argument("--data", required=True, help="dataset directory from 'wpcanode collect'")
    p.add_argument("--out", required=True, help="new checkpoint directory")
    p.add_argument("--config", default="quadrotor", help="training config in scenes/train (quadrotor, quadrotor-small, quadrotor-mlp) or a .toml path")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value, e.g. phase1.epochs=5")
    p.add_argument("--init", default=None, help="Phase 2: the Phase 1 checkpoint directory")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:N)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser("eval", help="closed-loop evaluation of every episode of a condition in parallel")
    _eval_args(p)
    p.add_argument("--json", required=True, help="metrics JSON to write")
    p.add_argument("--png", default=None, help="also write a trajectory plot")
    p.add_argument("--graph", action="store_true", help="capture the whole control step once and replay it (not with --png)")
    p.add_argument("--online", action="store_true", help="fine-tune the learned model during the episodes (replay buffer, epsilon-random actions)")
    p.add_argument("--online-epsilon", type=float, default=0.1, help="--online: probability of a random action per step")
    p.add_argument("--online-every", type=int, default=10, help="--online: control steps between fine-tuning updates")
    p.add_argument("--online-lr", type=float, default=1e-4, help="--online: learning rate")

    p = sub.add_parser("render", help="run a condition and export it as time-sampled USD and a PNG plot")
    _eval_args(p)
    p.add_argument("--usd", default=None, help="USD file (.usda or .usd)")
    p.add_argument("--png", default=None, help="PNG file")

    p = sub.add_parser("fly", help="fly the planner against a PX4-style autopilot in OFFBOARD over MAVLink 2 (docs/mavlink.md)")
    _scene_args(p)
    p.add_argument("--connect", default="udpin:0.0.0.0:14540", help="pymavlink address (default udpin:0.0.0.0:14540, PX4's offboard port)")
    p.add_argument("--model", default="oracle", help="a Phase 2 checkpoint directory, or 'oracle' (plans through the nominal simulator)")
    p.add_argument("--task", default="hover", help="hover | circle (about --goal)")
    p.add_argument("--goal", default="0,0,1", help="x,y,z in m, world ENU (default 0,0,1)")
    p.add_argument("--duration", type=float, default=10.0, help="s of planned flight before --on-exit")
    p.add_argument("--on-exit", default="land", help="land | disarm (also on Ctrl-C)")
    p.add_argument("--rate", type=float, default=50.0, help="setpoint stream rate, Hz")
    _link_args(p)
    p.add_argument("--stale-after", type=float, default=0.25, help="s without telemetry before holding")
    p.add_argument("--timeout", type=float, default=5.0, help="s to find the autopilot / longest heartbeat gap")
    p.add_argument("--lockstep", action="store_true", help="for a lock-step vehicle: one setpoint per attitude message, no repeating stream")
    p.add_argument("--json", default=None, help="flight summary JSON")

    p = sub.add_parser("vehicle", help="a PX4-like simulated quadrotor on MAVLink 2 around the Warp world, for 'wpcanode fly'")
    _scene_args(p)
    p.add_argument("--connect", default="udpout:127.0.0.1:14540", help="pymavlink address (default udpout:127.0.0.1:14540)")
    p.add_argument("--wind", default="none", help="none | constant:F | sinusoid | fan | ... (as eval)")
    p.add_argument("--speed", default="1", help="sim seconds per wall second (1: real time), or lockstep (a step per setpoint)")
    p.add_argument("--start", default="0,0,0", help="x,y,z start in m, world ENU")
    p.add_argument("--duration", type=float, default=None, help="sim s before stopping (default: until Ctrl-C)")
    p.add_argument("--offboard-loss-timeout", type=float, default=1.0, help="COM_OF_LOSS_T, s")
    _link_args(p)
    p.add_argument("--latency", type=float, default=0.0, help="fault injection: s added to every outgoing packet")
    p.add_argument("--stop-telemetry-after", type=float, default=None, help="fault injection: sim s after which only HEARTBEAT is sent")
    p.add_argument("--seed", type=int, default=0, help="fault injection seed")

    p = sub.add_parser("bench", help="benchmarks (JSON output)")
    bsub = p.add_subparsers(dest="bench", required=True)
    b = bsub.add_parser("sim", help="physics substeps and control steps per second against the number of worlds")
    _scene_args(b)
    b.add_argument("--json", required=True)
    b.add_argument("--worlds", default=None, help="comma-separated world counts (default: up to 1M on CUDA, 4096 on CPU)")
    b.add_argument("--torch-max-worlds", type=int, default=None, help="largest E for the torch baseline (default: all on CUDA, 4096 on CPU)")
    b.add_argument("--min-time", type=float, default=1.0, help="seconds timed per point")
    b = bsub.add_parser("mppi", help="one MPPI iteration with a NODE State Net: Warp against torch, torch CUDA graphs and pytorch_mppi")
    _scene_args(b)
    b.add_argument("--json", required=True)
    b.add_argument("--cases", default=None, help="comma-separated ExKxH cases (default: 1x4096x40,1024x1024x40 on CUDA, 1x256x20,1x1024x40 on CPU)")
    b.add_argument("--hidden", default="128,128,128", help="State Net hidden widths")
    b.add_argument("--integrator", default="euler", choices=["euler", "midpoint", "rk4"])
    b.add_argument("--variants", default=None,
                   help="CUDA tile layouts ROWS:THREADS:preload|per_layer, comma-separated, or 'all' (every layout of "
                        "warp_dynamics.CUDA_LAYOUTS; default: the first of them that fits the device's shared memory)")
    b.add_argument("--no-baselines", action="store_true", help="time the Warp planner only")
    b.add_argument("--min-time", type=float, default=1.0, help="seconds timed per point")
    return parser


def _load_scene(args):
    from .scene import load_scene

    return load_scene(args.scene, vehicle=args.vehicle, overrides=args.set)


def _format_rmse(result: dict) -> str:
    failed = result["failed_episodes"]
    text = f"{result['rmse_mean_m']:.4f} ± {result['rmse_std_m']:.4f}"
    return text + (f"  ({failed} of {result['episodes']} failed)" if failed else "")


def _plot(path, rollout, result: dict, scene) -> None:
    from .render import write_png

    title = f"{result['controller']}, {result['task']}, wind {result['wind']}: RMSE {_format_rmse(result)} m"
    write_png(path, rollout, title, scene.task.final_window)


def _print_table(results: list[dict]) -> None:
    print(f"{'model':<12}{'task':<8}{'wind':<14}{'RMSE final 1 s (m)':<24}{'RMSE episode (m)':<20}{'failed':>8}")
    for r in results:
        whole = f"{r['rmse_whole_mean_m']:.4f} ± {r['rmse_whole_std_m']:.4f}"
        final = f"{r['rmse_mean_m']:.4f} ± {r['rmse_std_m']:.4f}"
        print(f"{r.get('label', r['controller']):<12}{r['task']:<8}{r['wind']:<14}{final:<24}{whole:<20}{r['failed_episodes']:>4}/{r['episodes']}")


def cmd_demo(args) -> int:
    """The learned pipeline on the embedded default: MPPI with the shipped context-aware NODE,
    Phase 2 (z~ from the flight's own history) and Phase 1 (z = g(e), privileged), on goal reaching
    and circle tracking in winds (i) and (ii), beside the PID reference; RMSE table, JSON, PNG plots,
    a USD animation."""
    from .evaluate import evaluate
    from .fileio import write_json
    from .render import write_usd
    from .scene import load_scene, scenes_dir

    scene = load_scene(overrides=[f"mppi.num_samples={args.samples}"])
    models = Path(args.models) if args.models else scenes_dir() / "models" / "quadrotor"
    out = Path(args.out)
    results = []
    for label, controller, model in (("phase2", "mppi", models / "phase2"), ("phase1", "mppi", models / "phase1"), ("pid", "pid", None)):
        for task in ("goal", "circle"):
            for wind in ("sinusoid", "fan"):
                result, rollout = evaluate(scene, task, wind, controller, seeds=args.seeds, device=args.device, record=True,
                                           model=str(model) if model else None)
                result["label"] = label
                results.append(result)
                stem = f"{label}-{task}-{wind}"
                write_json(out / f"{stem}.json", result)
                _plot(out / f"{stem}.png", rollout, result, scene)
                if label == "phase2" and task == "circle" and wind == "sinusoid":
                    write_usd(out / f"{stem}.usda", rollout, scene.vehicle)
    print(f"wpcanode demo: context-aware NODE ({models}) in MPPI (K = {args.samples}, H = {scene.mppi.horizon}), Phase 2 (adaptive "
          f"module) and Phase 1 (privileged wind), against the cascaded PID; vehicle {scene.vehicle.name}, {results[0]['episodes']} "
          f"episodes per condition ({scene.task.duration:g} s), device {results[0]['device']}")
    _print_table(results)
    write_json(out / "summary.json", {"models": str(models), "num_samples": args.samples, "results": results})
    print(f"wrote {out}/: summary.json, <phase2|phase1|pid>-<task>-<wind>.json and .png, phase2-circle-sinusoid.usda")
    return 0


def cmd_collect(args) -> int:
    from .dataset import collect
    from .distributed import placement

    device, here = placement(args.device)
    manifest = collect(_load_scene(args), args.out, worlds=args.worlds, trajectories=args.trajectories, steps=args.steps,
                       wind=args.wind, seed=args.seed, device=device, progress=not args.quiet, policy=args.policy, epsilon=args.epsilon,
                       ranks=here)
    if here.rank != 0:
        return 0
    print(f"wrote {args.out}: {manifest['transitions']} transitions in {len(manifest['shards'])} shard(s), "
          f"{manifest['trajectories']} trajectories ({manifest['dropped_trajectories']} dropped), "
          f"{manifest['collect_wall_time_s']:.2f} s on {manifest['device']}")
    return 0


def cmd_train(args) -> int:
    from .distributed import placement
    from .train_job import run_training

    device, here = placement(args.device)
    summary = run_training(args.phase, args.data, args.out, args.config, args.set, args.init, device, progress=not args.quiet, ranks=here)
    if here.rank != 0:
        return 0
    print(f"wrote {args.out}: Phase {args.phase} checkpoint, metrics.jsonl, summary.json, losses.png "
          f"({summary['epochs_run']} epochs, {summary['train_wall_time_s']:.1f} s)")
    return 0


def cmd_eval(args) -> int:
    from .evaluate import evaluate
    from .fileio import write_json

    scene = _load_scene(args)
    online = None
    if args.online:
        from .config import from_dict
        from .online import OnlineConfig

        online = from_dict(OnlineConfig, {"epsilon": args.online_epsilon, "every": args.online_every, "lr": args.online_lr}, "--online")
    from .distributed import placement

    device, here = placement(args.device)
    result, rollout = evaluate(scene, args.task, args.wind, args.controller, seeds=args.seeds, seed=args.seed, device=device,
                               record=bool(args.png), model=args.model, capture=args.graph, online=online, ranks=here)
    if here.rank != 0:  # rank 0 writes the gathered result
        return 0
    write_json(args.json, result)
    if args.png:
        _plot(args.png, rollout, result, scene)
    print(f"{args.controller} {args.task} wind={args.wind}: RMSE over the final {scene.task.final_window:g} s = {_format_rmse(result)} m "
          f"(whole episode {result['rmse_whole_mean_m']:.4f} m), {result['episodes']} episodes -> {args.json}")
    return 0


def cmd_render(args) -> int:
    from .evaluate import evaluate
    from .render import write_usd

    if not args.usd and not args.png:
        raise ConfigError("render: expected --usd OUT.usda and/or --png OUT.png")
    scene = _load_scene(args)
    result, rollout = evaluate(scene, args.task, args.wind, args.controller, seeds=args.seeds, seed=args.seed, device=args.device,
                               record=True, model=args.model)
    if args.usd:
        write_usd(args.usd, rollout, scene.vehicle)
    if args.png:
        _plot(args.png, rollout, result, scene)
    print(f"rendered {result['episodes']} episodes: " + ", ".join(p for p in (args.usd, args.png) if p))
    return 0


def _int_list(text: str, name: str) -> list[int]:
    try:
        values = [int(t) for t in text.split(",")]
    except ValueError:
        values = []
    if not values or min(values) < 1:
        raise ConfigError(f"{name} {text!r}: expected comma-separated positive integers, e.g. 1024,65536")
    return values


def _cases(text: str) -> list[tuple[int, int, int]]:
    try:
        cases = [tuple(int(v) for v in c.lower().split("x")) for c in text.split(",")]
    except ValueError:
        cases = []
    if not cases or any(len(c) != 3 or min(c) < 1 for c in cases):
        raise ConfigError(f"--cases {text!r}: expected comma-separated ExKxH triples of positive integers, e.g. 1x4096x40")
    return cases


def _variants(text: str) -> list:
    from .kernels.node import TileLayout
    from .warp_dynamics import CUDA_LAYOUTS

    if text == "all":
        return list(CUDA_LAYOUTS)
    out = []
    for v in text.split(","):
        parts = v.split(":")
        if len(parts) != 3 or not all(p.isdigit() and int(p) >= 1 for p in parts[:2]) or parts[2] not in ("preload", "per_layer") \
                or int(parts[0]) > int(parts[1]):
            raise ConfigError(f"--variants {v!r}: expected ROWS:THREADS:preload or ROWS:THREADS:per_layer with ROWS <= THREADS, "
                              "e.g. 32:128:preload, or 'all'")
        out.append(TileLayout(int(parts[0]), int(parts[1]), parts[2] == "preload"))
    return out


def cmd_bench(args) -> int:
    import warp as wp

    from .bench import bench_mppi, bench_sim
    from .fileio import write_json

    scene = _load_scene(args)
    d = wp.get_device(args.device)
    if args.bench == "mppi":
        cases = _cases(args.cases or ("1x4096x40,1024x1024x40" if d.is_cuda else "1x256x20,1x1024x40"))
        report = bench_mppi(scene, d, cases, _int_list(args.hidden, "--hidden"), args.integrator, args.min_time,
                            _variants(args.variants) if args.variants else None, not args.no_baselines)
        write_json(args.json, report)
        print(f"wrote {args.json} ({report['device_name']})")
        return 0
    if args.worlds:
        worlds = _int_list(args.worlds, "--worlds")
    else:
        worlds = [2**k for k in range(10, 21, 2)] + [1_000_000] if d.is_cuda else [16, 256, 1024, 4096]
    torch_max = args.torch_max_worlds if args.torch_max_worlds is not None else (max(worlds) if d.is_cuda else 4096)
    report = bench_sim(scene, d, worlds, torch_max, args.min_time)
    write_json(args.json, report)
    print(f"wrote {args.json} ({report['device_name']})")
    return 0


def _xyz(text: str, name: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(abs(c) < 1e6 for c in v):
        raise ConfigError(f"{name} {text!r}: expected x,y,z in metres, e.g. 0,0,1")
    return v


def _interrupt_on_signals() -> None:
    """Ctrl-C and SIGTERM end a flight cleanly (land / close the log) even when the process was
    started with SIGINT ignored (a background job, a supervisor): Python then installs no handler."""
    import signal

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, interrupt)
    signal.signal(signal.SIGTERM, interrupt)


def cmd_fly(args) -> int:
    import time

    from .bridge import FlyOptions, run_fly
    from .fileio import write_json
    from .mavlink import Faults, signing_key

    options = FlyOptions(task=args.task, goal=_xyz(args.goal, "--goal"), duration=args.duration, rate=args.rate, stale_after=args.stale_after,
                         heartbeat_timeout=args.timeout, on_exit=args.on_exit, max_thrust=args.max_thrust, lockstep=args.lockstep)
    tlog = args.tlog or time.strftime("fly-%Y%m%d-%H%M%S.tlog")
    _interrupt_on_signals()
    summary = run_fly(_load_scene(args), args.connect, args.model, options, tlog=tlog, key=signing_key(args.signing_key),
                      device=args.device or "cpu", faults=Faults(drop=args.drop))
    if args.json:
        write_json(args.json, summary)
    if summary["outcome"] == "completed":
        print(f"fly: {options.task} at {list(options.goal)}: RMSE over the final {options.final_window:g} s = {summary['rmse_final_m']:.4f} m, "
              f"planner {summary['plan_ms_mean']:.1f} ms/step, {summary['stale_events']} stale-telemetry events; tlog {tlog}")
        return 0
    print(f"fly: {summary['outcome']}: {summary.get('reason', '')}; tlog {tlog}", file=sys.stderr)
    return 3


def cmd_vehicle(args) -> int:
    from .mavlink import Faults, signing_key
    from .px4sim import VehicleOptions, run_vehicle

    lockstep = args.speed == "lockstep"
    try:
        speed = 1.0 if lockstep else float(args.speed)
    except ValueError:
        raise ConfigError(f"--speed {args.speed!r}: expected a positive factor (1 = real time) or lockstep") from None
    options = VehicleOptions(wind=args.wind, speed=speed, lockstep=lockstep, offboard_loss_timeout=args.offboard_loss_timeout, start=_xyz(args.start, "--start"),
                             duration=args.duration, stop_telemetry_after=args.stop_telemetry_after, max_thrust=args.max_thrust)
    _interrupt_on_signals()
    run_vehicle(_load_scene(args), args.connect, options, Faults(drop=args.drop, latency=args.latency, seed=args.seed),
                key=signing_key(args.signing_key), tlog=args.tlog, device=args.device or "cpu")
    return 0


COMMANDS = {"demo": cmd_demo, "collect": cmd_collect, "train": cmd_train, "eval": cmd_eval, "render": cmd_render, "bench": cmd_bench,
            "fly": cmd_fly, "vehicle": cmd_vehicle}


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    import warp as wp

    from .checkpoint import CheckpointError
    from .dataset import DatasetError
    from .mavlink import LinkError

    from .distributed import shutdown

    wp.config.log_level = wp.LOG_WARNING
    try:
        status = COMMANDS[args.command](args)
    except (ConfigError, DatasetError, CheckpointError, LinkError, FileExistsError) as err:
        print(f"wpcanode {args.command}: error: {err}", file=sys.stderr)
        return 2
    shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
