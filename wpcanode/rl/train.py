"""``wpcanode train-policy``: a model-free baseline trained with rsl-rl's PPO (OnPolicyRunner) on a
robot's Warp worlds (wpcanode.rl.vec_env), exported as safetensors + JSON (wpcanode.rl.policy) with
its training curve (``curve.jsonl``, ``curve.png``: mean return and episode length per iteration)
and the environment steps it saw. The output directory appears only when complete."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.config import ConfigError
from ..core.fileio import staged_directory, write_json
from ..learning.training import jsonl_logger
from .policy import export_policy

__all__ = ["PPOSettings", "ppo_config", "train_policy"]


@dataclass(frozen=True)
class PPOSettings:
    """PPO's settings a user chooses: steps per world and iteration, the actor's and critic's hidden widths,
    ``mini_batches`` x ``learning_epochs`` gradient steps per iteration, the Gaussian's initial standard
    deviation ``init_std`` in the policy's [-1, 1] action units."""

    num_steps_per_env: int = 24
    hidden: tuple[int, ...] = (128, 128)
    mini_batches: int = 4
    learning_epochs: int = 5
    init_std: float = 0.5


def ppo_config(settings: PPOSettings, seed: int, actor: dict | None = None) -> dict:
    """rsl-rl 5.x's runner configuration: PPO with its usual settings and ``settings``, an MLP actor with a
    Gaussian and observation normalisation on the policy group, a critic also on the privileged group.
    ``actor``: a method's actor model (``class_name`` and ``groups``, e.g. RMA's over both groups)."""
    hidden, init_std = list(settings.hidden), settings.init_std
    mlp = {"class_name": "MLPModel", "hidden_dims": hidden, "activation": "elu", "obs_normalization": True}
    actor = dict(actor or {})
    groups = actor.pop("groups", ["policy"])
    return {
        "seed": seed,
        "num_steps_per_env": settings.num_steps_per_env,
        "save_interval": 10**9,
        "obs_groups": {"actor": groups, "critic": ["policy", "privileged"]},
        "algorithm": {
            "class_name": "PPO",
            "learning_rate": 1e-3,
            "num_learning_epochs": settings.learning_epochs,
            "num_mini_batches": settings.mini_batches,
            "clip_param": 0.2,
            "gamma": 0.99,
            "lam": 0.95,
            "entropy_coef": 0.005,
            "desired_kl": 0.01,
            "schedule": "adaptive",
            "max_grad_norm": 1.0,
        },  # fmt: skip
        "actor": {**mlp, **actor, "distribution_cfg": {"class_name": "GaussianDistribution", "init_std": init_std}},
        "critic": mlp,
        "multi_gpu": None,
    }


def train_policy(
    method: str,
    out: str,
    robot,
    scene,
    context: str | None = None,
    worlds: int = 1024,
    env_steps: int = 1_000_000,
    device: str = "cpu",
    seed: int = 0,
    adaptation_iterations: int = 30,
    settings: PPOSettings = PPOSettings(),
    echo=print,
) -> dict:
    """Train ``method`` on ``robot``'s worlds of ``scene`` for at least ``env_steps`` environment
    steps (all worlds together) in ``context`` (default: the robot's training context) with PPO's
    ``settings``; a method with a history (RMA) then trains its adaptation module for
    ``adaptation_iterations``."""
    num_steps_per_env, mini_batches = settings.num_steps_per_env, settings.mini_batches
    learning_epochs, init_std = settings.learning_epochs, settings.init_std
    import torch
    from rsl_rl.runners import OnPolicyRunner

    from .vec_env import PolicyEnv

    methods = robot.control.policy_methods()
    if method not in methods:
        raise ConfigError(
            f"--method {method!r}: the {robot.name} robot's model-free methods are {', '.join(methods) or 'none'}; "
            "expected one of them"
        )
    if not 0.0 < init_std <= 1.0:
        raise ConfigError(f"--init-std {init_std}: expected a standard deviation in (0, 1] ([-1, 1] action units)")
    if worlds < 1 or env_steps < worlds * num_steps_per_env:
        raise ConfigError(
            f"--worlds {worlds} --env-steps {env_steps}: expected at least one iteration "
            f"({worlds} x {num_steps_per_env} steps)"
        )
    if mini_batches < 1 or learning_epochs < 1 or mini_batches > worlds * num_steps_per_env:
        raise ConfigError(
            f"--mini-batches {mini_batches} --learning-epochs {learning_epochs}: expected integers >= 1, "
            f"at most {worlds * num_steps_per_env} mini-batches (the samples of one iteration)"
        )
    context = context or robot.data.train_context
    torch.manual_seed(seed)
    with staged_directory(out) as stage:
        env = robot.make_env(scene, worlds, context=context, device=device)
        m = methods[method](scene, env, seed)
        low, high = robot.action_bounds(scene)
        venv = PolicyEnv(env, m, low, high, seed=seed)
        actor = getattr(m, "actor", None)
        ppo = ppo_config(settings, seed, actor)
        runner = OnPolicyRunner(venv, ppo, log_dir=None, device=str(venv.device))
        iterations = -(-env_steps // (worlds * num_steps_per_env))
        curve, t0 = [], time.perf_counter()
        # curve.jsonl, and the same rows as TensorBoard scalars <method>/<field> over env steps where it is installed
        log = jsonl_logger(stage / "curve.jsonl", tensorboard=stage / "tensorboard", tag=lambda row: method,
                           step="env_steps")  # fmt: skip
        try:
            for it in range(iterations):
                runner.learn(1)
                done, venv.finished = venv.finished, []
                row = {"iteration": it, "env_steps": venv.steps_taken, "wall_s": time.perf_counter() - t0,
                       "mean_return": float(np.mean([r for r, _ in done])) if done else None,
                       "mean_length": float(np.mean([n for _, n in done])) if done else None}  # fmt: skip
                curve.append(row)
                log(row)
                if it % max(1, iterations // 20) == 0 or it == iterations - 1:
                    echo(f"{method} iteration {it + 1}/{iterations}: {venv.steps_taken} env steps, mean return "
                         f"{row['mean_return']}, mean length {row['mean_length']} ({row['wall_s']:.0f} s)")  # fmt: skip
        finally:
            log.close()
        ppo_steps, extra, rma = venv.steps_taken, None, None
        if hasattr(m, "history"):  # RMA phase 2: the adaptation module on the policy's own rollouts
            from .controller import adaptation_cfg
            from .rma import train_adaptation

            cfg = adaptation_cfg(m)
            phi, h_mean, h_std, adapt_curve = train_adaptation(venv, runner.alg.actor, adaptation_iterations, cfg,
                                                               echo=echo)  # fmt: skip
            extra = {f"adaptation.{k}": v for k, v in phi.state_dict().items()}
            extra |= {f"encoder.{k}": v for k, v in runner.alg.actor.encoder.state_dict().items()}
            extra |= {"history_mean": h_mean, "history_std": h_std}
            rma = {"adaptation": cfg, "channels_in": int(h_mean.numel()),
                   "n_policy_obs": runner.alg.actor.obs_dim, "adaptation_env_steps": venv.steps_taken - ppo_steps,
                   "adaptation_curve": adapt_curve}  # fmt: skip
        meta = {"method": method, "robot": robot.name, "context": context,
                "action_low": np.asarray(low).tolist(), "action_high": np.asarray(high).tolist(),
                "env_steps": venv.steps_taken, "ppo_env_steps": ppo_steps, "worlds": worlds, "iterations": iterations,
                "episode_steps": int(env.max_steps), "dt_s": env.dt, "train_wall_time_s": time.perf_counter() - t0,
                "device": device, "ppo": ppo, **({"rma": rma} if rma else {})}  # fmt: skip
        export_policy(runner.alg.actor, stage, meta, extra)
        plot_curve(stage / "curve.png", curve, method, rma["adaptation_curve"] if rma else None)
        write_json(stage / "summary.json", {k: v for k, v in meta.items() if k != "ppo"} | {"curve_last": curve[-1]})
    return meta


def plot_curve(path: Path, curve: list[dict], method: str, adaptation: list[dict] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in curve if r["mean_return"] is not None]
    fig, ax = plt.subplots(1, 3 if adaptation else 2, figsize=(15 if adaptation else 10, 3.6))
    ax[0].plot([r["env_steps"] for r in rows], [r["mean_return"] for r in rows])
    ax[0].set(xlabel="environment steps", ylabel="mean episode return", title=f"{method}: PPO (rsl-rl)")
    ax[1].plot([r["env_steps"] for r in rows], [r["mean_length"] for r in rows])
    ax[1].set(xlabel="environment steps", ylabel="mean episode length (steps)")
    if adaptation:
        ax[2].semilogy([r["env_steps"] for r in adaptation], [r["adaptation_mse"] for r in adaptation])
        ax[2].set(xlabel="environment steps", ylabel="MSE(phi(history), mu(e))", title="adaptation module")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
