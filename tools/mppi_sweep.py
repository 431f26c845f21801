#!/usr/bin/env python3
"""The planner's scale sweep, for any robot: every row (a controller and its model) in every condition (context/task) at
every sample count K, horizon H, temperature rule and planner step (mppi.plan_dt as a multiple of the control step:
``--plan-strides``; with ``--look-ahead N`` the horizon is N control steps at every step, H = N /
stride), each cell all its episodes in parallel (``wpcanode.evaluate``). Records the task's headline metric (mean,
std over episodes, the std of the per-seed means), failures and the weights' mean effective sample size; checks that
the error does not rise with K at fixed H and rule beyond the seed std. JSON after every cell (``--resume`` continues
a cut-off run), markdown at the end.

    python tools/mppi_sweep.py --robot quadrotor --out runs/sweep --device cuda:0 --seeds 4 \\
        --conditions sinusoid/goal,sinusoid/circle,fan/goal,fan/circle \\
        --row "Oracle MPPI=mppi-oracle" --row "Ours (Phase 2)=mppi:scenes/quadrotor/models/phase2" \\
        --samples 128,512,4096 --horizons 20,30,40 --rules fixed,ess:1

Rules: ``scene`` (the scene's own settings), ``fixed`` (the fixed lambda_: mppi.ess_scale = 0) or ``ess:C[:P]``
(mppi.ess_scale = C, mppi.ess_exponent = P, default the scene's: the temperature set per call for an effective
sample size of C x K^P; docs/mppi.md); fixed and ess:... apply to every task table that sets its own as well.

The planner's step (docs/mppi.md, "A longer planner step"): the degradation curve of a fixed-dt NODE against a
time-conditioned one at the same look-ahead, and the same K x H at longer steps (sweep.png: the error against the step)

    python tools/mppi_sweep.py --robot quadrotor --out runs/plan_dt --seeds 4 --samples 128 --rules scene \
        --conditions sinusoid/goal,sinusoid/circle,fan/goal,fan/circle --plan-strides 1,2,4,8 --look-ahead 32 \
        --row "Fixed-dt NODE (Phase 1)=mppi:scenes/quadrotor/models/phase1" --row "Time-conditioned (Phase 1)=mppi:RUN"
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import warp as wp

from wpcanode.core.fileio import write_json
from wpcanode.evaluate import evaluate, protocol
from wpcanode.robot import get_robot


def rule_overrides(rule: str, mppi) -> list[str]:
    """A rule's scene overrides, on the [mppi] table and every task table that sets its own temperature
    (``mppi`` the scene's MPPIConfig): scene -> none; fixed -> ess_scale 0 (lambda_); ess:C[:P] -> ess_scale
    C (and ess_exponent P)."""
    parts = rule.split(":")
    if rule == "scene":
        return []
    if rule == "fixed":
        values = {"ess_scale": "0"}
    elif parts[0] == "ess" and len(parts) in (2, 3):
        values = {"ess_scale": parts[1], **({"ess_exponent": parts[2]} if len(parts) == 3 else {})}
    else:
        raise SystemExit(f"--rules: {rule!r}: expected scene, fixed or ess:C[:P] (ESS = C x K^P)")
    tables = ["mppi"]
    for task, table in mppi.tasks.items():
        tables += [f"mppi.tasks.{task}"] if any(k in table for k in values) else []
        tables += [
            f"mppi.tasks.{task}.{kind}"
            for kind in ("learned", "oracle")
            if any(k in table.get(kind, {}) for k in values)
        ]
    return [f"{t}.{k}={v}" for t in tables for k, v in values.items()]


def seed_std(values: list[float], seeds: int) -> float:
    """The std of the per-seed means (episodes seed-major, as Task.episode_starts orders them)."""
    v = np.asarray([np.nan if x is None else x for x in values], float).reshape(seeds, -1)
    return float(np.nanmean(v, axis=1).std()) if seeds > 1 else float("nan")


def rises(cells: list[dict]) -> list[dict]:
    """Where the error rises with K (the next larger K at the same rule, row, condition, H and step) beyond
    the larger of the two cells' seed stds."""
    out = []
    key = lambda c: (c["rule"], c["row"], c["condition"], c["horizon"], c.get("stride", 1))  # noqa: E731
    groups: dict[tuple, list[dict]] = {}
    for c in cells:
        groups.setdefault(key(c), []).append(c)
    for g in groups.values():
        g = sorted(g, key=lambda c: c["samples"])
        for a, b in zip(g, g[1:]):
            slack = np.nanmax([a["seed_std"] or 0.0, b["seed_std"] or 0.0, 0.0])  # (null: read back from a NaN)
            if b["mean"] - a["mean"] > slack:
                out.append({**{k: a.get(k, 1) for k in ("rule", "row", "condition", "horizon", "stride")},
                            "samples": [a["samples"], b["samples"]], "means": [a["mean"], b["mean"]],
                            "slack": slack})  # fmt: skip
    return out


def markdown(cells: list[dict], conditions: list[str]) -> str:
    """One table per row: a line per (rule, H, planner step), a column per condition x K."""
    ks = sorted({c["samples"] for c in cells})
    lines = []
    rules = list(dict.fromkeys(c["rule"] for c in cells))
    for row in dict.fromkeys(c["row"] for c in cells):
        lines += [
            f"\n### {row}\n",
            "| rule | H | step / dt | " + " | ".join(f"{cond} K={k}" for cond in conditions for k in ks) + " |",
        ]
        lines.append("| --- | --- | --- | " + " | ".join("---" for _ in conditions for _ in ks) + " |")
        lines_of = sorted({(c["rule"], c["horizon"], c.get("stride", 1)) for c in cells},
                          key=lambda r: (rules.index(r[0]), r[2], r[1]))  # fmt: skip
        for rule, h, stride in lines_of:
            found = {(c["condition"], c["samples"]): c for c in cells if c["row"] == row and c["rule"] == rule
                     and c["horizon"] == h and c.get("stride", 1) == stride}  # fmt: skip
            if found:
                out = []
                for cond in conditions:
                    for k in ks:
                        c = found.get((cond, k))
                        fail = f", {c['failed']} failed" if c and c["failed"] else ""
                        spread = c["seed_std"] or np.nan if c else np.nan
                        out.append(f"{c['mean']:.3f} ± {spread:.3f} (ESS {c['ess']:.0f}{fail})" if c else "-")
                lines.append(f"| {rule} | {h} | {stride:g} | " + " | ".join(out) + " |")
    lines.append(
        "\nEach cell: the headline metric's mean over all episodes ± the std of the per-seed means, m; ESS: the "
        "weights' mean effective sample size (sum w)^2 / sum w^2 per control step."
    )
    bad = rises(cells)
    lines.append(f"\nRises with K beyond the seed std: {len(bad)}" + "".join(
        f"\n- {b['row']}, {b['condition']}, {b['rule']}, H = {b['horizon']}, step {b['stride']:g} dt: K = "
        f"{b['samples'][0]} -> {b['samples'][1]}"
        f": {b['means'][0]:.3f} -> {b['means'][1]:.3f} m (slack {b['slack']:.3f})" for b in bad))  # fmt: skip
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="quadrotor")
    p.add_argument("--out", required=True, help="output directory (sweep.json, sweep.md)")
    p.add_argument("--conditions", required=True, help="comma-separated CONTEXT/TASK pairs")
    p.add_argument("--row", action="append", default=[], help="NAME=CONTROLLER[:MODEL], repeated")
    p.add_argument(
        "--merge",
        nargs="+",
        default=[],
        metavar="JSON",
        help="no runs: the cells of these sweep.json "
        "files (their conditions in --conditions' order) into OUT/sweep.md and sweep.png",
    )
    p.add_argument("--samples", default="128,512,4096", help="comma-separated K")
    p.add_argument("--horizons", default="20,30,40", help="comma-separated H")
    p.add_argument("--rules", default="fixed,ess:1", help="comma-separated temperature rules (fixed, ess:F)")
    p.add_argument(
        "--plan-strides",
        default="1",
        help="comma-separated planner steps, multiples of the control step "
        "(mppi.plan_dt = stride x dt; the oracle holds each action that long: the planner step's own limit)",
    )
    p.add_argument(
        "--look-ahead",
        type=int,
        default=0,
        help="control steps of look-ahead at every planner step "
        "(H = look-ahead / stride, replacing --horizons; 0: --horizons at every step)",
    )
    p.add_argument("--seeds", type=int, default=4)
    p.add_argument("--device", default="cpu")
    p.add_argument("--graph", action="store_true", help="replay each control step as one captured graph (CUDA)")
    p.add_argument("--set", action="append", default=[], help="scene override for every cell")
    p.add_argument("--resume", action="store_true", help="keep OUT/sweep.json's cells (same protocol), run the rest")
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    robot = get_robot(args.robot)
    conditions = args.conditions.split(",")
    if args.merge:
        cells = [
            c for f in args.merge for c in json.loads(Path(f).read_text())["cells"] if c["condition"] in conditions
        ]
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "sweep.md").write_text(markdown(cells, conditions) + "\n")
        plot_strides(cells, conditions, Path(args.out) / "sweep.png", by_horizon=not args.look_ahead)
        return
    if not args.row:
        raise SystemExit("mppi_sweep: expected --row NAME=CONTROLLER[:MODEL] (or --merge)")
    rows = []
    for spec in args.row:
        name, _, what = spec.partition("=")
        controller, _, model = what.partition(":")
        if not name or not controller:
            raise SystemExit(f"--row {spec!r}: expected NAME=CONTROLLER[:MODEL]")
        rows.append((name, controller, model or None))
    strides = [float(v) for v in args.plan_strides.split(",")]
    if any(v <= 0 for v in strides) or (args.look_ahead and any(args.look_ahead % v for v in strides)):
        raise SystemExit(f"--plan-strides {args.plan_strides}: expected positive steps that divide --look-ahead")

    def horizons(stride: float) -> list[int]:
        return [round(args.look_ahead / stride)] if args.look_ahead else [int(h) for h in args.horizons.split(",")]

    grid = [(rule, int(k), h, stride) for rule in args.rules.split(",") for stride in strides for h in horizons(stride)
            for k in args.samples.split(",")]  # fmt: skip
    base = robot.load_scene(overrides=args.set)
    for rule, _, _, _ in grid:
        rule_overrides(rule, base.mppi)
    out = Path(args.out)
    path = out / "sweep.json"
    record = {"robot": robot.name, "rows": rows, "conditions": conditions, "graph": args.graph,
              "plan_strides": strides, "look_ahead": args.look_ahead,
              **protocol(robot.load_scene(overrides=args.set), args.seeds, 0, args.device, args.set)}  # fmt: skip
    record = json.loads(json.dumps(record))  # as it reads back (tuples as lists)
    cells: list[dict] = []
    if path.exists():
        if not args.resume:
            raise SystemExit(f"mppi_sweep: {path} exists: expected a new --out (or --resume)")
        old = json.loads(path.read_text())
        if {k: old.get(k) for k in record} != record:
            raise SystemExit(f"--resume: {path} ran with another protocol; expected {record}")
        cells = old["cells"]
    done = {(c["rule"], c["samples"], c["horizon"], c.get("stride", 1), c["row"], c["condition"]) for c in cells}
    for rule, k, h, stride in grid:
        sets = [*args.set, *rule_overrides(rule, base.mppi), f"mppi.num_samples={k}", f"mppi.horizon={h}"]
        sets += [f"mppi.plan_dt={stride * base.dt!r}"] if stride != 1 else []
        scene = robot.load_scene(overrides=sets)
        for name, controller, model in rows:
            for cond in conditions:
                if (rule, k, h, stride, name, cond) in done:
                    continue
                context, _, task = cond.partition("/")
                t0 = time.perf_counter()
                r, _ = evaluate(scene, task, context, controller, seeds=args.seeds, device=args.device, model=model,
                                capture=args.graph)  # fmt: skip
                m = r["metric"]
                cell = {"rule": rule, "samples": k, "horizon": h, "stride": stride, "plan_dt": stride * base.dt,
                        "row": name, "condition": cond,
                        "mean": r[f"{m}_mean_m"], "std": r[f"{m}_std_m"],
                        "seed_std": seed_std(r[f"{m}_episode_m"], args.seeds), "failed": r["failed_episodes"],
                        "episodes": r["episodes"], "ess": r["effective_sample_size_mean"],
                        "ess_share": r["effective_sample_size_mean"] / k,
                        "wall_s": time.perf_counter() - t0}  # fmt: skip
                cells.append(cell)
                write_json(path, {**record, "cells": cells, "rises": rises(cells)})
                print(f"{rule:9s} K={k:5d} H={h:3d} x{stride:g} {name:16s} {cond:16s} {cell['mean']:.4f} ± "
                      f"{cell['seed_std']:.4f} m"
                      f" ESS {cell['ess']:7.1f} {cell['failed']}/{cell['episodes']} failed ({cell['wall_s']:.0f} s)",
                      flush=True)  # fmt: skip
    table = markdown(cells, conditions)
    (out / "sweep.md").write_text(table + "\n")
    print(table)
    if len(strides) > 1:
        plot_strides(cells, conditions, out / "sweep.png", by_horizon=not args.look_ahead)


def plot_strides(cells: list[dict], conditions: list[str], path: Path, by_horizon: bool = False) -> None:
    """The error against the planner's step, a panel per condition, a line per row and K and look-ahead (with
    ``by_horizon``: and H, the same work at every step)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(conditions), figsize=(3.6 * len(conditions), 3.2), squeeze=False)
    for ax, cond in zip(axes[0], conditions):
        lines: dict[tuple, list[dict]] = {}
        for c in cells:
            if c["condition"] == cond:
                key = (
                    c["row"],
                    c["rule"],
                    c["samples"],
                    c["horizon"] if by_horizon else c["horizon"] * c.get("stride", 1),
                )
                lines.setdefault(key, []).append(c)
        for (row, rule, k, size), group in lines.items():
            group = sorted(group, key=lambda c: c.get("stride", 1))
            x = [c.get("stride", 1) for c in group]
            what = f"H = {size}" if by_horizon else f"look-ahead {size:g} dt"
            ax.errorbar(x, [c["mean"] for c in group], yerr=[c["seed_std"] or 0.0 for c in group], marker="o",
                        capsize=3, label=f"{row} (K {k}, {what})")  # fmt: skip
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")  # (lost episodes run to metres)
        ax.set_title(cond)
        ax.set_xlabel("planner step / control step")
        ax.set_ylabel("error (m)")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
