"""The paper's rolling-robot experiment (its mobile-robot table): goal reaching, circle and triangle
tracking on the two friction layouts, for Ours (Phase 2: z~ from the robot's own history) and the
Fixed NODE (a Phase 1 model with z = g(e_0), the friction at the start, held), every episode of a
cell in parallel; the table in the paper's units (cm) beside the paper's values, JSON, markdown and
one picture per layout of the trajectories over its floor (as the paper's figure). ``wpcanode demo
--robot sphero`` runs it on the shipped models; ``wpcanode experiment --robot sphero`` on any."""

from __future__ import annotations

import time
from pathlib import Path

LAYOUTS = ("layout1", "layout2")
TASKS = ("goal", "circle", "triangle")
ROWS = (("Ours", "mppi", "phase2"), ("Fixed NODE", "mppi-fixed", "phase1"))
# Reference rows beside the paper's two: the same model with the privileged friction under the robot
# (what Phase 2 infers), and MPPI through the true dynamics with that friction held
# (wpcanode experiment --robot sphero --all).
EXTRA_ROWS = (("Ours (Phase 1, privileged)", "mppi", "phase1"), ("Oracle MPPI", "mppi-oracle", None))
# The paper's table (tab:real_world_navigation), cm: (layout 1, layout 2) per task.
PAPER = {
    "Fixed NODE": {
        "goal": ("2.127 ± 1.233", "2.725 ± 1.176"),
        "circle": ("4.567 ± 2.106", "2.858 ± 0.744"),
        "triangle": ("5.404 ± 0.193", "5.124 ± 0.318"),
    },
    "Ours": {
        "goal": ("0.766 ± 0.303", "0.372 ± 0.082"),
        "circle": ("2.077 ± 0.340", "2.417 ± 0.124"),
        "triangle": ("3.315 ± 0.027", "2.681 ± 0.113"),
    },
}


def run_experiment(robot, scene, models: Path, out: Path, seeds: int = 1, device=None, rows=ROWS, log=print) -> dict:
    """Every (row, layout, task) cell; writes out/experiment.json, experiment.md, per-cell JSON and
    out/trajectories-<layout>.png. ``models`` holds the rows' checkpoint directories (phase1/, phase2/)."""
    from ...core.fileio import write_json
    from ...evaluate import evaluate

    out.mkdir(parents=True, exist_ok=True)
    results: dict = {name: {} for name, _, _ in rows}
    rollouts: dict = {}
    for layout in LAYOUTS:
        for task in TASKS:
            for name, controller, ckpt in rows:
                t0 = time.perf_counter()
                model = str(models / ckpt) if ckpt else None
                r, rollout = evaluate(
                    scene, task, layout, controller, seeds=seeds, device=device, record=True, model=model
                )
                metric = r["metric"]
                cell = {
                    "metric": metric,
                    "mean_cm": 100 * r[f"{metric}_mean_m"],
                    "std_cm": 100 * r[f"{metric}_std_m"],
                    "episode_cm": [100 * v for v in r[f"{metric}_episode_m"]],
                    "failed": r["failed_episodes"],
                    "episodes": r["episodes"],
                    "wall_time_s": r["wall_time_s"],
                }
                results[name][f"{layout}/{task}"] = cell
                rollouts[(name, layout, task)] = rollout
                write_json(out / f"{name.lower().replace(' ', '-')}-{task}-{layout}.json", r)
                failed = f", {cell['failed']} failed" if cell["failed"] else ""
                log(
                    f"{name:11s} {layout:8s} {task:9s} {metric} {cell['mean_cm']:.3f} ± {cell['std_cm']:.3f} "
                    f"cm{failed} "
                    f"({time.perf_counter() - t0:.1f} s)"
                )
    table = markdown(results)
    (out / "experiment.md").write_text(table + "\n")
    write_json(
        out / "experiment.json",
        {
            "models": str(models),
            "seeds": seeds,
            "episodes_per_cell": 16 * seeds,
            "mppi": {"num_samples": scene.mppi.num_samples, "horizon": scene.mppi.horizon},
            "units": "cm",
            "results": results,
            "paper": PAPER,
        },
    )
    for layout in LAYOUTS:
        picture(out / f"trajectories-{layout}.png", robot, scene, layout, rollouts, [name for name, _, _ in rows])
    return results


def markdown(results: dict) -> str:
    head = "| method | " + " | ".join(f"{t}, layout {i}" for t in TASKS for i in (1, 2)) + " |"
    lines = [head, "| --- |" + " --- |" * 6]
    for name, cells in results.items():
        row = []
        for task in TASKS:
            for layout in LAYOUTS:
                c = cells.get(f"{layout}/{task}")
                row.append(
                    "-"
                    if c is None
                    else f"{c['mean_cm']:.3f} ± {c['std_cm']:.3f}" + (f" ({c['failed']} failed)" if c["failed"] else "")
                )
        lines.append(f"| {name} | " + " | ".join(row) + " |")
        if name in PAPER:
            lines.append(f"| {name}, paper | " + " | ".join(PAPER[name][t][i] for t in TASKS for i in range(2)) + " |")
    return "\n".join(lines)


def picture(path: Path, robot, scene, layout: str, rollouts: dict, names: list[str], episodes: int = 4) -> None:
    """Trajectories of the first episodes of every row over the layout's floor, one panel per task."""
    from ...render import pyplot, save_png

    plt = pyplot()

    colors = {
        "Ours": "tab:blue",
        "Fixed NODE": "tab:orange",
        "Ours (Phase 1, privileged)": "tab:green",
        "Oracle MPPI": "tab:gray",
    }
    fig, axes = plt.subplots(1, len(TASKS), figsize=(6 * len(TASKS), 3.6))
    for ax, task in zip(axes, TASKS):
        robot.view.draw_scene(ax, scene, layout)
        for name in names:
            ro = rollouts.get((name, layout, task))
            if ro is None:
                continue
            for e in range(min(episodes, ro.states.shape[1])):
                ax.plot(
                    ro.states[:, e, 0],
                    ro.states[:, e, 1],
                    color=colors.get(name, None),
                    lw=1.0,
                    alpha=0.85,
                    label=name if e == 0 else None,
                )
                ax.plot(ro.states[0, e, 0], ro.states[0, e, 1], "k.", ms=4)
        ro = rollouts.get((names[0], layout, task))
        if ro is not None:
            ref = ro.reference[:, 0]
            ax.plot(ref[:, 0], ref[:, 1], "r--", lw=1.2, label="reference" if task != "goal" else None)
            if task == "goal":
                ax.plot(ref[0, 0], ref[0, 1], "r*", ms=12, label="goal")
        ax.set(title=f"{task}, {layout}", aspect="equal", xlabel="x (m)", ylabel="y (m)")
        ax.legend(loc="upper right", fontsize=7)
    fig.suptitle(f"rolling robot on {layout} (pale: paper patches): {', '.join(names)}, {episodes} episodes each")
    fig.tight_layout()

    save_png(fig, path)


def summary_lines(results: dict) -> list[str]:
    """'Ours better than Fixed NODE in n of 6 cells' and the cells where it is not."""
    ours, fixed = results.get("Ours", {}), results.get("Fixed NODE", {})
    better = [k for k in ours if k in fixed and ours[k]["mean_cm"] < fixed[k]["mean_cm"]]
    worse = [k for k in ours if k in fixed and k not in better]
    lines = [
        f"Ours better than Fixed NODE in {len(better)} of {len([k for k in ours if k in fixed])} cells (the paper: "
        "all six)"
    ]
    if worse:
        lines.append("not better in: " + ", ".join(worse))
    return lines
