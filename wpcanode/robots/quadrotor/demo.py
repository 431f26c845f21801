"""``wpcanode demo`` for the quadrotor: the shipped context-aware NODE in MPPI, Phase 2 (z~ from the
flight's own history) and Phase 1 (z = g(e), privileged), on goal reaching and circle tracking in
winds (i) and (ii), beside the cascaded PID reference; RMSE table, JSON, PNG plots, a USD animation
and a GIF."""

from __future__ import annotations

from pathlib import Path


def run_demo(robot, args, out: Path) -> int:
    from ...core.fileio import write_json
    from ...evaluate import evaluate
    from ...render import plot_rollout, print_table, write_animation
    from ...viewer import parse_view

    scene = robot.load_scene(overrides=robot.cli.demo_overrides(args))
    models = Path(args.models) if args.models else robot.scenes_dir() / "models"
    results = []
    for label, controller, model in (
        ("phase2", "mppi", models / "phase2"),
        ("phase1", "mppi", models / "phase1"),
        ("pid", "pid", None),
    ):
        for task in ("goal", "circle"):
            for wind in ("sinusoid", "fan"):
                stem = f"{label}-{task}-{wind}"
                featured = stem == "phase2-circle-sinusoid"  # its USD, GIF, MP4 (and with --view its recording)
                result, rollout = evaluate(
                    scene,
                    task,
                    wind,
                    controller,
                    seeds=args.seeds,
                    device=args.device,
                    record=True,
                    model=str(model) if model else None,
                    view=parse_view(str(out / f"{stem}.rrd") if featured and args.view else None),
                )
                result["label"] = label
                results.append(result)
                write_json(out / f"{stem}.json", result)
                plot_rollout(out / f"{stem}.png", rollout, result, robot, scene)
                if featured:
                    robot.view.write_usd(out / f"{stem}.usda", rollout, scene, wind)
                    for suffix, seconds in ((".gif", None), (".mp4", 10.0)):  # the video: 10 s, the GIF real time
                        write_animation(out / f"{stem}{suffix}", rollout, robot, scene, wind,
                                        title=f"Phase 2, circle, wind {wind}", seconds=seconds)  # fmt: skip
    print(
        f"wpcanode demo: context-aware NODE ({models}) in MPPI (K = {args.samples}, H = {scene.mppi.horizon}), Phase "
        "2 (adaptive "
        f"module) and Phase 1 (privileged wind), against the cascaded PID; vehicle {scene.vehicle.name}, "
        f"{results[0]['episodes']} "
        f"episodes per condition ({scene.task.duration:g} s), device {results[0]['device']}"
    )
    print_table(results, [("RMSE final 1 s (m)", "rmse"), ("RMSE episode (m)", "rmse_whole")], robot.cli.context_flag)
    write_json(
        out / "summary.json",
        {
            "models": str(models),
            "num_samples": scene.mppi.num_samples,
            "horizon": scene.mppi.horizon,
            "results": results,
        },
    )
    print(
        f"wrote {args.out}/: summary.json, <phase2|phase1|pid>-<task>-<wind>.json and .png, "
        "phase2-circle-sinusoid.usda, .gif and .mp4" + (" and .rrd" if args.view else "")
    )
    return 0
