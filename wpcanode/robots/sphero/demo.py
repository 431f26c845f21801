"""``wpcanode demo --robot sphero``: the paper's rolling-robot experiment with the shipped models
(scenes/sphero/models) on 2 CPU cores: Ours (Phase 2) and the Fixed NODE on goal reaching, circle and
triangle tracking over both friction layouts, 16 episodes per cell; the table with the paper's values,
JSON, the trajectory pictures and an animation."""

from __future__ import annotations

from pathlib import Path


def run_demo(robot, args, out: Path) -> int:
    from ...evaluate import evaluate
    from ...render import write_animation
    from ...viewer import parse_view
    from .experiment import run_experiment, summary_lines

    scene = robot.load_scene(overrides=robot.cli.demo_overrides(args))
    models = Path(args.models) if args.models else robot.scenes_dir() / "models"
    print(
        f"wpcanode demo: the rolling robot's context-aware NODE ({models}) in MPPI (K = {args.samples}, H = "
        f"{scene.mppi.horizon}), "
        f"Ours (Phase 2, adaptive module) against the Fixed NODE (friction at the start), {16 * args.seeds} episodes "
        "per cell"
    )
    results = run_experiment(robot, scene, models, out, seeds=args.seeds, device=args.device)
    print((out / "experiment.md").read_text())
    print("\n".join(summary_lines(results)))
    view = parse_view(str(out / "ours-triangle-layout1.rrd") if args.view else None)
    _, rollout = evaluate(
        scene, "triangle", "layout1", "mppi", device=args.device, record=True, model=str(models / "phase2"), view=view
    )
    for suffix, seconds in ((".gif", None), (".mp4", 10.0)):  # the video: 10 s, the GIF real time
        write_animation(out / f"ours-triangle-layout1{suffix}", rollout, robot, scene, "layout1",
                        title="Ours (Phase 2), triangle, layout 1", seconds=seconds)  # fmt: skip
    print(
        f"wrote {args.out}/: experiment.json and .md, <method>-<task>-<layout>.json, trajectories-layout1.png and "
        "-layout2.png, "
        "ours-triangle-layout1.gif and .mp4" + (" and .rrd" if args.view else "")
    )
    return 0
