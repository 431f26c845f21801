#!/usr/bin/env python3
"""The paper's generalisation figure: goal reaching and path (circle) tracking under a constant wind
of alpha N (alpha * winds.alpha_unit; the training range is [-1, 1] N) for alpha from 0 to 4, each
controller's final-1-s RMSE (mean +- std over 8 vertex starts x seeds) against alpha, with the
paper's failure line at 0.2 m. Rows are LABEL=CONTROLLER[:CHECKPOINT] (any `wpcanode eval`
controller: the baselines join with their names). Writes alpha_sweep.json after every row and
alpha_sweep.png.

    python tools/alpha_sweep.py --out runs/alpha --device cpu --set mppi.num_samples=128 --pre-roll 100
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import warp as wp

from wpcanode.core.fileio import write_json
from wpcanode.evaluate import evaluate, protocol
from wpcanode.render import pyplot, save_png
from wpcanode.robots.quadrotor.scene import load_scene

MODELS = Path(__file__).parents[1] / "scenes" / "quadrotor" / "models"
ROWS = [
    f"Ours (Phase 2)=mppi:{MODELS / 'phase2'}",
    f"Ours (Phase 1)=mppi:{MODELS / 'phase1'}",
    "PID=pid",
]
TASKS = (("goal", "goal reaching"), ("circle", "path tracking"))
FAILURE_M = 0.2  # the paper's failure line


def parse_row(text: str) -> tuple[str, str, str | None]:
    label, sep, spec = text.partition("=")
    controller, _, model = spec.partition(":")
    if not sep or not label or not controller:
        raise SystemExit(f"--row {text!r}: expected LABEL=CONTROLLER[:CHECKPOINT], e.g. 'Ours=mppi:runs/p2'")
    return label, controller, model or None


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="output directory (alpha_sweep.json, alpha_sweep.png)")
    p.add_argument("--row", action="append", default=None, help="LABEL=CONTROLLER[:CHECKPOINT] (default: Ours, PID)")
    p.add_argument("--alphas", default="0,0.5,1,1.5,2,2.5,3,3.5,4", help="comma-separated alpha values (N)")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--pre-roll", type=int, default=0, help="wpcanode eval --pre-roll, every row alike")
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], help="scene override, e.g. mppi.num_samples=128")
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    rows = [parse_row(r) for r in (args.row or ROWS)]
    alphas = [float(a) for a in args.alphas.split(",")]
    scene = load_scene(overrides=args.set)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict] = {}
    for label, controller, model in rows:
        results[label] = {"controller": controller, "model": model, "tasks": {}}
        for task, _ in TASKS:
            cells = []
            for alpha in alphas:
                t0 = time.perf_counter()
                r, _ = evaluate(
                    scene, task, f"alpha:{alpha:g}", controller, seeds=args.seeds, device=args.device, model=model,
                    pre_roll=args.pre_roll,
                )  # fmt: skip
                keys = ("rmse_mean_m", "rmse_std_m", "failed_episodes", "episodes", "rmse_episode_m")
                cells.append({"alpha": alpha, **{k: r[k] for k in keys}})
                print(
                    f"{label:16s} {task:7s} alpha {alpha:3.1f}: {r['rmse_mean_m']:.4f} ± {r['rmse_std_m']:.4f} m, "
                    f"{r['failed_episodes']}/{r['episodes']} failed ({time.perf_counter() - t0:.0f} s)",
                    flush=True,
                )
            results[label]["tasks"][task] = cells
        write_json(
            out / "alpha_sweep.json",
            {
                "alpha_unit_N": list(scene.winds.alpha_unit),
                "failure_line_m": FAILURE_M,
                **protocol(scene, args.seeds, args.pre_roll, args.device, args.set),
                "results": results,
            },
        )
    plot(out / "alpha_sweep.png", results, args)
    print(f"wrote {out}/alpha_sweep.json and alpha_sweep.png")


def plot(path: Path, results: dict, args) -> None:
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, (task, title) in zip(axes, TASKS):
        for label, row in results.items():
            cells = row["tasks"][task]
            a = np.array([c["alpha"] for c in cells])
            m = np.array([min(c["rmse_mean_m"], 1.0) for c in cells])  # a lost episode's mean: drawn at the top
            s = np.array([c["rmse_std_m"] for c in cells])
            line = ax.errorbar(a, m, yerr=[np.minimum(s, 0.9 * m), np.minimum(s, 1.0)], marker="o", capsize=3,
                               label=label)  # fmt: skip
            failed = np.array([c["failed_episodes"] > 0 for c in cells])
            ax.plot(a[failed], m[failed], "x", color=line[0].get_color(), markersize=10, mew=2)
        ax.axhline(FAILURE_M, color="red", linestyle="--", linewidth=1, label="failure (0.2 m)")
        ax.axvspan(0, 1, color="0.9", zorder=0, label="training range")
        ax.set(title=title, xlabel="alpha (constant wind, N); x: a cell with failed episodes", yscale="log",
               ylim=(1e-3, 1.0))  # fmt: skip
    axes[0].set_ylabel("RMSE over the final 1 s (m)")
    axes[1].legend(loc="upper left", fontsize=8)
    pre = f", {args.pre_roll}-step pre-roll" if args.pre_roll else ""
    fig.suptitle(f"Generalisation to wind beyond training ({args.seeds * 8} episodes per point{pre})")
    fig.tight_layout()
    save_png(fig, path)


if __name__ == "__main__":
    main()
