"""The paper's pushing experiment (its planar-pushing table): the box from similar start poses to the
goal under the five centre-of-mass conditions, for Ours (Phase 2: z~ from the box's own push history)
and the Fixed NODE (the Phase 1 model assuming the weight at the centre), every trial of a cell in
parallel; the minimum distance to the goal (cm) beside the paper's values, the compute time per
planning step and the training sample counts (the paper's extra columns), the obstacle case (the same
model, the barrier added at test time), JSON per cell, markdown and pictures of the box's trajectories.
``wpcanode demo --robot push`` runs it on the shipped models; ``wpcanode experiment --robot push`` on any."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .scene import CONDITIONS

ROWS = (("Ours", "mppi", "phase2"), ("Fixed NODE", "mppi-fixed", "phase1"))
# Reference rows: the same model with the privileged weight position (what Phase 2 infers), and MPPI
# through the true simulator with the weight held (a GPU's work: wpcanode experiment --robot push --all).
# RMA: the model-free baseline, an exported policy (wpcanode train-policy --method rma).
EXTRA_ROWS = (
    ("Ours (Phase 1, privileged)", "mppi", "phase1"),
    ("Oracle MPPI", "mppi-oracle", None),
    ("RMA", "rma", "rma"),
)
COLORS = {
    "Ours": "tab:blue",
    "Fixed NODE": "tab:orange",
    "Ours (Phase 1, privileged)": "tab:green",
    "Oracle MPPI": "tab:gray",
    "RMA": "tab:purple",
}
# The paper's table (tab:real_world_pushing), cm, and its extra columns.
PAPER = {
    "Fixed NODE": {
        "conditions": ("4.781 ± 0.571", "4.587 ± 0.516", "2.285 ± 0.411", "3.368 ± 0.643", "4.174 ± 0.740"),
        "compute_ms": "6.637 ± 0.145",
        "samples": "348K",
    },
    "RMA": {
        "conditions": ("0.471 ± 0.120", "1.265 ± 0.205", "7.072 ± 0.175", "0.491 ± 0.035", "9.548 ± 1.932"),
        "compute_ms": "0.398 ± 0.069",
        "samples": "600K",
    },
    "Ours": {
        "conditions": ("0.447 ± 0.256", "1.129 ± 0.302", "2.408 ± 0.796", "1.040 ± 0.314", "1.713 ± 1.918"),
        "compute_ms": "7.799 ± 0.236",
        "samples": "355K",
    },
}


def training_samples(checkpoint: Path) -> int | None:
    """Transitions behind the checkpoint: a model's training summary (Phase 1's data and Phase 2's
    own) or a policy's environment steps (PPO and, for RMA, the adaptation module's rollouts)."""
    import json

    for name, read in (("model.json", lambda m: m.get("summary", {}).get("training_transitions")),
                       ("policy.json", lambda m: m.get("env_steps"))):  # fmt: skip
        try:
            return read(json.loads((checkpoint / name).read_text()))
        except (OSError, ValueError):
            continue
    return None


def planning_time_ms(scene, controller: str, model: str | None, device, steps: int = 20) -> tuple[float, float]:
    """(mean, std) ms of one planning step for one box (the paper's column), timed call by call."""
    import warp as wp

    from ...evaluate import make_controller
    from ...robot import get_robot

    robot = get_robot(scene.robot)
    env = robot.make_env(scene, 1, context="training", device=device)
    task = robot.make_task(scene, "goal", 1, env.device)
    env.reset(0, initial_state=task.episode_starts(1)[:1])
    ctrl = make_controller(controller, env, task, model)
    ctrl.reset()
    ctrl()  # loads the modules
    wp.synchronize_device(env.device)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        ctrl()
        wp.synchronize_device(env.device)
        times.append(1e3 * (time.perf_counter() - t0))
    return float(np.mean(times)), float(np.std(times))


def run_experiment(
    robot, scene, models: Path, out: Path, seeds: int = 1, device=None, rows=ROWS, obstacle: bool = True, log=print
) -> dict:
    """Every (row, condition) cell, then the obstacle case for the first row; writes out/experiment.json,
    experiment.md, <row>-<condition>.json and the pictures. ``models`` holds phase1/ and phase2/."""
    from ...core.fileio import write_json
    from ...evaluate import evaluate

    out.mkdir(parents=True, exist_ok=True)
    results: dict = {name: {} for name, _, _ in rows}
    extras: dict = {}
    rollouts: dict = {}
    for condition in CONDITIONS:
        for name, controller, ckpt in rows:
            t0 = time.perf_counter()
            model = str(models / ckpt) if ckpt else None
            r, rollout = evaluate(
                scene, "goal", condition, controller, seeds=seeds, device=device, record=True, model=model
            )
            results[name][condition] = cell(r)
            rollouts[(name, condition)] = rollout
            write_json(out / f"{slug(name)}-{condition}.json", r)
            c = results[name][condition]
            log(
                f"{name:27s} {condition:13s} min distance {c['mean_cm']:.3f} ± {c['std_cm']:.3f} cm"
                f"{failed_text(c)} ({time.perf_counter() - t0:.1f} s)"
            )
    for name, controller, ckpt in rows:
        model = str(models / ckpt) if ckpt else None
        mean, std = planning_time_ms(scene, controller, model, device)
        extras[name] = {
            "compute_ms": mean,
            "compute_std_ms": std,
            "samples": training_samples(Path(model)) if model else None,
        }
    obstacle_case = None
    if obstacle:
        name, controller, ckpt = rows[0]
        r, rollout = evaluate(
            scene, "obstacle", "training", controller, seeds=seeds, device=device, record=True, model=str(models / ckpt)
        )
        write_json(out / f"{slug(name)}-obstacle-training.json", r)
        clearance = np.array(r["obstacle_clearance_episode_m"])
        obstacle_case = {
            **cell(r),
            "hits": int(np.sum(clearance < 0)),
            "min_clearance_cm": float(100 * np.nanmin(clearance)),
        }
        log(
            f"{name} obstacle (training): min distance {obstacle_case['mean_cm']:.3f} cm, hits "
            f"{obstacle_case['hits']} of {r['episodes']}, closest {obstacle_case['min_clearance_cm']:.2f} cm"
        )
        obstacle_picture(out / "trajectories-obstacle.png", scene, rollout, name)
    (out / "experiment.md").write_text(markdown(results, extras, obstacle_case) + "\n")
    write_json(
        out / "experiment.json",
        {
            "models": str(models),
            "seeds": seeds,
            "trials_per_cell": scene.task.starts_per_seed * seeds,
            "mppi": {"num_samples": scene.mppi.num_samples, "horizon": scene.mppi.horizon},
            "device": str(device),
            "units": "cm",
            "results": results,
            "compute_and_samples": extras,
            "obstacle": obstacle_case,
            "paper": PAPER,
        },
    )
    picture(out / "trajectories.png", scene, rollouts, [name for name, _, _ in rows])
    return {"results": results, "extras": extras, "obstacle": obstacle_case}


def cell(r: dict) -> dict:
    metric = "min_goal_distance"
    return {
        "mean_cm": 100 * r[f"{metric}_mean_m"],
        "std_cm": 100 * r[f"{metric}_std_m"],
        "episode_cm": [100 * v for v in r[f"{metric}_episode_m"]],
        "final_cm": 100 * r["final_goal_distance_mean_m"],
        "failed": r["failed_episodes"],
        "trials": r["episodes"],
        "wall_time_s": r["wall_time_s"],
    }


def slug(name: str) -> str:
    return name.lower().replace(" ", "-").replace("(", "").replace(")", "").replace(",", "")


def failed_text(c: dict) -> str:
    return f", {c['failed']} failed" if c["failed"] else ""


def markdown(results: dict, extras: dict, obstacle_case: dict | None) -> str:
    head = "| method | " + " | ".join(c.replace("_", " ") for c in CONDITIONS) + " | compute (ms) | samples |"
    lines = [head, "| --- |" + " --- |" * (len(CONDITIONS) + 2)]
    for name, cells in results.items():
        row = [
            f"{cells[c]['mean_cm']:.3f} ± {cells[c]['std_cm']:.3f}{failed_text(cells[c])}" if c in cells else "-"
            for c in CONDITIONS
        ]
        x = extras.get(name, {})
        compute = f"{x['compute_ms']:.2f} ± {x['compute_std_ms']:.2f}" if x else "-"
        samples = f"{x['samples'] / 1000:.0f}K" if x.get("samples") else "-"
        lines.append(f"| {name} | " + " | ".join(row) + f" | {compute} | {samples} |")
        if name in PAPER:
            p = PAPER[name]
            lines.append(
                f"| {name}, paper | " + " | ".join(p["conditions"]) + f" | {p['compute_ms']} | {p['samples']} |"
            )
    if "RMA" not in results:  # the paper's RMA row stands alone
        p = PAPER["RMA"]
        lines.append("| RMA, paper | " + " | ".join(p["conditions"]) + f" | {p['compute_ms']} | {p['samples']} |")
    if obstacle_case:
        lines.append("")
        lines.append(
            f"Obstacle (training condition, the same model, the barrier at test time): min distance "
            f"{obstacle_case['mean_cm']:.3f} ± {obstacle_case['std_cm']:.3f} cm, obstacle hit in "
            f"{obstacle_case['hits']} of {obstacle_case['trials']} trials (closest footprint "
            f"{obstacle_case['min_clearance_cm']:.2f} cm)."
        )
    return "\n".join(lines)


def picture(path: Path, scene, rollouts: dict, names: list[str], trials: int = 4) -> None:
    """The box (outline every third push) of the first trials of every row, one panel per condition."""
    from ...render import pyplot, save_png
    from .render import draw_boxes, draw_table

    fig, axes = pyplot().subplots(1, len(CONDITIONS), figsize=(4.2 * len(CONDITIONS), 4.4))
    for ax, condition in zip(axes, CONDITIONS):
        draw_table(ax, scene, obstacle=False)
        for name in names:
            ro = rollouts.get((name, condition))
            if ro is None:
                continue
            for e in range(min(trials, ro.states.shape[1])):
                draw_boxes(ax, scene, ro.states[:, e], COLORS.get(name))
            ax.plot([], [], color=COLORS.get(name), label=name)
        ax.set(title=condition.replace("_", " "), aspect="equal", xlabel="x (m)", ylabel="y (m)")
        ax.legend(loc="lower right", fontsize=7)
    fig.suptitle(f"pushing: {', '.join(names)}, {trials} trials each (outline every third push)")
    fig.tight_layout()
    save_png(fig, path)


def obstacle_picture(path: Path, scene, rollout, name: str, trials: int = 8) -> None:
    from ...render import pyplot, save_png
    from .render import draw_boxes, draw_table

    fig, ax = pyplot().subplots(figsize=(5.5, 6))
    draw_table(ax, scene, obstacle=True)
    for e in range(min(trials, rollout.states.shape[1])):
        draw_boxes(ax, scene, rollout.states[:, e], COLORS.get(name), every=2)
    ax.set(
        title=f"{name}: around the obstacle (training condition), {trials} trials",
        aspect="equal",
        xlabel="x (m)",
        ylabel="y (m)",
    )
    fig.tight_layout()
    save_png(fig, path)


def summary_lines(results: dict) -> list[str]:
    """Ours against the Fixed NODE per condition, against the paper's claim (better in Training,
    Moderate, Time varying and Disturbance)."""
    ours, fixed = results.get("Ours", {}), results.get("Fixed NODE", {})
    claim = ("training", "moderate", "time_varying", "disturbance")
    better = [c for c in CONDITIONS if c in ours and c in fixed and ours[c]["mean_cm"] < fixed[c]["mean_cm"]]
    lines = [
        f"Ours better than Fixed NODE in {len(better)} of {len(CONDITIONS)} conditions ({', '.join(better) or 'none'});"
        f" the paper claims {', '.join(claim)}"
    ]
    missing = [c for c in claim if c not in better]
    if missing:
        lines.append("not better where the paper is: " + ", ".join(missing))
    return lines
