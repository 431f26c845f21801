"""The quadrotor's own commands: ``wpcanode fly`` (the planner flying a PX4 autopilot in OFFBOARD over
MAVLink 2) and ``wpcanode vehicle`` (a PX4-like simulated quadrotor to fly against)."""

from __future__ import annotations

import argparse
import sys

from ...core.config import ConfigError, finite_float
from ...core.seeds import seed_arg


def _link_args(p: argparse.ArgumentParser) -> None:
    """What both ends of the MAVLink link take (wpcanode fly, wpcanode vehicle)."""
    p.add_argument(
        "--max-thrust",
        type=finite_float,
        default=None,
        help="N at normalised thrust 1 (default: the vehicle file's motors' total; "
        "a real vehicle: m g / MPC_THR_HOVER)",
    )
    p.add_argument(
        "--tlog", default=None, help=".tlog of everything sent and received (fly's default: fly-<time>.tlog)"
    )
    p.add_argument("--signing-key", default=None, help="64 hex digits: MAVLink 2 signing (unsigned packets refused)")
    p.add_argument(
        "--drop", type=finite_float, default=0.0, help="fault injection: drop probability of each packet in and out"
    )


def add_commands(subparsers, scene_args) -> dict:
    """Add fly and vehicle to the CLI's subparsers; ``scene_args(parser)`` adds the generic scene options."""
    p = subparsers.add_parser(
        "fly", help="fly the planner against a PX4-style autopilot in OFFBOARD over MAVLink 2 (docs/mavlink.md)"
    )
    scene_args(p)
    p.add_argument(
        "--connect",
        default="udpin:127.0.0.1:14540",
        help="pymavlink address (default udpin:127.0.0.1:14540: PX4's offboard port on loopback, where SITL and a "
        "companion's MAVLink router send; udpin:0.0.0.0:14540 listens on every interface, docs/mavlink.md)",
    )
    p.add_argument(
        "--model",
        default="oracle",
        help="a Phase 2 checkpoint directory, or 'oracle' (plans through the nominal simulator)",
    )
    p.add_argument("--task", default="hover", help="hover | circle (about --goal)")
    p.add_argument("--goal", default="0,0,1", help="x,y,z in m, world ENU (default 0,0,1)")
    p.add_argument("--duration", type=finite_float, default=10.0, help="s of planned flight before --on-exit")
    p.add_argument("--on-exit", default="land", help="land | disarm (also on Ctrl-C)")
    p.add_argument("--rate", type=finite_float, default=50.0, help="setpoint stream rate, Hz")
    _link_args(p)
    p.add_argument("--stale-after", type=finite_float, default=0.25, help="s without valid telemetry before holding")
    p.add_argument(
        "--abort-after", type=finite_float, default=1.0, help="s of holding on stale or invalid telemetry before LAND"
    )
    p.add_argument("--timeout", type=finite_float, default=5.0, help="s to find the autopilot / longest heartbeat gap")
    p.add_argument("--max-error", type=finite_float, default=1.0, help="m of tracking error that aborts (LAND)")
    p.add_argument(
        "--max-sink", type=finite_float, default=0.5, help="m below the engage height that aborts the flight (LAND)"
    )
    p.add_argument(
        "--lockstep",
        action="store_true",
        help="for a lock-step vehicle: one setpoint per attitude message, no repeating stream",
    )
    p.add_argument(
        "--no-delay-prediction",
        action="store_true",
        help="plan on each sample as it arrives (default: carried forward over the link's measured delay)",
    )
    p.add_argument("--json", default=None, help="flight summary JSON")

    p = subparsers.add_parser(
        "vehicle", help="a PX4-like simulated quadrotor on MAVLink 2 around the Warp world, for 'wpcanode fly'"
    )
    scene_args(p)
    p.add_argument(
        "--connect", default="udpout:127.0.0.1:14540", help="pymavlink address (default udpout:127.0.0.1:14540)"
    )
    p.add_argument("--wind", default="none", help="none | constant:F | sinusoid | fan | ... (as eval)")
    p.add_argument(
        "--speed", default="1", help="sim seconds per wall second (1: real time), or lockstep (a step per setpoint)"
    )
    p.add_argument("--start", default="0,0,0", help="x,y,z start in m, world ENU (the pad it rests on)")
    p.add_argument(
        "--home",
        default=None,
        help="lat,lon,alt of the local origin (deg, deg, m AMSL; default PX4 SITL's; "
        "a negative latitude as --home=-33.9,151.2,10)",
    )
    p.add_argument("--duration", type=finite_float, default=None, help="sim s before stopping (default: until Ctrl-C)")
    p.add_argument("--offboard-loss-timeout", type=finite_float, default=1.0, help="COM_OF_LOSS_T, s")
    _link_args(p)
    p.add_argument(
        "--latency", type=finite_float, default=0.0, help="fault injection: s added to every outgoing packet"
    )
    p.add_argument(
        "--telemetry-fault",
        default=None,
        help="fault injection KIND@S from sim second S: stop (only HEARTBEAT sent), nan (NaN attitude and "
        "position), jump (position 110 m off), identity (HEARTBEAT of another autopilot and type)",
    )
    p.add_argument("--seed", type=seed_arg, default=0, help="fault injection seed")
    return {"fly": cmd_fly, "vehicle": cmd_vehicle}


def _numbers(text: str, name: str, expected: str) -> tuple[float, float, float]:
    """Three finite numbers a,b,c (each below 1e6 in size), or a one-line ConfigError."""
    try:
        v = tuple(float(t) for t in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(abs(c) < 1e6 for c in v):
        raise ConfigError(f"{name} {text!r}: expected {expected}")
    return v


def _xyz(text: str, name: str) -> tuple[float, float, float]:
    return _numbers(text, name, "x,y,z in metres, e.g. 0,0,1")


def _scene(args):
    from .scene import load_scene

    return load_scene(args.scene, vehicle=args.vehicle, overrides=args.set)


def cmd_fly(args) -> int:
    import time

    from ...core.fileio import check_output_file, write_json
    from .px4.bridge import FlyOptions, run_fly
    from .px4.mavlink import Faults, signing_key

    options = FlyOptions(
        task=args.task,
        goal=_xyz(args.goal, "--goal"),
        duration=args.duration,
        rate=args.rate,
        stale_after=args.stale_after,
        abort_after=args.abort_after,
        heartbeat_timeout=args.timeout,
        max_error=args.max_error,
        max_sink=args.max_sink,
        on_exit=args.on_exit,
        max_thrust=args.max_thrust,
        lockstep=args.lockstep,
        predict_delay=not args.no_delay_prediction,
    )
    tlog = args.tlog or time.strftime("fly-%Y%m%d-%H%M%S.tlog")
    for flag, path in (("--json", args.json), ("--tlog", tlog)):
        check_output_file(path, flag)
    summary = run_fly(
        _scene(args),
        args.connect,
        args.model,
        options,
        tlog=tlog,
        key=signing_key(args.signing_key),
        device=args.device or "cpu",
        faults=Faults(drop=args.drop),
    )
    if args.json:
        write_json(args.json, summary)
    if summary["outcome"] == "completed":
        print(
            f"fly: {options.task} at {list(options.goal)}: RMSE over the final {options.final_window:g} s = "
            f"{summary['rmse_final_m']:.4f} m, "
            f"planner {summary['plan_ms_mean']:.1f} ms/step, {summary['stale_events']} stale-telemetry events; tlog "
            f"{tlog}"
        )
        return 0
    print(f"fly: {summary['outcome']}: {summary.get('reason', '')}; tlog {tlog}", file=sys.stderr)
    return 4 if summary["outcome"] == "aborted" else 3


def cmd_vehicle(args) -> int:
    from .px4.mavlink import Faults, signing_key
    from .px4.px4sim import VehicleOptions, run_vehicle, telemetry_fault

    lockstep = args.speed == "lockstep"
    try:
        speed = 1.0 if lockstep else float(args.speed)
    except ValueError:
        raise ConfigError(f"--speed {args.speed!r}: expected a positive factor (1 = real time) or lockstep") from None
    options = VehicleOptions(
        wind=args.wind,
        speed=speed,
        lockstep=lockstep,
        offboard_loss_timeout=args.offboard_loss_timeout,
        start=_xyz(args.start, "--start"),
        **({"home": _numbers(args.home, "--home", "lat,lon,alt, e.g. 47.397742,8.545594,488")} if args.home else {}),
        duration=args.duration,
        telemetry_fault=telemetry_fault(args.telemetry_fault),
        max_thrust=args.max_thrust,
    )
    run_vehicle(
        _scene(args),
        args.connect,
        options,
        Faults(drop=args.drop, latency=args.latency, seed=args.seed),
        key=signing_key(args.signing_key),
        tlog=args.tlog,
        device=args.device or "cpu",
    )
    return 0
