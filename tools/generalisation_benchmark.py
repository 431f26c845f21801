#!/usr/bin/env python3
"""Adaptation you can measure: the quadrotor's goal reaching in families of winds no model was trained
or tuned on, their parameters drawn per episode from a seed, every row flying the same episodes.

Families (N; the training winds are constant per episode, uniform in [-1, 1] N along x):
  step          one change between two levels in [-1, 1] (at least 0.5 apart) at 2-3.5 s
  step_beyond   from a level in [-1, 1] to one of magnitude 1-1.5 (up to 1.5x past the range) at 2-3.5 s
  square        a square wave along x: mean in [-0.5, 0.5], amplitude 0.5-1, period 1.5-3 s
  gusts         a base in [-0.5, 0.5] and 2-3 gusts of 1-2 N lasting 0.3-0.6 s from 2 s on
  ramp          linear from one level in [-1.5, 1.5] to another over the episode (continuous)
  rotating      0.5-1.5 N turning in the horizontal plane at 0.5-2 rad/s (continuous; y is never trained)
  turbulent     an Ornstein-Uhlenbeck process in x and y, std 0.7 N, correlation time 0.5 s (continuous)
(No spatial field other than the fan yet: a wind given as data is a function of time.)

Scores per episode, from the position error |p_k - p_ref| at every step (the goal's approach, the first 2 s,
excluded): after-change RMS over the first second after each change at or after 2 s; settled RMS over the rest
of [2 s, end) (for continuous families: all of it). Ours (Phase 2) is paired with the Fixed NODE and with Ours
(Phase 1) episode by episode (sign tests, two-sided). JSON, a markdown table and a PNG.

    python tools/generalisation_benchmark.py --out OUT --seeds 1 --set mppi.num_samples=128 --set mppi.horizon=30
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

from wpcanode.core.fileio import atomic_write, write_json
from wpcanode.evaluate import evaluate
from wpcanode.render import pyplot, save_png
from wpcanode.robots.quadrotor.scene import load_scene
from wpcanode.robots.quadrotor.tasks import Task
from wpcanode.robots.quadrotor.winds import wind_series

MODELS = Path(__file__).resolve().parents[1] / "scenes" / "quadrotor" / "models"
ROWS = {  # name: (controller, model)
    "PID": ("pid", None),
    "Oracle MPPI": ("mppi-oracle", None),
    "Ours (Phase 1)": ("mppi", MODELS / "phase1"),
    "Ours (Phase 2)": ("mppi", MODELS / "phase2"),
    "Fixed NODE": ("mppi-fixed", MODELS / "phase1"),
    "RMA": ("rma", MODELS / "rma"),
    "DATT": ("datt", MODELS / "datt"),
}
FAMILIES = ("step", "step_beyond", "square", "gusts", "ramp", "rotating", "turbulent")
CONTINUOUS = ("ramp", "rotating", "turbulent")
DURATION = 5.0  # s: the goal task's episode
SCORED_FROM = 2.0  # s: the goal's approach before it is not scored
AFTER = 1.0  # s after a change that count as its response


def draw(family: str, rng: np.random.Generator, dt: float) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """One episode's wind: sample times (s), forces (T, 3) N, and the change times (s; none if continuous)."""
    t = np.arange(int(DURATION / dt) + 1) * dt
    f = np.zeros((len(t), 3))
    changes: list[float] = []
    if family in ("step", "step_beyond"):
        a = rng.uniform(-1, 1)
        if family == "step":
            b = a
            while abs(b - a) < 0.5:
                b = rng.uniform(-1, 1)
        else:
            b = rng.choice([-1, 1]) * rng.uniform(1.0, 1.5)
        tc = rng.uniform(2.0, 3.5)
        f[:, 0] = np.where(t < tc, a, b)
        changes = [tc]
    elif family == "square":
        mean, amp, period, phase = rng.uniform(-0.5, 0.5), rng.uniform(0.5, 1.0), rng.uniform(1.5, 3.0), rng.uniform()
        half = np.floor(t / (period / 2) + 2 * phase)
        f[:, 0] = mean + amp * np.where(half % 2 == 0, 1.0, -1.0)
        changes = [float(t[k]) for k in range(1, len(t)) if half[k] != half[k - 1]]
    elif family == "gusts":
        f[:, 0] = rng.uniform(-0.5, 0.5)
        start = 2.0
        for _ in range(rng.integers(2, 4)):
            start += rng.uniform(0.1, 0.6)
            length, amp, angle = rng.uniform(0.3, 0.6), rng.uniform(1, 2), rng.uniform(0, 2 * math.pi)
            on = (t >= start) & (t < start + length)
            f[on, 0] += amp * math.cos(angle)
            f[on, 1] += amp * math.sin(angle)
            changes += [start, start + length]
            start += length
    elif family == "ramp":
        f[:, 0] = np.linspace(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), len(t))
    elif family == "rotating":
        mag, rate, angle = rng.uniform(0.5, 1.5), rng.uniform(0.5, 2.0) * rng.choice([-1, 1]), rng.uniform(0, 6.3)
        f[:, 0], f[:, 1] = mag * np.cos(angle + rate * t), mag * np.sin(angle + rate * t)
    elif family == "turbulent":
        theta, sigma = 1.0 / 0.5, 0.7
        x = rng.normal(0, sigma, 2)
        for k in range(len(t)):
            f[k, :2] = x
            x = x - theta * x * dt + sigma * math.sqrt(2 * theta * dt) * rng.normal(size=2)
    else:
        raise SystemExit(f"unknown family {family!r}: expected one of {', '.join(FAMILIES)}")
    return t, f, [c for c in changes if c < DURATION]


def scores(err: np.ndarray, changes: list[float], dt: float) -> tuple[float, float]:
    """(after-change RMS, settled RMS) of one episode's error per step; NaN where a window is empty."""
    t = np.arange(len(err)) * dt
    after = np.zeros(len(err), bool)
    for c in changes:
        if c >= SCORED_FROM:
            after |= (t >= c) & (t < c + AFTER)
    scored = t >= SCORED_FROM
    near = np.zeros(len(err), bool)
    for c in changes:
        near |= (t >= c) & (t < c + AFTER)

    def rms(mask):
        return float(np.sqrt(np.mean(err[mask] ** 2))) if mask.any() else math.nan

    return rms(after), rms(scored & ~near)


def sign_test(wins: int, losses: int) -> float:
    """Two-sided sign test p-value (ties dropped)."""
    n = wins + losses
    if n == 0:
        return 1.0
    k = min(wins, losses)
    return min(1.0, 2 * sum(math.comb(n, i) for i in range(k + 1)) / 2**n)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", type=int, default=1, help="8 starts per seed")
    p.add_argument("--seed", type=int, default=0, help="the draws' seed")
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--rows", default=",".join(ROWS))
    p.add_argument("--set", action="append", default=[], help="scene override")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    families = [f.strip() for f in args.families.split(",")]
    rows = [r.strip() for r in args.rows.split(",")]
    for r in rows:
        if r not in ROWS:
            raise SystemExit(f"--rows: unknown row {r!r}; expected some of {', '.join(ROWS)}")
    scene = load_scene(overrides=args.set)
    dt, n = scene.dt, 8 * args.seeds
    out = Path(args.out)
    result = {"command": " ".join(["python", *sys.argv]), "overrides": args.set, "episodes": n, "seed": args.seed,
              "after_window_s": AFTER, "scored_from_s": SCORED_FROM, "families": {}}  # fmt: skip
    for fi, family in enumerate(families):
        rng = np.random.default_rng([args.seed, fi])
        draws = [draw(family, rng, dt) for _ in range(n)]
        specs = [wind_series(t, f, dt, f"{family}[{i}]") for i, (t, f, _) in enumerate(draws)]
        cell = {"continuous": family in CONTINUOUS, "rows": {}}
        for row in rows:
            controller, model = ROWS[row]
            errs, reference = [], Task(scene, "goal", n, args.device)

            def record(k, env, errs=errs, reference=reference):  # |p_k - p_ref,k| before control step k
                reference.write_reference(env.step_count)
                errs.append(np.linalg.norm(env.x.numpy()[:, :3] - reference.reference.numpy()[:, :3], axis=1))

            t0 = time.perf_counter()
            metrics, _ = evaluate(scene, "goal", specs, controller, seeds=args.seeds, device=args.device,
                                  model=str(model) if model else None, on_step=record)  # fmt: skip
            err = np.array(errs).T  # (E, steps)
            per = [scores(err[i], draws[i][2], dt) for i in range(n)]
            after, settled = (np.array(v) for v in zip(*per))
            cell["rows"][row] = {
                "after_change_rms_m": after.tolist(),
                "settled_rms_m": settled.tolist(),
                "final_rmse_m": metrics["rmse_episode_m"],
                "after_change_mean_m": float(np.nanmean(after)) if not np.all(np.isnan(after)) else None,
                "settled_mean_m": float(np.nanmean(settled)),
                "final_rmse_mean_m": metrics["rmse_mean_m"],
                "max_error_scored_m": float(err[:, int(SCORED_FROM / dt) :].max()),
                "failed": metrics["failed_episodes"],
                "wall_time_s": time.perf_counter() - t0,
            }
            c = cell["rows"][row]
            print(f"{family:12s} {row:16s} after {c['after_change_mean_m']}  settled {c['settled_mean_m']:.4f}  "
                  f"failed {c['failed']}", flush=True)  # fmt: skip
        ours = cell["rows"].get("Ours (Phase 2)")
        for other in ("Fixed NODE", "Ours (Phase 1)"):
            if ours is None or other not in cell["rows"]:
                continue
            key = "settled_rms_m" if cell["continuous"] else "after_change_rms_m"
            a, b = np.array(ours[key]), np.array(cell["rows"][other][key])
            wins, losses = int(np.sum(a < b)), int(np.sum(a > b))
            cell[f"phase2_vs_{other}"] = {"score": key, "wins": wins, "losses": losses,
                                          "sign_test_p": sign_test(wins, losses)}  # fmt: skip
        result["families"][family] = cell
        write_json(out / "benchmark.json", result)
    atomic_write(out / "benchmark.md", lambda tmp: tmp.write_text(table(result, rows)))
    plot(result, rows, out / "benchmark.png")
    print(f"-> {out}/benchmark.json, benchmark.md, benchmark.png")
    return 0


def table(result: dict, rows: list[str]) -> str:
    head = "| family | score | " + " | ".join(rows) + " | Phase 2 vs Fixed NODE (wins, p) |\n"
    head += "| --- | --- | " + " | ".join("---" for _ in rows) + " | --- |\n"
    lines = []
    for family, cell in result["families"].items():
        for key, label in (("after_change_mean_m", "first second after a change"), ("settled_mean_m", "settled")):
            if cell["continuous"] and key == "after_change_mean_m":
                continue
            vals = []
            for r in rows:
                v = cell["rows"][r][key]
                failed = cell["rows"][r]["failed"]
                vals.append("-" if v is None else f"{v:.3f}" + (f" ({failed} failed)" if failed else ""))
            pair = cell.get("phase2_vs_Fixed NODE")
            vs = f"{pair['wins']} of {result['episodes']}, p = {pair['sign_test_p']:.3f}" if pair else ""
            score_is_paired = (key == "settled_mean_m") == cell["continuous"]
            lines.append(f"| {family} | {label} | " + " | ".join(vals) + f" | {vs if score_is_paired else ''} |")
    return head + "\n".join(lines) + "\n"


def plot(result: dict, rows: list[str], path: Path) -> None:
    plt = pyplot()
    fams = list(result["families"])
    fig, ax = plt.subplots(figsize=(11, 4))
    width = 0.8 / len(rows)
    for j, r in enumerate(rows):
        vals = []
        for f in fams:
            c = result["families"][f]
            v = c["rows"][r]["settled_mean_m" if c["continuous"] else "after_change_mean_m"]
            vals.append(np.nan if v is None else v)
        ax.bar(np.arange(len(fams)) + j * width, vals, width, label=r)
    ax.set_xticks(np.arange(len(fams)) + 0.4 - width / 2, fams)
    ax.set_ylabel("position RMS (m): after a change, or settled (continuous)")
    ax.set_title("Quadrotor goal reaching in winds no model was trained on")
    ax.legend(fontsize=7, ncol=4)
    save_png(fig, path)


if __name__ == "__main__":
    sys.exit(main())
