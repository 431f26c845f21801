"""The paper's quadrotor experiment (its MPC table): goal reaching and path (circle) tracking in wind (i)
(sinusoid) and wind (ii) (fan) for Ours (Phase 1), Ours (Phase 2), the Fixed NODE, MLP (Phase 1 / 2),
CaDM, the meta-learning model, DATT and RMA, with the oracle MPPI and the PID reference beside them;
every episode of a cell (8 vertex starts x seeds) in parallel. The table in the paper's format (RMSE over
the final window, mean +- std over episodes, m; failed episodes counted as the paper does: final RMSE
above 0.2 m, or out of the arena; the means include them), JSON and markdown, both rewritten after every
row (a run cut off keeps its finished rows; ``resume`` runs the missing ones).

``wpcanode experiment --robot quadrotor`` runs it. Checkpoints come from a models directory: the scene's
shipped models (phase1/, phase2/, mlp-phase1/, ...), or a run directory of tools/prediction_table.py
(node-phase1/, node-phase2/, mlp-phase1/, mlp-phase2/) with cadm/, meta/ (tools/quadrotor_recipe.py
--baselines), datt/ and rma/ (``wpcanode train-policy --method datt|rma``)."""

from __future__ import annotations

import json
import time
from pathlib import Path

# (name, controller, checkpoint directory names under the models directory, the first present wins)
ROWS = (
    ("Ours (Phase 1)", "mppi", ("phase1", "node-phase1")),
    ("Ours (Phase 2)", "mppi", ("phase2", "node-phase2")),
    ("Fixed NODE", "mppi-fixed", ("phase1", "node-phase1")),
    ("MLP (Phase 1)", "mppi", ("mlp-phase1",)),
    ("MLP (Phase 2)", "mppi", ("mlp-phase2",)),
    ("CaDM", "cadm", ("cadm",)),
    ("Meta-learning", "meta", ("meta",)),
    ("DATT", "datt", ("datt",)),
    ("RMA", "rma", ("rma",)),
)
# References beside the paper's rows: MPPI through the true dynamics, and the cascaded PID with the
# reference's feed-forward.
EXTRA_ROWS = (("Oracle MPPI", "mppi-oracle", None), ("PID", "pid", None))
CONDITIONS = (("sinusoid", "goal"), ("sinusoid", "circle"), ("fan", "goal"), ("fan", "circle"))
# The paper's Table (tab:drone_env_all), same order of conditions.
PAPER = {
    "Ours (Phase 1)": ["0.010±0.004", "0.036±0.020", "0.012±0.007", "0.034±0.012"],
    "Ours (Phase 2)": ["0.031±0.016", "0.049±0.026", "0.022±0.014", "0.030±0.018"],
    "Fixed NODE": ["0.066±0.011", "0.055±0.019", "0.065±0.008", "0.049±0.013"],
    "MLP (Phase 1)": ["> 0.2"] * 4,
    "MLP (Phase 2)": ["> 0.2"] * 4,
    "CaDM": ["> 0.2"] * 4,
    "Meta-learning": ["0.092±0.023", "0.143±0.074", "0.099±0.021", "0.119±0.066"],
    "DATT": ["0.083±0.016", "0.070±0.013", "0.051±0.008", "0.048±0.009"],
    "RMA": ["0.107±0.012", "0.099±0.014", "0.065±0.015", "0.062±0.012"],
}


def training_samples(path: Path) -> str:
    """What a checkpoint learned from: a policy's environment steps (RMA's PPO and adaptation steps),
    a model's training / validation trajectories and, where its summary records them, transitions."""
    if (path / "policy.json").exists():
        meta = json.loads((path / "policy.json").read_text())
        if "rma" in meta:
            return f"{meta['ppo_env_steps'] / 1e6:.2f} M + {meta['rma']['adaptation_env_steps'] / 1e6:.2f} M env steps"
        return f"{meta['env_steps'] / 1e6:.2f} M env steps"
    s = json.loads((path / "model.json").read_text())["summary"]
    text = f"{s['train_trajectories']} / {s['val_trajectories']} trajectories"
    return text + (f", {s['data_transitions'] / 1e3:.1f} k transitions" if "data_transitions" in s else "")


def run_experiment(
    robot,
    scene,
    models: Path,
    out: Path,
    seeds: int = 1,
    device=None,
    rows=ROWS + EXTRA_ROWS,
    log=print,
    pre_roll: int = 0,
    resume: bool = False,
    overrides: tuple[str, ...] = (),
) -> dict:
    """Every (row, condition) cell; ``rows`` are (name, controller, checkpoint path or None) with the
    paths resolved (wpcanode.experiment.select_rows). Writes out/experiment.json and experiment.md after
    every row; resume keeps the rows of an experiment.json of the same protocol and runs the others."""
    from ...core.config import ConfigError
    from ...core.fileio import write_json
    from ...evaluate import evaluate, protocol

    record = {"models": str(models), **protocol(scene, seeds, pre_roll, str(device), list(overrides))}
    results: dict[str, dict] = {}
    samples: dict[str, str] = {}
    json_path = out / "experiment.json"
    if json_path.exists():  # never overwritten: kept and added to with resume
        if not resume:
            raise ConfigError(f"{json_path} exists: expected a new --out (or --resume)")
        old = json.loads(json_path.read_text())
        ran = {k: old.get(k) for k in record}
        if ran != record:
            raise ConfigError(f"--resume: {json_path} ran with {ran}; expected {record}")
        results, samples = old["results"], old.get("samples", {})
    out.mkdir(parents=True, exist_ok=True)
    for name, controller, model in rows:
        if name in results:
            continue
        if model is not None:
            samples[name] = training_samples(Path(model))
        results[name] = {}
        for wind, task in CONDITIONS:
            t0 = time.perf_counter()
            r, _ = evaluate(scene, task, wind, controller, seeds=seeds, device=device, model=model, pre_roll=pre_roll)
            results[name][f"{wind}/{task}"] = {
                k: r[k] for k in ("rmse_mean_m", "rmse_std_m", "failed_episodes", "failed_by", "episodes")
            }
            log(
                f"{name:16s} {wind:9s} {task:7s} {r['rmse_mean_m']:.4f} ± {r['rmse_std_m']:.4f} m, "
                f"{r['failed_episodes']}/{r['episodes']} failed ({time.perf_counter() - t0:.0f} s)"
            )
        (out / "experiment.md").write_text(markdown(results, samples) + "\n")
        write_json(json_path, {**record, "results": results, "samples": samples})
    return results


def markdown(results: dict, samples: dict) -> str:
    lines = [
        "| method | wind (i) goal | wind (i) path | wind (ii) goal | wind (ii) path "
        "| paper (same order) | trained on |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for name in [row[0] for row in ROWS + EXTRA_ROWS if row[0] in results]:
        conds, cells = results[name], []
        for wind, task in CONDITIONS:
            c = conds.get(f"{wind}/{task}")
            if c is None:
                cells.append("-")
                continue
            fail = f" ({c['failed_episodes']}/{c['episodes']} failed)" if c["failed_episodes"] else ""
            cells.append(f"{c['rmse_mean_m']:.3f} ± {c['rmse_std_m']:.3f}{fail}")
        paper = " / ".join(PAPER.get(name, ["-"]))
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {paper} | {samples.get(name, '-')} |")
    lines.append(
        "\nFailed: final-1-s RMSE above 0.2 m (the paper's line), out of the arena or non-finite; "
        "means and stds include the failed episodes. A seed varies the planners' sampling noise and the fan's "
        "turbulence; wind (i) and the starts are the same for every seed, so a controller without sampling (PID, DATT, "
        "RMA) repeats its 8 wind (i) episodes once per seed."
    )
    return "\n".join(lines)


def summary_lines(results: dict) -> list[str]:
    """Ours (Phase 2) against the paper's and the Fixed NODE's figures, cell by cell."""
    ours, fixed = results.get("Ours (Phase 2)", {}), results.get("Fixed NODE", {})
    keys = [f"{w}/{t}" for w, t in CONDITIONS if f"{w}/{t}" in ours]
    if not keys:
        return []
    paper = dict(zip([f"{w}/{t}" for w, t in CONDITIONS], PAPER["Ours (Phase 2)"]))
    at_paper = [k for k in keys if round(ours[k]["rmse_mean_m"], 3) <= float(paper[k].split("±")[0])]
    lines = [f"Ours (Phase 2) at or below the paper's figure in {len(at_paper)} of {len(keys)} cells (3 decimals)"]
    compared = [k for k in keys if k in fixed]
    if compared:
        better = [k for k in compared if ours[k]["rmse_mean_m"] < fixed[k]["rmse_mean_m"]]
        lines.append(
            f"Ours (Phase 2) below the Fixed NODE in {len(better)} of {len(compared)} cells (the paper: all four)"
        )
    return lines
