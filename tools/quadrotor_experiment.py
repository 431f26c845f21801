#!/usr/bin/env python3
"""The paper's quadrotor experiment (its MPC table), one command: goal reaching and path (circle)
tracking in wind (i) (sinusoid) and wind (ii) (fan) for Ours (Phase 1), Ours (Phase 2), Fixed NODE,
MLP (Phase 1), MLP (Phase 2), CaDM, the meta-learning model, DATT, the oracle MPPI and the PID reference;
every episode of a condition (8 vertex starts x seeds) runs in parallel. Prints the table in the
paper's format (RMSE over the final window, mean +- std over episodes, m; failed episodes counted
as the paper does: final RMSE above 0.2 m, or out of the arena; the means include them), writes
JSON and markdown.

Checkpoints come from a run directory with node-phase1/, node-phase2/, mlp-phase1/, mlp-phase2/
(what tools/prediction_table.py writes), cadm/, meta/ (tools/quadrotor_recipe.py --baselines), datt/
and rma/ (`wpcanode train-policy --method datt|rma` policies); rows whose checkpoint is missing are left out.
``--runs shipped`` takes the models shipped in scenes/quadrotor/models (phase1/ and phase2/ as node-phase1/2).

    python tools/quadrotor_experiment.py --runs runs/pred --out runs/experiment --device cpu
    python tools/quadrotor_experiment.py --runs shipped --out runs/experiment --device cpu --seeds 4
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import warp as wp

from wpcanode.core.fileio import write_json
from wpcanode.evaluate import evaluate, protocol
from wpcanode.robot import scenes_dir
from wpcanode.robots.quadrotor.scene import load_scene

SHIPPED = scenes_dir("quadrotor") / "models"
SHIPPED_NAMES = {"node-phase1": "phase1", "node-phase2": "phase2"}  # the demo's Ours; the others keep their names

ROWS = [
    ("Ours (Phase 1)", "mppi", "node-phase1"),
    ("Ours (Phase 2)", "mppi", "node-phase2"),
    ("Fixed NODE", "mppi-fixed", "node-phase1"),
    ("MLP (Phase 1)", "mppi", "mlp-phase1"),
    ("MLP (Phase 2)", "mppi", "mlp-phase2"),
    ("CaDM", "cadm", "cadm"),
    ("Meta-learning", "meta", "meta"),
    ("DATT", "datt", "datt"),
    ("RMA", "rma", "rma"),
    ("Oracle MPPI", "mppi-oracle", None),
    ("PID", "pid", None),
]
CONDITIONS = [("sinusoid", "goal"), ("sinusoid", "circle"), ("fan", "goal"), ("fan", "circle")]
# The paper's Table (tab:drone_env_all), same order of conditions.
PAPER = {
    "Ours (Phase 1)": ["0.010±0.004", "0.036±0.020", "0.012±0.007", "0.034±0.012"],
    "Ours (Phase 2)": ["0.031±0.016", "0.049±0.026", "0.022±0.014", "0.030±0.018"],
    "Fixed NODE": ["0.066±0.011", "0.055±0.019", "0.065±0.008", "0.049±0.013"],
    "MLP (Phase 1)": ["> 0.2"] * 4,
    "MLP (Phase 2)": ["> 0.2"] * 4,
    "CaDM": ["> 0.2"] * 4,
    "Meta-learning": ["0.092±0.023", "0.143±0.074", "0.099±0.021", "0.119±0.066"],
    "DATT": ["0.083±0.016", "0.070±0.013", "0.051±0.008", "0.048±0.009"],
    "RMA": ["0.107±0.012", "0.099±0.014", "0.065±0.015", "0.062±0.012"],
}


def training_samples(path: Path) -> str:
    """What a checkpoint learned from: a policy's environment steps (RMA's PPO and adaptation steps),
    a model's training / validation trajectories and, where its summary records them, transitions."""
    if (path / "policy.json").exists():
        meta = json.loads((path / "policy.json").read_text())
        if "rma" in meta:
            return f"{meta['ppo_env_steps'] / 1e6:.2f} M + {meta['rma']['adaptation_env_steps'] / 1e6:.2f} M env steps"
        return f"{meta['env_steps'] / 1e6:.2f} M env steps"
    s = json.loads((path / "model.json").read_text())["summary"]
    text = f"{s['train_trajectories']} / {s['val_trajectories']} trajectories"
    return text + (f", {s['data_transitions'] / 1e3:.1f} k transitions" if "data_transitions" in s else "")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--runs",
        default=None,
        help="directory with node-phase1/ node-phase2/ mlp-phase1/ ... checkpoints, or 'shipped' (the scene's models)",
    )
    p.add_argument("--out", required=True, help="output directory (experiment.json, experiment.md)")
    p.add_argument("--seeds", type=int, default=1, help="episodes per start vertex")
    p.add_argument(
        "--pre-roll",
        type=int,
        default=0,
        help="steps of PID hover at the start before every episode, every row alike (wpcanode eval --pre-roll)",
    )
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], help="scene override, e.g. mppi.num_samples=512")
    p.add_argument("--rows", default=None, help="comma-separated row names to run (default: all that have checkpoints)")
    p.add_argument(
        "--resume",
        action="store_true",
        help="keep the rows of OUT/experiment.json (it must have the same --runs and protocol) and run the others",
    )
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    scene = load_scene(overrides=args.set)
    out = Path(args.out)
    wanted = set(args.rows.split(",")) if args.rows else None
    record = {"runs": args.runs, **protocol(scene, args.seeds, args.pre_roll, args.device, args.set)}
    results: dict[str, dict] = {}
    samples: dict[str, str] = {}
    json_path = out / "experiment.json"
    if json_path.exists():  # never overwritten: kept and added to with --resume
        if not args.resume:
            raise SystemExit(f"quadrotor_experiment: {json_path} exists: expected a new --out (or --resume)")
        old = json.loads(json_path.read_text())
        ran = {k: old.get(k) for k in record}
        if ran != record:
            raise SystemExit(f"--resume: {json_path} ran with {ran}; expected {record}")
        results, samples = old["results"], old.get("samples", {})
    for name, controller, ckpt in ROWS:
        if (wanted and name not in wanted) or name in results:
            continue
        model = None
        if ckpt:
            path = SHIPPED / SHIPPED_NAMES.get(ckpt, ckpt) if args.runs == "shipped" else Path(args.runs or "") / ckpt
            if not args.runs or not any((path / f).exists() for f in ("model.json", "policy.json")):
                print(f"skip {name}: no checkpoint {path}")
                continue
            model = str(path)
            samples[name] = training_samples(path)
        results[name] = {}
        for wind, task in CONDITIONS:
            t0 = time.perf_counter()
            r, _ = evaluate(
                scene, task, wind, controller, seeds=args.seeds, device=args.device, model=model, pre_roll=args.pre_roll
            )
            results[name][f"{wind}/{task}"] = {
                k: r[k] for k in ("rmse_mean_m", "rmse_std_m", "failed_episodes", "failed_by", "episodes")
            }
            print(
                f"{name:16s} {wind:9s} {task:7s} {r['rmse_mean_m']:.4f} ± {r['rmse_std_m']:.4f} m, "
                f"{r['failed_episodes']}/{r['episodes']} failed ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
        table = markdown(results, samples)
        out.mkdir(parents=True, exist_ok=True)
        (out / "experiment.md").write_text(table + "\n")
        write_json(json_path, {**record, "results": results, "samples": samples})
    print(markdown(results, samples))


def markdown(results: dict, samples: dict) -> str:
    lines = [
        "| method | wind (i) goal | wind (i) path | wind (ii) goal | wind (ii) path "
        "| paper (same order) | trained on |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in [row[0] for row in ROWS if row[0] in results]:
        conds, cells = results[name], []
        for wind, task in CONDITIONS:
            c = conds.get(f"{wind}/{task}")
            if c is None:
                cells.append("-")
                continue
            fail = f" ({c['failed_episodes']}/{c['episodes']} failed)" if c["failed_episodes"] else ""
            cells.append(f"{c['rmse_mean_m']:.3f} ± {c['rmse_std_m']:.3f}{fail}")
        paper = " / ".join(PAPER.get(name, ["-"]))
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {paper} | {samples.get(name, '-')} |")
    lines.append(
        "\nFailed: final-1-s RMSE above 0.2 m (the paper's line), out of the arena or non-finite; "
        "means and stds include the failed episodes. A seed varies the planners' sampling noise and the fan's "
        "turbulence; wind (i) and the starts are the same for every seed, so a controller without sampling (PID, DATT, "
        "RMA) repeats its 8 wind (i) episodes once per seed."
    )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
