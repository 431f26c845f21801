#!/usr/bin/env python3
"""The paper's dynamics comparison as open-loop prediction error, one command end to end:
collect training data (random actions, training winds), train NODE and MLP through both phases,
collect held-out trajectories under winds inside and outside the training range, and report
position / attitude error at 1, 10, 25 and 50 steps for Ours (Phase 1), Ours (Phase 2),
Fixed NODE, MLP (Phase 1) and MLP (Phase 2). Predictions start at step M (the adaptive module's
history length) of each held-out trajectory, so Phase 2 sees a full history and Fixed NODE's
environment (that of the episode's first step) has had M steps to change. Prints a markdown table,
writes JSON (after every wind, so an interrupted run keeps what it measured). With --runs, the
checkpoints of a training run (node-phase1/2, mlp-phase1/2 of tools/quadrotor_recipe.py) are
measured instead of training new ones. With --checkpoint NAME=CKPT (repeated) those checkpoints are measured (Phase
1: z = g(e_k), Phase 2: z~ = h(history)) at every model step of --strides (control steps; the time-conditioned NODE
against the fixed-dt one integrated over the longer step: docs/models.md), after 8, 16, 24 and 48 control steps, on
held-out trajectories whose random actions are held --test-hold steps (the planner's zero-order hold; the
predictions start at a block boundary).

    python tools/prediction_table.py --out runs/pred --config quadrotor-small --device cpu
    python tools/prediction_table.py --out runs/pred-recipe --runs runs/recipe --device cuda:0
    python tools/prediction_table.py --out runs/pred-dt --checkpoint "Fixed-dt NODE=scenes/quadrotor/models/phase1" \
        --checkpoint "Time-conditioned NODE=RUN/node-phase1" --strides 1,2,4,8 --test-hold 8
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
import warp as wp

from wpcanode.collect import collect
from wpcanode.core.fileio import write_json
from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.learning.dataset import load_dataset
from wpcanode.learning.train_job import load_train_config, run_training
from wpcanode.learning.training import open_loop_errors, trajectories_from
from wpcanode.robot import get_robot

TEST_WINDS = ["train", "constant:2.0", "sinusoid", "fan"]
ROWS = [
    ("Ours (Phase 1)", "node", 1, "privileged"),
    ("Ours (Phase 2)", "node", 2, "adaptive"),
    ("Fixed NODE", "node", 1, "fixed"),
    ("MLP (Phase 1)", "mlp", 1, "privileged"),
    ("MLP (Phase 2)", "mlp", 2, "adaptive"),
]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="new run directory (data, checkpoints, table)")
    p.add_argument("--config", default="quadrotor-small")
    p.add_argument("--set", action="append", default=[], help="training config override (both models)")
    p.add_argument("--train-trajectories", type=int, default=6000)
    p.add_argument("--test-trajectories", type=int, default=500)
    p.add_argument(
        "--train-steps", type=int, default=150, help="steps per training trajectory (> M, so histories fill)"
    )
    p.add_argument(
        "--policy",
        default="random",
        help="training data: random | mppi-oracle (on-policy, epsilon-random; wpcanode collect --policy)",
    )
    p.add_argument(
        "--epsilon", type=float, default=0.4, help="--policy mppi-oracle: probability of a random action per hold block"
    )
    p.add_argument("--device", default="cpu", help="torch and Warp device")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--runs", default=None, help="measure this run's node-/mlp-phase1/2 checkpoints (no training data, no training)"
    )
    p.add_argument("--checkpoint", action="append", default=[], help="NAME=CKPT: measure it (no training), repeated")
    p.add_argument("--strides", default="1", help="comma-separated model steps in control steps (with --checkpoint)")
    p.add_argument("--test-hold", type=int, default=1, help="control steps each held-out random action is held")
    args = p.parse_args()
    if args.checkpoint:
        return measure_checkpoints(args)
    wp.config.log_level = wp.LOG_WARNING
    out = Path(args.out)
    runs = Path(args.runs) if args.runs else None
    missing = [
        f"{k}-phase{i}" for k in ("node", "mlp") for i in (1, 2) if runs and not (runs / f"{k}-phase{i}").is_dir()
    ]
    if missing:
        raise SystemExit(f"--runs {runs}: no {', '.join(missing)}; expected a run with node-/mlp-phase1/2 checkpoints")
    out.mkdir(parents=True, exist_ok=False)
    warp_dev = "cpu" if args.device == "cpu" else args.device
    robot = get_robot("quadrotor")
    scene = robot.load_scene()
    cfg = load_train_config(robot, args.config, args.set)
    start, final = cfg.model.history, cfg.phase1.final_horizon
    if runs is not None:  # predictions start where the run's adaptive module has a full history
        start = load_checkpoint(runs / "node-phase2", robot=robot)[0].config.history
    if runs is None:  # on-policy data alternate goal and circle rounds of ``worlds`` trajectories: two at least
        rounds = args.train_trajectories if args.policy == "random" else max(args.train_trajectories // 2, 1)
        worlds = min(rounds, 65536)
        collect(
            scene,
            out / "data-train",
            worlds=worlds,
            trajectories=args.train_trajectories,
            steps=args.train_steps,
            context="train",
            seed=args.seed,
            device=warp_dev,
            progress=False,
            policy=args.policy,
            epsilon=args.epsilon,
        )
    tests = test_sets(out, scene, start + 50, args.test_trajectories, args.seed, warp_dev)
    results, seconds = {wind: {} for wind in TEST_WINDS}, {}
    for kind in ("node", "mlp"):  # each kind's rows are written as soon as it is trained
        # The paper's MLP ablation: discrete-time, trained over a fixed horizon (no curriculum).
        over = [*args.set, f"model.kind={kind}"] + ([f"phase1.curriculum=[[0, {final}]]"] if kind == "mlp" else [])
        models = {}
        for phase in (1, 2):
            path = (runs or out) / f"{kind}-phase{phase}"
            if runs is None:
                t0 = time.perf_counter()
                run_training(
                    phase,
                    str(out / "data-train"),
                    str(path),
                    args.config,
                    over,
                    init=str(out / f"{kind}-phase1") if phase == 2 else None,
                    device=args.device,
                    echo=lambda *_: None,
                )
                seconds[f"{kind}-phase{phase}"] = time.perf_counter() - t0
                print(f"trained {kind} phase {phase} in {seconds[f'{kind}-phase{phase}']:.0f} s", flush=True)
            models[phase] = load_checkpoint(path, robot=robot, device=args.device)[0]
        for wind, data in tests.items():
            for name, k, phase, latent in ROWS:
                if k == kind:  # each model sees the state blocks it was trained on
                    traj = trajectories_from(data, models[phase].layout.columns_in(robot.layout)).to(args.device)
                    results[wind][name] = open_loop_errors(models[phase], traj, latent=latent, start=start)
        table = markdown(results)
        (out / "table.md").write_text(table + "\n")
        write_json(
            out / "prediction_table.json",
            {
                "runs": args.runs,
                "config": args.config,
                "overrides": args.set,
                "train_trajectories": args.train_trajectories,
                "train_steps": args.train_steps,
                "train_policy": args.policy,
                "test_trajectories": args.test_trajectories,
                "prediction_start_step": start,
                "device": args.device,
                "training_seconds": seconds,
                "torch_version": torch.__version__,
                "results": results,
            },
        )
    print(table)


def test_sets(out: Path, scene, steps: int, trajectories: int, seed: int, device: str) -> dict:
    """The held-out trajectories of every TEST_WINDS wind (collected into ``out``): wind -> Dataset."""
    tests = {}
    for i, wind in enumerate(TEST_WINDS):
        d = out / f"data-test-{wind.replace(':', '_')}"
        collect(scene, d, worlds=min(trajectories, 65536), trajectories=trajectories, steps=steps, context=wind,
                seed=10_000 + seed + i, device=device, progress=False)  # fmt: skip
        tests[wind] = load_dataset(d)
    return tests


def measure_checkpoints(args) -> None:
    """--checkpoint mode: each checkpoint's open-loop errors at every stride, on held-out trajectories of held
    actions."""
    import dataclasses

    robot = get_robot("quadrotor")
    scene = robot.load_scene()
    scene = dataclasses.replace(scene, collect=dataclasses.replace(scene.collect, action_hold_steps=args.test_hold))
    models = {}
    for spec in args.checkpoint:
        name, _, path = spec.partition("=")
        if not name or not path:
            raise SystemExit(f"--checkpoint {spec!r}: expected NAME=CKPT")
        models[name] = load_checkpoint(path, robot=robot, device=args.device)
    strides = [int(v) for v in args.strides.split(",")]
    history = max(m.config.history for m, _ in models.values())
    start = -(-history // args.test_hold) * args.test_hold  # a full history, at an action block's start
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=False)
    tests = test_sets(out, scene, start + 48, args.test_trajectories, args.seed, args.device)
    results = {}
    for wind, data in tests.items():
        for name, (model, meta) in models.items():
            traj = trajectories_from(data, model.layout.columns_in(robot.layout)).to(args.device)
            latent = "adaptive" if meta["phase"] == 2 else "privileged"
            for stride in strides:
                errs = open_loop_errors(model, traj, (8, 16, 24, 48), latent=latent, start=start, stride=stride)
                results.setdefault(wind, {})[f"{name}, step {stride} dt"] = errs
    write_json(out / "prediction_table.json", {"checkpoints": args.checkpoint, "strides": strides,
               "test_hold_steps": args.test_hold, "test_trajectories": args.test_trajectories,
               "prediction_start_step": start, "device": args.device, "torch_version": torch.__version__,
               "results": results})  # fmt: skip
    table = markdown(results, ["8", "16", "24", "48"])
    (out / "table.md").write_text(table + "\n")
    print(table)


def markdown(results: dict, horizons=("1", "10", "25", "50")) -> str:
    lines = []
    for wind, rows in results.items():
        lines.append(f"\n**wind {wind}**: position error (m) / attitude error (deg) after H steps\n")
        lines.append("| model | " + " | ".join(f"H = {h}" for h in horizons) + " |")
        lines.append("| --- |" + " --- |" * len(horizons))
        for name, errs in rows.items():
            cells = [
                f"{errs[h]['position_m']:.4f} / {errs[h]['attitude_deg']:.2f}" if h in errs else "-" for h in horizons
            ]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
