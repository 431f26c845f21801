#!/usr/bin/env python3
"""The paper's online fine-tuning result: path (circle) tracking under a constant wind beyond the
training range (alpha 3.5 N; the paper: above 3 N, 0.165 m offline -> 0.065 m after online learning).
Round 0 measures the offline model; each later round flies the episodes with online learning
(epsilon-random actions, the replay buffer, State Net updates: `wpcanode eval --online`), saves the
fine-tuned model with its buffer, and measures that model without exploration. RMSE against the
online flight time (world-seconds flown with learning on), JSON after every round and a PNG.

    python tools/online_experiment.py --model scenes/quadrotor/models/phase1 --out runs/online --device cpu \\
        --set mppi.num_samples=128 --rounds 8
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import warp as wp

from wpcanode.core.fileio import write_json
from wpcanode.evaluate import evaluate
from wpcanode.learning.online import OnlineConfig
from wpcanode.render import pyplot, save_png
from wpcanode.robots.quadrotor.scene import load_scene

PAPER = {"offline_m": 0.1649, "online_m": 0.0646}  # 8 h offline training, then 2 h online


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--model", required=True, help="the offline checkpoint (Phase 1 or 2)")
    p.add_argument("--out", required=True, help="new output directory (round-N checkpoints, online.json, online.png)")
    p.add_argument("--wind", default="alpha:3.5")
    p.add_argument("--task", default="circle")
    p.add_argument("--rounds", type=int, default=8, help="learning rounds after the offline one")
    p.add_argument("--seeds", type=int, default=1, help="seeds of each measuring evaluation")
    p.add_argument("--learn-seeds", type=int, default=4, help="seeds of each learning round (more flight per round)")
    p.add_argument("--epsilon", type=float, default=0.1)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--every", type=int, default=10, help="control steps between updates")
    p.add_argument("--device", default="cpu")
    p.add_argument("--set", action="append", default=[], help="scene override, e.g. mppi.num_samples=128")
    args = p.parse_args()
    wp.config.log_level = wp.LOG_WARNING
    scene = load_scene(overrides=args.set)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=False)
    rows, model = [], args.model

    def measure(model: str, online_s: float, learn_s: float) -> None:
        r, _ = evaluate(scene, args.task, args.wind, "mppi", seeds=args.seeds, device=args.device, model=model)
        rows.append(
            {
                "round": len(rows),
                "model": model,
                "online_flight_s": online_s,
                "learning_wall_s": learn_s,
                **{k: r[k] for k in ("rmse_mean_m", "rmse_std_m", "failed_episodes", "episodes")},
            }
        )
        print(
            f"round {len(rows) - 1}: online flight {online_s:7.0f} s, RMSE {r['rmse_mean_m']:.4f} ± "
            f"{r['rmse_std_m']:.4f} m, {r['failed_episodes']}/{r['episodes']} failed",
            flush=True,
        )
        write_json(
            out / "online.json",
            {"base_model": args.model, "wind": args.wind, "task": args.task, "settings": vars(args),
             "mppi": {"num_samples": scene.mppi.num_samples, "horizon": scene.mppi.horizon}, "paper": PAPER,
             "rounds": rows},
        )  # fmt: skip

    measure(model, 0.0, 0.0)
    online_s = learn_total = 0.0
    for k in range(1, args.rounds + 1):
        saved = out / f"round-{k}"
        cfg = OnlineConfig(epsilon=args.epsilon, lr=args.lr, every=args.every, save=str(saved))
        t0 = time.perf_counter()
        r, _ = evaluate(
            scene, args.task, args.wind, "mppi", seeds=args.learn_seeds, device=args.device, model=model, online=cfg
        )
        learn_total += time.perf_counter() - t0
        online_s = r["online"]["online_flight_s"]
        model = str(saved)
        measure(model, online_s, learn_total)
    plot(out / "online.png", rows, args)
    print(f"wrote {out}/online.json and online.png")


def plot(path: Path, rows: list[dict], args) -> None:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    t = [r["online_flight_s"] / 60 for r in rows]
    ax.errorbar(t, [r["rmse_mean_m"] for r in rows], yerr=[r["rmse_std_m"] for r in rows], marker="o", capsize=3,
                label="Ours, fine-tuned online")  # fmt: skip
    ax.axhline(PAPER["offline_m"], color="0.5", linestyle=":", label="paper: offline (0.165 m)")
    ax.axhline(PAPER["online_m"], color="0.2", linestyle="--", label="paper: after 2 h online (0.065 m)")
    ax.set(xlabel="online flight (world-minutes with learning on)", ylabel="RMSE over the final 1 s (m)",
           title=f"Online fine-tuning: {args.task}, wind {args.wind}")  # fmt: skip
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_png(fig, path)


if __name__ == "__main__":
    main()
