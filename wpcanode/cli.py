"""Command line: ``wpcanode [--robot NAME] demo | collect | train | eval | render | bench`` and the
robot's own commands (the quadrotor's ``fly`` and ``vehicle``). ``--robot`` (default: the first
registered robot) may also follow the command; the flags that depend on the robot (its tasks,
context, controllers, scene options) come from it."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .core.config import ConfigError, UserError, finite_float
from .core.fileio import resume_path
from .core.seeds import seed_arg


def _robot_name(argv: list[str]) -> str | None:
    """--robot NAME / --robot=NAME anywhere in argv (None: the default robot)."""
    for i, a in enumerate(argv):
        if a == "--robot" and i + 1 < len(argv):
            return argv[i + 1]
        if a.startswith("--robot="):
            return a.split("=", 1)[1]
    return None


def scene_args(p: argparse.ArgumentParser, robot) -> None:
    """--robot, --scene, the robot's scene options, --set, --device."""
    from .robot import robot_names

    p.add_argument(
        "--robot", default=robot.name, choices=robot_names(), help=f"which robot (default: {robot_names()[0]})"
    )
    p.add_argument(
        "--scene",
        default=robot.default_scene,
        help=f"scene name in scenes/{robot.name}/ or a .toml path (default: {robot.default_scene})",
    )
    for name, text in robot.cli.scene_options:
        p.add_argument(f"--{name}", default=None, help=text)
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scene value, e.g. mppi.num_samples=64",
    )
    p.add_argument("--device", default=None, help="Warp device: cpu, cuda, cuda:N (default: Warp's default)")


def _context_arg(p: argparse.ArgumentParser, robot, default: str) -> None:
    flags = ["--context"] + ([f"--{robot.cli.context_flag}"] if robot.cli.context_flag != "context" else [])
    p.add_argument(
        *flags,
        dest="context",
        default=default,
        help=f"the {robot.name}'s context ({robot.cli.context_flag}): {robot.cli.context_help}",
    )


def _eval_args(p: argparse.ArgumentParser, robot) -> None:
    from .evaluate import controllers

    scene_args(p, robot)
    p.add_argument("--task", default=robot.tasks[0], help=" | ".join(robot.tasks))
    _context_arg(p, robot, robot.cli.default_context)
    p.add_argument(
        "--controller",
        default=robot.cli.default_controller,
        help=f"{' | '.join(controllers(robot))} (mppi: --model CKPT, Phase 1 privileged latent or Phase 2 adaptive "
        "module; "
        "mppi-fixed: Fixed NODE, a Phase 1 CKPT with z = g(e) held, e the robot's assumption "
        "(Robot.control.fixed_node_context) or e_0; mppi-oracle: through the true simulator); the "
        "scene's [mppi]",
    )
    p.add_argument("--model", default=None, help="checkpoint directory for --controller mppi / mppi-fixed")
    p.add_argument("--seeds", type=int, default=1, help="episodes per start (default 1)")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument(
        "--pre-roll",
        type=int,
        default=0,
        help="control steps before each episode with the robot's hold controller keeping it at its start "
        "(as a real robot waits before the run) while the controller watches; the episode begins after them",
    )
    p.add_argument(
        "--view",
        default=None,
        help="the 3-D viewer (Rerun) as it runs: OUT.rrd (a recording: rerun OUT.rrd) or serve[:PORT] (Rerun's web "
        "viewer on 127.0.0.1:PORT, default 9090); every world, and a learned planner's sample fan, plan and latent",
    )
    p.add_argument("--view-world", type=int, default=0, help="--view: the world whose planner is drawn (default 0)")
    p.add_argument("--view-samples", type=int, default=64, help="--view: sampled paths drawn of its K (default 64)")
    p.add_argument("--view-every", type=int, default=1, help="--view: log every N-th control step (default 1)")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``wpcanode CMD: error: ...``, exit 2); --help still shows the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def build_parser(robot=None) -> tuple[argparse.ArgumentParser, dict]:
    """The parser for ``robot`` (default: the default robot) and the handler of every command."""
    from .robot import get_robot

    robot = robot or get_robot()
    parser = _Parser(prog="wpcanode", description="Warp simulation and planning for context-aware Neural ODE dynamics.")
    parser.add_argument("--robot", default=robot.name, help="which robot (also accepted after the command)")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser(
        "demo", help="the embedded default: the robot's shipped learned models in MPPI, tables, JSON and pictures"
    )
    p.add_argument("--robot", default=robot.name)
    p.add_argument("--device", default=None)
    p.add_argument("--out", default="wpcanode-demo", help="output directory (default: wpcanode-demo)")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument(
        "--models",
        default=None,
        help=f"directory with phase1/ and phase2/ checkpoints (default: the shipped scenes/{robot.name}/models)",
    )
    p.add_argument("--samples", type=int, default=128, help="MPPI samples K (default 128: minutes on 2 CPU cores)")
    p.add_argument(
        "--horizon",
        type=int,
        default=None,
        help="MPPI horizon H (default: the robot's demo setting; the quadrotor's 30 steps, the others' scene value)",
    )
    p.add_argument(
        "--view",
        action="store_true",
        help="also record the run the video shows for the 3-D viewer, OUT/<run>.rrd (rerun OUT/<run>.rrd; the view "
        "extra: pip install 'wpcanode[view]')",
    )

    p = sub.add_parser(
        "collect", help="collect a transition dataset with random initial states and random (or on-policy) actions"
    )
    scene_args(p, robot)
    p.add_argument("--worlds", type=int, required=True, help="worlds stepped in parallel")
    p.add_argument("--steps", type=int, default=50, help="transitions per trajectory (paper: 50)")
    p.add_argument("--trajectories", type=int, required=True)
    _context_arg(p, robot, robot.data.train_context)
    p.add_argument(
        "--policy",
        default="random",
        help="random | mppi-oracle | mppi (on-policy: MPPI through the oracle, or through --model, flying the "
        "robot's tasks, epsilon-random)",
    )
    p.add_argument(
        "--epsilon", type=finite_float, default=0.5, help="mppi policies: probability of a random action per hold block"
    )
    p.add_argument("--model", default=None, help="--policy mppi: the checkpoint MPPI plans with (e.g. Phase 1)")
    p.add_argument("--out", required=True, help="new dataset directory")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue a collect of the same command line that was killed, from its written shards (.OUT.resume/)",
    )

    p = sub.add_parser("train", help="Phase 1 (f and g with privileged e) or Phase 2 (the adaptive module h) training")
    p.add_argument("--robot", default=None, help="the dataset's robot (checked when given)")
    p.add_argument("--phase", type=int, required=True, choices=(1, 2))
    p.add_argument(
        "--data",
        required=True,
        nargs="+",
        help="dataset directories from 'wpcanode collect' (they name their robot), trained on together",
    )
    p.add_argument("--out", required=True, help="new checkpoint directory")
    p.add_argument(
        "--config", default=None, help="training config in scenes/<robot>/train (default: the robot's) or a .toml path"
    )
    p.add_argument(
        "--set", action="append", default=[], metavar="KEY=VALUE", help="override a config value, e.g. phase1.epochs=5"
    )
    p.add_argument(
        "--init",
        default=None,
        help="Phase 2: the Phase 1 checkpoint directory; Phase 1 with model.strides: "
        "the fixed-dt Phase 1 checkpoint the time-conditioned NODE starts from",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue a run of the same --out that was killed, from its last finished epoch (.OUT.resume/)",
    )
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda, cuda:N)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")

    p = sub.add_parser(
        "train-policy", help="a model-free baseline (DATT, RMA) trained with rsl-rl's PPO on the robot's Warp worlds"
    )
    scene_args(p, robot)
    _context_arg(p, robot, robot.data.train_context)
    p.add_argument("--method", required=True, help="datt, rma (the quadrotor)")
    p.add_argument("--out", required=True, help="new policy directory (policy.safetensors + policy.json, curve.png)")
    p.add_argument("--worlds", type=int, default=1024, help="parallel worlds")
    p.add_argument(
        "--env-steps", type=finite_float, default=1e6, help="environment steps to train for, all worlds together"
    )
    p.add_argument("--steps-per-env", type=int, default=24, help="PPO rollout length per world and iteration")
    p.add_argument("--hidden", default="128,128", help="actor and critic MLP widths")
    p.add_argument("--mini-batches", type=int, default=4, help="PPO mini-batches per learning epoch")
    p.add_argument("--learning-epochs", type=int, default=5, help="PPO epochs over each iteration's rollouts")
    p.add_argument(
        "--init-std",
        type=finite_float,
        default=0.5,
        help="the policy's initial action noise (std, [-1, 1] action units)",
    )
    p.add_argument(
        "--adaptation-iterations",
        type=int,
        default=30,
        help="rma: phase 2 iterations (each flies 50 steps with the adaptation module in the loop, then fits it)",
    )
    p.add_argument("--seed", type=seed_arg, default=0)

    p = sub.add_parser("eval", help="closed-loop evaluation of every episode of a condition in parallel")
    _eval_args(p, robot)
    p.add_argument("--json", required=True, help="metrics JSON to write")
    p.add_argument("--png", default=None, help="also write a trajectory plot")
    p.add_argument(
        "--graph", action="store_true", help="capture the whole control step once and replay it (not with --png)"
    )
    p.add_argument(
        "--online",
        action="store_true",
        help="fine-tune the learned model during the episodes (replay buffer, epsilon-random actions)",
    )
    p.add_argument(
        "--online-epsilon", type=finite_float, default=0.1, help="--online: probability of a random action per step"
    )
    p.add_argument("--online-every", type=int, default=10, help="--online: control steps between fine-tuning updates")
    p.add_argument("--online-lr", type=finite_float, default=1e-4, help="--online: learning rate")
    p.add_argument(
        "--online-save",
        default=None,
        help="--online: a new directory for the fine-tuned checkpoint and its replay buffer (a later "
        "--model DIR --online continues from both)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="under torchrun: reuse the shares that the ranks of a killed run of the same --json finished",
    )

    p = sub.add_parser(
        "experiment", help="the robot's paper table: its methods in every condition, beside the paper's values"
    )
    scene_args(p, robot)
    p.add_argument(
        "--out", required=True, help="output directory (experiment.json, experiment.md, the robot's pictures)"
    )
    p.add_argument(
        "--models",
        default=None,
        help=f"directory of the rows' checkpoints (default: the shipped scenes/{robot.name}/models); a row whose "
        "checkpoint is not there is skipped",
    )
    p.add_argument(
        "--rows", default=None, help="comma-separated row names to run (default: the paper's rows; see --all)"
    )
    p.add_argument("--all", action="store_true", help="also the reference rows (privileged context, oracle MPPI, ...)")
    p.add_argument("--seeds", type=int, default=1, help="episodes per start of every cell (default 1)")
    p.add_argument(
        "--pre-roll", type=int, default=0, help="hold-controller steps before every episode, every row alike (as eval)"
    )
    p.add_argument(
        "--resume", action="store_true", help="keep the finished rows of OUT (same models and protocol), run the others"
    )

    p = sub.add_parser("render", help="run a condition and export it: time-sampled USD, a PNG plot, an animated GIF")
    _eval_args(p, robot)
    p.add_argument("--usd", default=None, help="USD file (.usda or .usd)")
    p.add_argument("--png", default=None, help="PNG file")
    p.add_argument("--gif", default=None, help="animated GIF of the first --episodes episodes from above")
    p.add_argument("--mp4", default=None, help="the same as an H.264 video, in real time")
    p.add_argument("--episodes", type=int, default=4, help="--gif / --mp4: episodes drawn (default 4)")

    p = sub.add_parser("bench", help="benchmarks (JSON output)")
    bsub = p.add_subparsers(dest="bench", required=True)
    b = bsub.add_parser("sim", help="physics substeps and control steps per second against the number of worlds")
    scene_args(b, robot)
    b.add_argument("--json", required=True)
    b.add_argument(
        "--worlds", default=None, help="comma-separated world counts (default: up to 1M on CUDA, 4096 on CPU)"
    )
    b.add_argument(
        "--baseline-max-worlds",
        "--torch-max-worlds",
        dest="baseline_max_worlds",
        type=int,
        default=None,
        help="largest E for the robot's baseline (Robot.bench.sim_baseline) (default: all on CUDA, 4096 on CPU)",
    )
    b.add_argument("--min-time", type=finite_float, default=1.0, help="seconds timed per point")
    b = bsub.add_parser(
        "mppi", help="one MPPI iteration with a NODE State Net: Warp against torch, torch CUDA graphs and pytorch_mppi"
    )
    scene_args(b, robot)
    b.add_argument("--json", required=True)
    b.add_argument(
        "--cases",
        default=None,
        help="comma-separated ExKxH cases (default: 1x4096x40,1024x1024x40 on CUDA, 1x256x20,1x1024x40 on CPU)",
    )
    b.add_argument("--hidden", default="128,128,128", help="State Net hidden widths")
    b.add_argument("--integrator", default="euler", choices=["euler", "midpoint", "rk4"])
    b.add_argument(
        "--variants",
        default=None,
        help="CUDA tile layouts ROWS:THREADS:preload|per_layer, comma-separated, or 'all' (every layout of "
        "warp_dynamics.CUDA_LAYOUTS; default: the first of them that fits the device's shared memory)",
    )
    b.add_argument(
        "--precisions",
        default="fp32",
        help="rollout matmul precisions, comma-separated of fp32, tf32, fp16, bf16, or 'all' (each with its "
        "accuracy against fp32 and, on CUDA, the torch CUDA graph at the same precision; default fp32)",
    )
    b.add_argument(
        "--torch-compile",
        default="",
        help="CUDA: precisions at which torch.compile + CUDA graph is timed too (comma-separated; default none)",
    )
    b.add_argument("--no-baselines", action="store_true", help="time the Warp planner only")
    b.add_argument("--min-time", type=finite_float, default=1.0, help="seconds timed per point")
    b = bsub.add_parser("controller", help="compute time per control step of controllers in the loop")
    scene_args(b, robot)
    b.add_argument("--json", required=True)
    b.add_argument(
        "--controllers",
        required=True,
        help="comma-separated NAME or NAME:MODEL_DIR, e.g. pid,mppi:RUN/node-phase2,datt:RUN/datt",
    )
    b.add_argument("--envs", type=int, default=1, help="episodes flown at once (default 1: one vehicle)")
    b.add_argument("--steps", type=int, default=100, help="control steps timed")

    handlers = {
        "demo": cmd_demo,
        "collect": cmd_collect,
        "train": cmd_train,
        "train-policy": cmd_train_policy,
        "eval": cmd_eval,
        "experiment": cmd_experiment,
        "render": cmd_render,
        "bench": cmd_bench,
    }
    handlers.update(robot.cli.add_commands(sub, lambda q: scene_args(q, robot)))
    return parser, handlers


def _robot(args):
    from .robot import get_robot

    return get_robot(args.robot)


def _load_scene(args):
    robot = _robot(args)
    return robot.load_scene(args.scene, args.set, **{name: getattr(args, name) for name, _ in robot.cli.scene_options})


def cmd_demo(args) -> int:
    from .core.fileio import staged_directory

    with staged_directory(args.out) as stage:  # the output appears only when the whole demo succeeded
        return _robot(args).cli.demo(args, stage)


def cmd_collect(args) -> int:
    from .collect import collect
    from .core.distributed import placement

    device, here = placement(args.device)
    manifest = collect(
        _load_scene(args),
        args.out,
        worlds=args.worlds,
        trajectories=args.trajectories,
        steps=args.steps,
        context=args.context,
        seed=args.seed,
        device=device,
        progress=not args.quiet,
        policy=args.policy,
        epsilon=args.epsilon,
        model=args.model,
        ranks=here,
        resume=args.resume,
    )
    if here.rank != 0:
        return 0
    print(
        f"wrote {args.out}: {manifest['transitions']} transitions in {len(manifest['shards'])} shard(s), "
        f"{manifest['trajectories']} trajectories ({manifest['dropped_trajectories']} dropped), "
        f"{manifest['collect_wall_time_s']:.2f} s on {manifest['device']}"
    )
    return 0


def cmd_train(args) -> int:
    from .core.distributed import placement
    from .learning.dataset import read_manifest
    from .learning.train_job import run_training

    for data in args.data if args.robot is not None else ():
        if read_manifest(data)["robot"] != args.robot:
            other = read_manifest(data)["robot"]
            raise ConfigError(f"--robot {args.robot}: the dataset {data} is of the {other!r} robot")
    device, here = placement(args.device)
    summary = run_training(
        args.phase,
        args.data,
        args.out,
        args.config,
        args.set,
        args.init,
        device,
        progress=not args.quiet,
        ranks=here,
        resume=args.resume,
    )
    if here.rank != 0:
        return 0
    print(
        f"wrote {args.out}: Phase {args.phase} checkpoint, metrics.jsonl, summary.json, losses.png "
        f"({summary['epochs_run']} epochs, {summary['train_wall_time_s']:.1f} s)"
    )
    return 0


ENV_STEPS_MAX = 1e11  # train-policy --env-steps: 4000 times the paper's 2.5e7
WIDTH_MAX = 16384  # train-policy --hidden: one 16384 x 16384 layer is 1 GiB of fp32 weights


def cmd_train_policy(args) -> int:
    from .rl.train import PPOSettings, train_policy

    if not float(args.env_steps).is_integer() or not 1 <= args.env_steps <= ENV_STEPS_MAX:
        raise ConfigError(
            f"--env-steps {args.env_steps:g}: expected a whole number of steps from 1 to {ENV_STEPS_MAX:.0e} "
            "(the paper trains 2.5e7)"
        )
    if args.adaptation_iterations < 1:
        raise ConfigError(f"--adaptation-iterations {args.adaptation_iterations}: expected an integer >= 1")
    hidden = _int_list(args.hidden, "--hidden")
    if max(hidden) > WIDTH_MAX:
        raise ConfigError(f"--hidden {args.hidden}: expected widths up to {WIDTH_MAX}")
    settings = PPOSettings(args.steps_per_env, tuple(hidden), args.mini_batches, args.learning_epochs, args.init_std)
    meta = train_policy(args.method, args.out, _robot(args), _load_scene(args), args.context, args.worlds,
                        int(args.env_steps), args.device, args.seed, args.adaptation_iterations, settings)  # fmt: skip
    print(f"wrote {args.out}: {args.method} policy, {meta['env_steps']} environment steps, "
          f"{meta['train_wall_time_s']:.0f} s")  # fmt: skip
    return 0


def _view(args):
    from .viewer import parse_view

    return parse_view(args.view, args.view_world, args.view_samples, args.view_every)


def _keep_serving(args) -> None:
    if args.view is not None:
        from .viewer import keep_serving

        keep_serving()


def cmd_eval(args) -> int:
    from .core.distributed import placement
    from .core.fileio import write_json
    from .evaluate import evaluate, remove_parts
    from .render import describe_metric, format_metric, plot_rollout

    scene = _load_scene(args)
    if args.online_save and not args.online:
        raise ConfigError(f"--online-save {args.online_save}: expected --online (nothing is fine-tuned without it)")
    online = None
    if args.online:
        import dataclasses

        from .core.config import from_dict
        from .learning.online import OnlineConfig

        online = from_dict(
            OnlineConfig,
            {"epsilon": args.online_epsilon, "every": args.online_every, "lr": args.online_lr},
            "--online",
        )
        online = dataclasses.replace(online, save=args.online_save)  # a path, not a config value
    device, here = placement(args.device)
    result, rollout = evaluate(
        scene,
        args.task,
        args.context,
        args.controller,
        seeds=args.seeds,
        seed=args.seed,
        device=device,
        record=bool(args.png),
        model=args.model,
        capture=args.graph,
        online=online,
        ranks=here,
        parts=args.json,
        resume=args.resume,
        pre_roll=args.pre_roll,
        view=_view(args),
    )
    if here.rank != 0:  # rank 0 writes the gathered result
        return 0
    write_json(args.json, result)
    remove_parts(args.json, here.world)
    if args.png:
        plot_rollout(args.png, rollout, result, _robot(args), scene)
    print(
        f"{args.controller} {args.task} {_robot(args).cli.context_flag}={args.context}: {describe_metric(result)} = "
        f"{format_metric(result)} m, "
        f"{result['episodes']} episodes -> {args.json}"
    )
    _keep_serving(args)
    return 0


def cmd_experiment(args) -> int:
    from .experiment import experiment_module, run, select_rows, split_rows

    robot = _robot(args)
    module = experiment_module(robot)
    scene = _load_scene(args)
    models = Path(args.models) if args.models else robot.scenes_dir() / "models"
    names = split_rows(args.rows) if args.rows else None
    rows = select_rows(module, models, names, args.all)
    out = Path(args.out)
    run(robot, scene, models, out, rows, args.seeds, args.device, overrides=args.set, pre_roll=args.pre_roll,
        resume=args.resume)  # fmt: skip
    print((out / "experiment.md").read_text())
    print("\n".join(module.summary_lines(json.loads((out / "experiment.json").read_text())["results"])))
    return 0


def cmd_render(args) -> int:
    from .evaluate import evaluate
    from .render import plot_rollout, write_animation

    if not (args.usd or args.png or args.gif or args.mp4 or args.view):
        raise ConfigError(
            "render: expected --usd OUT.usda, --png OUT.png, --gif OUT.gif, --mp4 OUT.mp4 and/or --view OUT.rrd"
        )
    if args.mp4 and not args.mp4.lower().endswith(".mp4"):
        raise ConfigError(f"--mp4 {args.mp4}: expected a path ending in .mp4")
    robot, scene = _robot(args), _load_scene(args)
    result, rollout = evaluate(
        scene,
        args.task,
        args.context,
        args.controller,
        seeds=args.seeds,
        seed=args.seed,
        device=args.device,
        record=True,
        model=args.model,
        pre_roll=args.pre_roll,
        view=_view(args),
    )
    if args.usd:
        robot.view.write_usd(args.usd, rollout, scene, args.context)
    if args.png:
        plot_rollout(args.png, rollout, result, robot, scene)
    for path in (args.gif, args.mp4):
        if path:
            title = f"{args.controller}, {args.task}"
            write_animation(path, rollout, robot, scene, args.context, title=title, episodes=args.episodes)
    written = (args.usd, args.png, args.gif, args.mp4, args.view)
    print(f"rendered {result['episodes']} episodes: " + ", ".join(p for p in written if p))
    _keep_serving(args)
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
        raise ConfigError(
            f"--cases {text!r}: expected comma-separated ExKxH triples of positive integers, e.g. 1x4096x40"
        )
    return cases


def _variants(text: str) -> list:
    from .kernels.node import TileLayout
    from .planning.warp_dynamics import CUDA_LAYOUTS

    if text == "all":
        return list(CUDA_LAYOUTS)
    out = []
    for v in text.split(","):
        parts = v.split(":")
        if (
            len(parts) != 3
            or not all(p.isdigit() and int(p) >= 1 for p in parts[:2])
            or parts[2] not in ("preload", "per_layer")
            or int(parts[0]) > int(parts[1])
        ):
            raise ConfigError(
                f"--variants {v!r}: expected ROWS:THREADS:preload or ROWS:THREADS:per_layer with ROWS <= THREADS, "
                "e.g. 32:128:preload, or 'all'"
            )
        out.append(TileLayout(int(parts[0]), int(parts[1]), parts[2] == "preload"))
    return out


def _precisions(text: str, flag: str) -> tuple[str, ...]:
    from .kernels.node import PRECISIONS

    out = PRECISIONS if text == "all" else tuple(text.split(","))
    bad = [p for p in out if p not in PRECISIONS]
    if bad:
        raise ConfigError(f"{flag} {text!r}: unknown precision {bad[0]!r}; expected {', '.join(PRECISIONS)} or all")
    return out


def cmd_bench(args) -> int:
    import warp as wp

    from .bench import bench_mppi, bench_sim
    from .core.fileio import write_json

    robot, scene = _robot(args), _load_scene(args)
    d = wp.get_device(args.device)
    if args.bench == "controller":
        from .bench import bench_controller

        if args.envs < 1 or args.steps < 1:
            raise ConfigError(f"--envs {args.envs} --steps {args.steps}: expected integers >= 1")
        pairs = [tuple(c.split(":", 1)) if ":" in c else (c, None) for c in args.controllers.split(",")]
        report = bench_controller(robot, scene, pairs, d, args.envs, args.steps)
        write_json(args.json, report)
        print(f"wrote {args.json} ({report['device_name']})")
        return 0
    if args.bench == "mppi":
        cases = _cases(args.cases or ("1x4096x40,1024x1024x40" if d.is_cuda else "1x256x20,1x1024x40"))
        report = bench_mppi(
            robot,
            scene,
            d,
            cases,
            _int_list(args.hidden, "--hidden"),
            args.integrator,
            args.min_time,
            _variants(args.variants) if args.variants else None,
            not args.no_baselines,
            _precisions(args.precisions, "--precisions"),
            _precisions(args.torch_compile, "--torch-compile") if args.torch_compile else (),
        )
        write_json(args.json, report)
        print(f"wrote {args.json} ({report['device_name']})")
        return 0
    if args.worlds:
        worlds = _int_list(args.worlds, "--worlds")
    else:
        worlds = [2**k for k in range(10, 21, 2)] + [1_000_000] if d.is_cuda else [16, 256, 1024, 4096]
    limit = args.baseline_max_worlds
    limit = limit if limit is not None else (max(worlds) if d.is_cuda else 4096)
    report = bench_sim(robot, scene, d, worlds, limit, args.min_time)
    write_json(args.json, report)
    print(f"wrote {args.json} ({report['device_name']})")
    return 0


def _terminate_as_interrupt() -> None:
    """SIGTERM (a scheduler, torchrun's agent, kill) and Ctrl-C end a command the same way, even in
    a process started with SIGINT ignored (a background job: Python then installs no handler):
    staged output is removed on the way out, a flight lands."""
    import signal
    import threading

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, interrupt)
        signal.signal(signal.SIGTERM, interrupt)


def _check_common(args) -> None:
    """What every command takes, checked before any work: the output files and the device."""
    import warp as wp

    from .core.fileio import check_output_file

    for flag in ("json", "png", "usd", "gif", "mp4", "tlog"):
        check_output_file(getattr(args, flag, None), f"--{flag}")
    device = getattr(args, "device", None)
    if device is not None:
        try:
            wp.get_device(device)
        except (RuntimeError, ValueError):
            known = ", ".join(str(d) for d in wp.get_devices())
            raise UserError(f"--device {device!r}: not a Warp device here; expected one of {known}") from None


def main(argv: list[str] | None = None) -> int:
    import warp as wp

    from .core.distributed import shutdown
    from .core.warp_init import init_warp
    from .robot import get_robot

    argv = sys.argv[1:] if argv is None else list(argv)
    wp.config.log_level = wp.LOG_WARNING
    init_warp()
    try:
        robot = get_robot(_robot_name(argv))
    except UserError as err:
        print(f"wpcanode: error: {err}", file=sys.stderr)
        return 2
    parser, handlers = build_parser(robot)
    try:
        args = parser.parse_args(argv)
    except SystemExit as done:  # --help, or a flag argparse refused (its one line printed)
        return int(done.code or 0)
    _terminate_as_interrupt()
    try:
        _check_common(args)
        status = handlers[args.command](args)
    except (UserError, FileExistsError) as err:
        print(f"wpcanode {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: staged output already removed on the way out
        kept = resume_path(args.out) if getattr(args, "out", None) else None
        if kept is not None and kept.exists():  # a resumable job (collect, train) keeps its finished work
            print(
                f"wpcanode {args.command}: interrupted; its finished work is kept in {kept}: "
                "the same command with --resume continues it",
                file=sys.stderr,
            )
        else:
            print(f"wpcanode {args.command}: interrupted; nothing was written", file=sys.stderr)
        return 130
    return shutdown(status)


if __name__ == "__main__":
    sys.exit(main())
