#!/usr/bin/env python3
"""Adaptation you can measure: each robot's task in families of contexts no model was trained or tuned
on, their parameters drawn per episode from a seed, every row flying the same episodes.

Quadrotor (goal reaching; N; the training winds are constant per episode, uniform in [-1, 1] N along x):
  step          one change between two levels in [-1, 1] (at least 0.5 apart) at 2-3.5 s
  step_beyond   from a level in [-1, 1] to one of magnitude 1-1.5 (up to 1.5x past the range) at 2-3.5 s
  square        a square wave along x: mean in [-0.5, 0.5], amplitude 0.5-1, period 1.5-3 s
  gusts         a base in [-0.5, 0.5] and 2-3 gusts of 1-2 N lasting 0.3-0.6 s from 2 s on
  ramp          linear from one level in [-1.5, 1.5] to another over the episode (continuous)
  rotating      0.5-1.5 N turning in the horizontal plane at 0.5-2 rad/s (continuous; y is never trained)
  turbulent     an Ornstein-Uhlenbeck process in x and y, std 0.7 N, correlation time 0.5 s (continuous)
(No spatial field other than the fan yet: a wind given as data is a function of time.) Scores per episode,
from the position error |p_k - p_ref| at every step (the goal's approach, the first 2 s, excluded):
after-change RMS over the first second after each change at or after 2 s; settled RMS over the rest of
[2 s, end) (for continuous families: all of it).

Rolling robot (circle tracking, the mean distance to the path; trained on uniform floors of relative friction
0.2-1.0, never on patches of other frictions):
  patches          2-4 rectangles of 0.2-0.6 m anywhere on the cloth, each of a friction in [0.2, 1.0]
  patches_beyond   the same with frictions in [0.1, 0.2) or (1.0, 1.5] (past the range)
  uniform_beyond   the whole table at a friction in [0.1, 0.2) or (1.0, 1.5]
Pushing (goal reaching, the minimum distance to the goal; trained with the weight at 0, 1.8 and 3.6 cm):
  offset_beyond    the weight fixed at -6..-1 or 4.5..6 cm
  moving           the weight from X to Y (-5..5 cm, at least 2 apart) at push 5-15
  across           the weight off the long axis: along it in the training range 0..3.6 cm, across it 1-2.5 cm
                   either way (the models' e is the long-axis position: no row, not even Phase 1, is told this)
Scored by the task's own episode metric.

Each Phase 2 row (the scene's latent estimate, h, the fitted context) is paired with the Fixed NODE and with Ours
(Phase 1) episode by episode (sign tests, two-sided), over all episodes and over those where the Fixed NODE's context
is wrong: the RMS over the scored steps of the difference between the privileged context it met (env.privileged,
recorded per step on its own episode: a floor's friction depends on the path) and the one it holds (the robot's assumed
context, or e at the episode's start), in training standard deviations of its model's e (a component that never
varied in training: their mean), above WRONG. JSON, a markdown table and a PNG.

    python tools/generalisation_benchmark.py --out OUT --seeds 1 --set mppi.num_samples=128 --set mppi.horizon=30
    python tools/generalisation_benchmark.py --robot sphero --out OUT
    python tools/generalisation_benchmark.py --robot push --out OUT
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

from wpcanode import get_robot
from wpcanode.core.fileio import atomic_write, write_json
from wpcanode.evaluate import evaluate
from wpcanode.learning.checkpoint import load_checkpoint
from wpcanode.planning.context_fit import varied_context
from wpcanode.render import pyplot, save_png
from wpcanode.robots.quadrotor.winds import wind_series

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def rows_of(robot: str) -> dict:
    """name: (controller, model, scene overrides) of every row the robot has. Ours (Phase 2) plans with the scene's
    latent estimate; the three rows after it with each one: the adaptive module h (the paper), the context fitted
    through f and g, and h handing over to the fit after a change (docs/models.md)."""
    m = SCENES / robot / "models"
    rows = {"PID": ("pid", None, [])} if robot == "quadrotor" else {}
    rows |= {
        "Oracle MPPI": ("mppi-oracle", None, []),
        "Ours (Phase 1)": ("mppi", m / "phase1", []),
        "Ours (Phase 2)": ("mppi", m / "phase2", []),
        "Ours (Phase 2: h)": ("mppi", m / "phase2", ["mppi.latent_estimate=module"]),
        "Ours (Phase 2: fit)": ("mppi", m / "phase2", ["mppi.latent_estimate=fit", "mppi.latent_lead=0"]),
        "Ours (Phase 2: handover)": ("mppi", m / "phase2", ["mppi.latent_estimate=handover"]),
        "Fixed NODE": ("mppi-fixed", m / "phase1", []),
    }
    if robot in ("quadrotor", "push"):
        rows["RMA"] = ("rma", m / "rma", [])
    if robot == "quadrotor":
        rows["DATT"] = ("datt", m / "datt", [])
    return rows


PHASE2 = (
    "Ours (Phase 2)",
    "Ours (Phase 2: h)",
    "Ours (Phase 2: fit)",
    "Ours (Phase 2: handover)",
)  # the rows paired with the Fixed NODE, Phase 1


def pair_key(name: str, other: str) -> str:
    """The result key of Phase 2 row ``name`` paired with row ``other``: phase2_vs_Fixed NODE, phase2: fit_vs_..."""
    return "phase2" + name[len("Ours (Phase 2") : -1] + "_vs_" + other


TASKS = {"quadrotor": "goal", "sphero": "circle", "push": "goal"}
WRONG = 0.5  # training standard deviations: the Fixed NODE's context is wrong in an episode where it errs by more
FAMILIES = {
    "quadrotor": ("step", "step_beyond", "square", "gusts", "ramp", "rotating", "turbulent"),
    "sphero": ("patches", "patches_beyond", "uniform_beyond"),
    "push": ("offset_beyond", "moving", "across"),
}
CONTINUOUS = ("ramp", "rotating", "turbulent")
DURATION = 5.0  # s: the quadrotor's goal episode
SCORED_FROM = 2.0  # s: the goal's approach before it is not scored
AFTER = 1.0  # s after a change that count as its response


def draw(family: str, rng: np.random.Generator, dt: float) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """One quadrotor episode's wind: sample times (s), forces (T, 3) N, and the change times (s; none if
    continuous)."""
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
        raise SystemExit(f"unknown family {family!r}: expected one of {', '.join(FAMILIES['quadrotor'])}")
    return t, f, [c for c in changes if c < DURATION]


def _beyond(rng: np.random.Generator) -> float:
    """A relative friction outside the rolling robot's training range: [0.1, 0.2) or (1.0, 1.5]."""
    return float(rng.uniform(0.1, 0.2) if rng.uniform() < 0.5 else rng.uniform(1.0, 1.5))


def context_spec(robot: str, family: str, rng: np.random.Generator, scene) -> str:
    """One episode's context spec of the rolling robot's or pushing's family."""
    if robot == "sphero":
        if family == "uniform_beyond":
            return f"mu:{_beyond(rng):.4f}"
        half_x, half_y = scene.floor.length / 2, scene.floor.width / 2
        rects = []
        for _ in range(rng.integers(2, 5)):
            w, h = rng.uniform(0.2, 0.6, 2)
            x0, y0 = rng.uniform(-half_x, half_x - w), rng.uniform(-half_y, half_y - h)
            mu = rng.uniform(0.2, 1.0) if family == "patches" else _beyond(rng)
            rects.append(f"{x0:.3f},{y0:.3f},{x0 + w:.3f},{y0 + h:.3f},{mu:.4f}")
        return f"patches:{scene.floor.cloth};" + ";".join(rects)
    if family == "offset_beyond":
        return f"com:{rng.uniform(-6, -1) if rng.uniform() < 0.5 else rng.uniform(4.5, 6):.3f}"
    if family == "across":
        return f"com:{rng.uniform(0, 3.6):.3f}/{rng.choice([-1, 1]) * rng.uniform(1.0, 2.5):.3f}"
    x = rng.uniform(-5, 5)
    y = x
    while abs(y - x) < 2:
        y = rng.uniform(-5, 5)
    return f"com:{x:.3f}>{y:.3f}@{rng.integers(5, 16)}"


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


def context_error(met: np.ndarray, held: np.ndarray, model, scored: np.ndarray) -> list[float]:
    """Per episode, the RMS over the ``scored`` steps (steps,) of |met - held| (met (E, steps, ne), held (E, ne)) with
    each component in training standard deviations of ``model``'s e (a component that never varied: their mean)."""
    varied = varied_context(model)
    std = model.e_std.detach().cpu().numpy().astype(float)
    std[[i for i in range(len(std)) if i not in varied]] = std[varied].mean()
    d = np.linalg.norm((met - held[:, None]) / std, axis=-1)[:, scored]
    return np.sqrt(np.mean(d**2, axis=1)).tolist()


def run_row(robot, scene, task_name, contexts, controller, model, seeds, device, changes=None) -> dict:
    """One row over the episodes: the quadrotor's after-change and settled RMS from its error per step, or
    the task's own metric per episode; for the Fixed NODE also how wrong its context was (``context_error``)."""
    errs, met = [], []
    reference = robot.make_task(scene, task_name, len(contexts), device) if robot.name == "quadrotor" else None
    fixed = controller == "mppi-fixed"

    def on_step(k, env):
        if reference is not None:  # |p_k - p_ref,k| before control step k
            reference.write_reference(env.step_count)
            errs.append(np.linalg.norm(env.x.numpy()[:, :3] - reference.reference.numpy()[:, :3], axis=1))
        if fixed:  # the context it met
            met.append(env.privileged.numpy().copy())

    t0 = time.perf_counter()
    metrics, _ = evaluate(scene, task_name, contexts, controller, seeds=seeds, device=device,
                          model=str(model) if model else None,
                          on_step=on_step if reference is not None or fixed else None)  # fmt: skip
    name = metrics["metric"]
    out = {"metric": name, f"{name}_m": metrics[f"{name}_episode_m"], f"{name}_mean_m": metrics[f"{name}_mean_m"],
           "failed": metrics["failed_episodes"], "wall_time_s": time.perf_counter() - t0}  # fmt: skip
    if errs:
        err = np.array(errs).T  # (E, steps)
        after, settled = (np.array(v) for v in zip(*[scores(err[i], changes[i], scene.dt) for i in range(len(err))]))
        out |= {
            "after_change_rms_m": after.tolist(),
            "settled_rms_m": settled.tolist(),
            "after_change_mean_m": None if np.all(np.isnan(after)) else float(np.nanmean(after)),
            "settled_mean_m": float(np.nanmean(settled)),
            "max_error_scored_m": float(err[:, int(SCORED_FROM / scene.dt) :].max()),
        }
    if fixed:
        met = np.stack(met, axis=1)  # (E, steps, ne)
        assumed = robot.control.fixed_node_context(scene)
        held = met[:, 0] if assumed is None else np.broadcast_to(np.asarray(assumed, float), met[:, 0].shape)
        scored = np.ones(met.shape[1], bool)
        if reference is not None:
            scored = np.arange(met.shape[1]) * scene.dt >= SCORED_FROM
        out["context_error_std"] = context_error(met, held, load_checkpoint(model, device="cpu")[0], scored)
    return out


def score_key(robot: str, cell: dict, row: dict) -> str:
    """The per-episode list a family's pairing uses."""
    if robot != "quadrotor":
        return f"{row['metric']}_m"
    return "settled_rms_m" if cell["continuous"] else "after_change_rms_m"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="quadrotor", choices=sorted(FAMILIES))
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", type=int, default=1, help="the task's starts per seed each")
    p.add_argument("--seed", type=int, default=0, help="the draws' seed")
    p.add_argument("--families", default=None, help="comma-separated (default: all of the robot's)")
    p.add_argument("--rows", default=None, help="comma-separated (default: all of the robot's)")
    p.add_argument("--set", action="append", default=[], help="scene override")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    robot = get_robot(args.robot)
    known = rows_of(args.robot)
    families = [f.strip() for f in (args.families or ",".join(FAMILIES[args.robot])).split(",")]
    rows = [r.strip() for r in (args.rows or ",".join(known)).split(",")]
    for r in rows:
        if r not in known:
            raise SystemExit(f"--rows: unknown row {r!r}; expected some of {', '.join(known)}")
    for f in families:
        if f not in FAMILIES[args.robot]:
            raise SystemExit(f"--families: unknown {f!r}; expected some of {', '.join(FAMILIES[args.robot])}")
    scene = robot.load_scene(overrides=args.set)
    scenes = {r: robot.load_scene(overrides=[*args.set, *known[r][2]]) if known[r][2] else scene for r in rows}
    task_name = TASKS[args.robot]
    n = robot.make_task(scene, task_name, 1, args.device).starts_per_seed * args.seeds
    out = Path(args.out)
    result = {"command": " ".join(["python", *sys.argv]), "robot": args.robot, "task": task_name,
              "overrides": args.set, "episodes": n, "seed": args.seed, "families": {}}  # fmt: skip
    if args.robot == "quadrotor":
        result |= {"after_window_s": AFTER, "scored_from_s": SCORED_FROM}
    for family in families:
        # a family's draws depend on the seed and the family only: a --families subset repeats them
        rng = np.random.default_rng([args.seed, FAMILIES[args.robot].index(family)])
        changes = None
        if args.robot == "quadrotor":
            draws = [draw(family, rng, scene.dt) for _ in range(n)]
            contexts = [wind_series(t, f, scene.dt, f"{family}[{i}]") for i, (t, f, _) in enumerate(draws)]
            changes = [c for _, _, c in draws]
        else:
            contexts = [context_spec(args.robot, family, rng, scene) for _ in range(n)]
        cell = {"continuous": args.robot == "quadrotor" and family in CONTINUOUS, "rows": {}}
        if args.robot != "quadrotor":
            cell["contexts"] = contexts
        for row in rows:
            controller, model, _ = known[row]
            c = run_row(robot, scenes[row], task_name, contexts, controller, model, args.seeds, args.device, changes)
            cell["rows"][row] = c
            print(f"{family:14s} {row:20s} {c['metric']} {c[c['metric'] + '_mean_m']:.4f}"
                  + (f"  after {c['after_change_mean_m']}  settled {c['settled_mean_m']:.4f}" if changes else "")
                  + f"  failed {c['failed']}", flush=True)  # fmt: skip
        for name in PHASE2:
            ours = cell["rows"].get(name)
            for other in ("Fixed NODE", "Ours (Phase 1)"):
                if ours is None or other not in cell["rows"]:
                    continue
                key = score_key(args.robot, cell, ours)
                a, b = np.array(ours[key], float), np.array(cell["rows"][other][key], float)
                wins, losses = int(np.sum(a < b)), int(np.sum(a > b))
                pair = {"score": key, "wins": wins, "losses": losses, "sign_test_p": sign_test(wins, losses)}
                if other == "Fixed NODE":  # the episodes where its context is wrong
                    wrong = np.array(cell["rows"][other]["context_error_std"]) > WRONG
                    w, lo = int(np.sum((a < b) & wrong)), int(np.sum((a > b) & wrong))
                    pair["context_wrong"] = {"episodes": int(wrong.sum()), "wins": w, "losses": lo,
                                             "sign_test_p": sign_test(w, lo)}  # fmt: skip
                cell[pair_key(name, other)] = pair
        result["families"][family] = cell
        write_json(out / "benchmark.json", result)
    atomic_write(out / "benchmark.md", lambda tmp: tmp.write_text(table(result, rows)))
    plot(result, rows, out / "benchmark.png")
    print(f"-> {out}/benchmark.json, benchmark.md, benchmark.png")
    return 0


def _cells(result: dict, rows: list[str]):
    """(family, score label, value key, paired here) of every line of the table."""
    for family, cell in result["families"].items():
        if result["robot"] != "quadrotor":
            metric = next(iter(cell["rows"].values()))["metric"]
            yield family, metric, f"{metric}_mean_m", True
            continue
        if not cell["continuous"]:
            yield family, "first second after a change", "after_change_mean_m", True
        yield family, "settled", "settled_mean_m", cell["continuous"]


def table(result: dict, rows: list[str]) -> str:
    head = (
        "| family | score (m) | "
        + " | ".join(rows)
        + " | Phase 2 vs the Fixed NODE (wins, p; where its context is wrong) |\n"
    )
    head += "| --- | --- | " + " | ".join("---" for _ in rows) + " | --- |\n"
    lines = []
    for family, label, key, paired in _cells(result, rows):
        cell = result["families"][family]
        vals = []
        for r in rows:
            v, failed = cell["rows"][r].get(key), cell["rows"][r]["failed"]
            vals.append("-" if v is None else f"{v:.3f}" + (f" ({failed} failed)" if failed else ""))
        pairs = []
        for name in (r for r in PHASE2 if r in rows):
            pair = cell.get(pair_key(name, "Fixed NODE"))
            if pair and paired:
                p = f"p = {pair['sign_test_p']:.3f}" if pair["sign_test_p"] >= 0.001 else "p < 0.001"
                who = name[len("Ours (Phase 2") : -1].lstrip(": ") or "Phase 2"  # Phase 2, h, fit
                wrong = pair["context_wrong"]
                pairs.append(
                    f"{who} {pair['wins']} of {result['episodes']} ({p}; {wrong['wins']} of {wrong['episodes']})"
                )
        lines.append(f"| {family} | {label} | " + " | ".join(vals) + f" | {'; '.join(pairs)} |")
    return head + "\n".join(lines) + "\n"


def plot(result: dict, rows: list[str], path: Path) -> None:
    plt = pyplot()
    lines = [c for c in _cells(result, rows) if c[3]]
    fig, ax = plt.subplots(figsize=(11, 4))
    width = 0.8 / len(rows)
    for j, r in enumerate(rows):
        vals = [result["families"][f]["rows"][r].get(key) for f, _, key, _ in lines]
        ax.bar(np.arange(len(lines)) + j * width, [np.nan if v is None else v for v in vals], width, label=r)
    ax.set_xticks(np.arange(len(lines)) + 0.4 - width / 2, [f for f, *_ in lines])
    ax.set_ylabel("m (the paired score)")
    ax.set_title(f"{result['robot']}: {result['task']} in contexts no model was trained on")
    ax.legend(fontsize=7, ncol=4)
    save_png(fig, path)


if __name__ == "__main__":
    sys.exit(main())
