"""``wpcanode demo --robot push``: the paper's pushing experiment with the shipped models
(scenes/push/models) on 2 CPU cores, in a reduced setting (DEMO_TRIALS trials per cell instead of the
experiment's 16, MPPI with the demo's K): Ours (Phase 2) and the Fixed NODE in the five centre-of-mass
conditions and the obstacle case; the table with the paper's values, JSON per cell and the pictures.
What runs where: every push is mujoco-warp on the Warp device (--device), MPPI's rollouts of the
learned model are torch GEMMs on the CPU device and the fused Warp kernel on CUDA."""

from __future__ import annotations

import json
from pathlib import Path

DEMO_TRIALS = 4


def run_demo(robot, args, out: Path) -> int:
    from ...evaluate import evaluate
    from ...render import write_animation
    from ...viewer import parse_view
    from .experiment import run_experiment, summary_lines

    trials = DEMO_TRIALS * args.seeds
    scene = robot.load_scene(overrides=[*robot.cli.demo_overrides(args), f"task.starts_per_seed={DEMO_TRIALS}"])
    models = Path(args.models) if args.models else robot.scenes_dir() / "models"
    print(
        f"wpcanode demo: the pushing robot's context-aware NODE ({models}) in MPPI (K = {args.samples}, H = "
        f"{scene.mppi.horizon} pushes), Ours (Phase 2, adaptive module) against the Fixed NODE (weight assumed "
        f"centred), {trials} trials per condition (the experiment: 16, wpcanode experiment --robot push)"
    )
    run_experiment(robot, scene, models, out, seeds=args.seeds, device=args.device)
    results = json.loads((out / "experiment.json").read_text())["results"]
    print((out / "experiment.md").read_text())
    print("\n".join(summary_lines(results)))
    view = parse_view(str(out / "ours-moderate.rrd") if args.view else None)
    _, rollout = evaluate(scene, "goal", "moderate", "mppi", seeds=args.seeds, device=args.device, record=True,
                          model=str(models / "phase2"), view=view)  # fmt: skip
    write_animation(out / "ours-moderate.mp4", rollout, robot, scene, "moderate",
                    title="Ours (Phase 2), weight moderate", seconds=10.0)  # fmt: skip
    print(
        f"wrote {args.out}/: experiment.json and .md, <method>-<condition>.json, trajectories.png, "
        "trajectories-obstacle.png, ours-moderate.mp4" + (" and .rrd" if args.view else "")
    )
    return 0
