"""MPPI (Williams et al. 2017) with fused rollouts for E environments at once, for any robot.

    cost = robot.stage_cost(model.layout)                      # the robot's state cost (wpcanode.robot.StageCost)
    planner = MPPI(WarpStateNet(model, device), scene.mppi, cost, num_envs=E, u_low=..., u_high=..., u_ref=...)
    action = planner.command(x, z, reference)                  # wp.arrays on the device; no host sync

One command is a few launches (noise, rollouts with costs, weights, weighted update, apply and shift; the fused Warp
rollouts draw the noise themselves) on preallocated arrays, so it can be captured in a graph. ``mppi_step_torch`` is
the same step in plain torch, the correctness reference and the benchmark baseline.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import warp as wp

from ..core.config import (
    ConfigError,
    below_one,
    check,
    discount_factor,
    from_dict,
    non_negative,
    positive,
    unit_interval,
)
from ..core.seeds import seed_range
from ..kernels import costs as cost_kernels
from ..kernels import mppi as mppi_kernels
from ..kernels import node as node_kernels
from ..learning.models import ContextDynamics
from ..robot import StageCost

__all__ = [
    "MPPI",
    "KernelRollouts",
    "MPPIConfig",
    "TorchDynamics",
    "mppi_config",
    "mppi_step_torch",
    "rollout_costs_torch",
]

PLANNER_KINDS = ("learned", "oracle")  # sub-tables of a task override: for that kind of planner only
BLOCK_THREADS = 256  # CUDA: threads of the blocks that reduce over the K samples (weights, nominal update)


@dataclass(frozen=True)
class MPPIConfig:
    """The planner's settings: the scene's [mppi] table (``mppi_config`` builds it from one)."""

    num_samples: int = field(default=1024, metadata=check(positive, "K"))
    horizon: int = field(default=40, metadata=check(positive, "H"))
    lambda_: float = field(default=0.05, metadata=check(positive, "temperature"))
    # The temperature by a rule (kernels/mppi.py sample_weights): lambda set per environment and call so
    # that the weights' effective sample size (sum w)^2 / sum w^2 is ess_scale x K^ess_exponent (within
    # [1, K]), whatever the horizon and the cost's scale (docs/mppi.md). ess_scale 0: the fixed lambda_.
    ess_scale: float = field(default=0.0, metadata=check(non_negative, "ESS = ess_scale x K^ess_exponent; 0: off"))
    ess_exponent: float = field(default=0.5, metadata=check(unit_interval, "in [0, 1]: 0 a fixed ESS, 1 a share of K"))
    noise_sigma: tuple[float, ...] = field(default=(), metadata=check(positive, "per action component, its units"))
    # Correlated noise along the horizon: a robot whose low-level loop is slower than a control step
    # barely feels white per-step perturbations, so their weighted mean is mostly noise (docs/mppi.md).
    noise_correlation: float = field(default=0.8, metadata=check(below_one, "AR(1) coefficient along the horizon, < 1"))
    cost: dict[str, float] = field(default_factory=dict)  # the robot's state-cost weights (StageCost.terms)
    w_action: float = field(default=0.0, metadata=check(non_negative))
    w_action_rate: float = field(default=0.0, metadata=check(non_negative))
    obstacle_lambda: float = field(default=0.0, metadata=check(non_negative))
    obstacle_kappa: float = field(default=10.0, metadata=check(non_negative))
    terminal_scale: float = field(default=0.0, metadata=check(non_negative))
    # Step h's cost weighted by discount^h: the near steps, which the first action decides, weigh more
    # than the far ones, whose cost the later steps' noise mostly sets (1: every step alike); only for a
    # horizon of at least discount_horizon steps (a short one has no noisy tail to damp; docs/mppi.md).
    discount: float = field(default=1.0, metadata=check(discount_factor, "the cost of step h times discount^h"))
    discount_horizon: int = field(default=0, metadata=check(non_negative, "the discount applies from this horizon on"))
    # Integral action (offset-free tracking, docs/mppi.md): each call adds integral_gain x the tracked
    # error (the robot's StageCost.tracked_state against the reference's first step) to a per-environment
    # offset while the error's norm is below integral_radius, each column within +-integral_limit, and
    # plans against the reference shifted by that offset. 0: off.
    integral_gain: float = field(default=0.0, metadata=check(non_negative, "share of the error per control step"))
    integral_radius: float = field(default=0.15, metadata=check(positive, "m"))
    integral_limit: float = field(default=0.2, metadata=check(positive, "m"))
    seed: int = field(default=0, metadata=check(seed_range, "the noise streams' seed"))
    # The lead of Phase 2's z~ (warp_dynamics.LatentLead; not the end-to-end baselines' encoders): the
    # estimate carried latent_lead control steps on along its trend over the last latent_lead_window
    # steps, against the lag of an estimate from past transitions (docs/mppi.md). 0: off.
    latent_lead: int = field(default=0, metadata=check(non_negative, "control steps"))
    latent_lead_window: int = field(default=10, metadata=check(positive, "control steps"))
    # The latent along the horizon: the led z~ continued along its trend for this many of the horizon's steps
    # (then held), for contexts that change along the path (docs/mppi.md). 0: the led z~ at every step.
    latent_lead_horizon: int = field(default=0, metadata=check(non_negative, "horizon steps"))
    # Where Phase 2's latent comes from: "module" (the adaptive module h, the paper's Phase 2; capturable) or "fit" (e
    # fitted through f and g to the recent transitions, over windows of 2, 4, 8, ... up to latent_fit_window
    # transitions (0: the model's history M), the window chosen per step by the intersection of confidence intervals
    # of width latent_fit_gamma standard deviations, the context over a window constant (latent_fit_order 0) or linear
    # in time (1): 2-4x faster after a change; planning/context_fit.py, docs/models.md); or "handover" (h's z~, led,
    # in a settled context, the fit from a change the fit detects until h's history holds only transitions since).
    latent_estimate: str = "module"
    latent_fit_gamma: float = field(default=2.5, metadata=check(positive, "standard deviations"))
    latent_fit_order: int = 0
    latent_fit_window: int = field(default=16, metadata=check(non_negative, "transitions; 0: the model's history M"))
    # The rollouts' step (beyond the paper): each of the H steps plan_dt long, its action held, so the look-ahead is
    # H plan_dt for the work of H steps; the planner still replans every control step (the warm start shifted by
    # dt / plan_dt of a step). Every step's cost weighs its duration, the discount, the noise's correlation and the
    # action-rate term are per unit time (MPPIConfig.weight_row); the horizon reference is at the predicted states'
    # times. A time-conditioned model (model.strides) is told the step; a fixed-dt NODE is only integrated over it (the
    # paper's mismatch); the oracle holds each action for the whole planner step (a multiple of the control step).
    # 0: the control step.
    plan_dt: float = field(default=0.0, metadata=check(non_negative, "s; 0: the control step"))
    # How the action goes over a planner step longer than the control step: "zero" (held), "linear" (ramping to the
    # next step's: the control steps apply it sampled, a learned model sees their mean; docs/mppi.md).
    plan_hold: str = "zero"
    # Where a learned model's rollouts run: "warp" (the fused tile kernel, kernels/node.py; capturable),
    # "torch" (batched GEMMs; about 10x faster on the CPU device, where Warp runs one scalar thread),
    # "auto" (torch on the CPU device, warp on CUDA).
    rollouts: str = "auto"
    # The fused kernel's matmul precision (kernels/node.py PRECISIONS: fp32, tf32, fp16, bf16; "auto":
    # warp_dynamics.CUDA_PRECISION on CUDA, fp32 on the CPU device).
    precision: str = "auto"
    # Per-task overrides: {task: {key: value, "learned": {...}, "oracle": {...}}}; the keys of this
    # table or cost weights, the kind sub-tables for that kind of planner only.
    tasks: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        if self.rollouts not in ("auto", "warp", "torch"):
            raise ValueError(f"rollouts = {self.rollouts!r}: expected auto, warp or torch")
        if self.latent_estimate not in ("module", "fit", "handover"):
            raise ValueError(f"latent_estimate = {self.latent_estimate!r}: expected module, fit or handover")
        if self.latent_fit_order not in (0, 1):
            raise ValueError(f"latent_fit_order = {self.latent_fit_order}: expected 0 (a level) or 1 (level and slope)")
        if self.plan_hold not in ("zero", "linear"):
            raise ValueError(f"plan_hold = {self.plan_hold!r}: expected zero or linear")
        if self.precision not in ("auto", *node_kernels.PRECISIONS):
            raise ValueError(f"precision = {self.precision!r}: expected auto, {', '.join(node_kernels.PRECISIONS)}")
        for name, table in self.tasks.items():
            if not isinstance(table, dict) or any(
                k in PLANNER_KINDS and not isinstance(v, dict) for k, v in table.items()
            ):
                raise ValueError(f"tasks.{name}: expected a table of overrides (with optional learned / oracle tables)")
            for learned in (True, False):
                self.for_task(name, learned)  # every override names a known key with a valid value

    def stride(self, dt: float) -> float:
        """The rollouts' step in control steps of ``dt``: plan_dt / dt (1 for plan_dt = 0; a whole number where it is
        one to rounding, e.g. 0.06 / 0.02 = 3)."""
        ratio = self.plan_dt / dt if self.plan_dt else 1.0
        return float(round(ratio)) if abs(ratio - round(ratio)) < 1e-9 else ratio

    def step_discount(self, stride: float = 1.0) -> float:
        """The discount per rollout step of ``stride`` control steps: discount^stride where the look-ahead is at least
        ``discount_horizon`` control steps, else 1."""
        return self.discount**stride if self.horizon * stride >= self.discount_horizon else 1.0

    def for_task(self, task: str, learned: bool) -> MPPIConfig:
        """This config with the overrides of ``task`` for a learned-model (or oracle) planner."""
        table = self.tasks.get(task, {})
        changes = {k: v for k, v in table.items() if k not in PLANNER_KINDS}
        changes.update(table.get("learned" if learned else "oracle", {}))
        if not changes:
            return self
        cost, values = dict(self.cost), {}
        for key, value in changes.items():
            if key in cost:
                cost[key] = value
            elif key in {f.name for f in dataclasses.fields(self)} - {"cost", "tasks"}:
                values[key] = value
            else:
                raise ConfigError(
                    f"tasks.{task}.{key}: unknown key; expected an [mppi] setting or one of the cost weights "
                    f"{', '.join(cost)}"
                )
        return from_dict(
            MPPIConfig, {**dataclasses.asdict(self), **values, "cost": cost, "tasks": {}}, f"mppi.tasks.{task}"
        )

    def weight_row(self, terms: tuple[str, ...], stride: float = 1.0) -> np.ndarray:
        """The rollout kernels' weight row (kernels/costs.py): generic terms, then ``terms`` of the cost, for
        rollout steps of ``stride`` control steps: each step's cost times its duration ``stride``, the discount per
        step (step_discount), the action-rate term on the change per control step (w_action_rate / stride^2)."""
        missing = [t for t in terms if t not in self.cost]
        if missing:
            raise ConfigError(f"mppi.{missing[0]}: missing; expected the cost weights {', '.join(terms)}")
        row = np.zeros(cost_kernels.COST_STATE + len(terms), np.float32)
        row[cost_kernels.COST_ACTION], row[cost_kernels.COST_ACTION_RATE], row[cost_kernels.COST_TERMINAL_SCALE] = (
            self.w_action,
            self.w_action_rate / stride**2,
            self.terminal_scale,
        )
        row[cost_kernels.COST_OBSTACLE_LAMBDA], row[cost_kernels.COST_OBSTACLE_KAPPA] = (
            self.obstacle_lambda,
            self.obstacle_kappa,
        )
        row[cost_kernels.COST_DISCOUNT] = self.step_discount(stride)
        row[cost_kernels.COST_STEP_TIME] = stride
        row[cost_kernels.COST_STATE :] = [self.cost[t] for t in terms]
        return row


def mppi_config(table: dict, cost_terms: tuple[str, ...], tasks: tuple[str, ...], where: str) -> MPPIConfig:
    """An MPPIConfig from a scene's [mppi] table, whose cost weights (``cost_terms``) sit beside the
    planner's settings (so ``--set mppi.w_position=3`` reaches them); task overrides only for ``tasks``."""
    table = dict(table)
    cost = {t: table.pop(t) for t in cost_terms if t in table}
    missing = [t for t in cost_terms if t not in cost]
    if missing:
        raise ConfigError(f"{where}.{missing[0]}: missing; expected the cost weights {', '.join(cost_terms)}")
    unknown = sorted(set(table.get("tasks", {})) - set(tasks))
    if unknown:
        raise ConfigError(f"{where}.tasks.{unknown[0]}: unknown task; expected one of {', '.join(tasks)}")
    return from_dict(MPPIConfig, {**table, "cost": cost}, where)


class TorchDynamics:
    """A ContextDynamics' rollouts as batched torch GEMMs (``rollout_costs_torch``) on zero-copy views
    of the planner's Warp arrays: the fast path on the CPU device (not capturable in a Warp graph)."""

    capturable = False

    def __init__(self, model: ContextDynamics, device=None):
        self.device = wp.get_device(device)
        self.model = model.to("cpu" if self.device.is_cpu else f"cuda:{self.device.ordinal}").float().eval()
        self.nx, self.nu, self.nz = model.nx, model.nu, model.nz
        self.network = self.model.inference_network()

    def refresh(self) -> None:
        """Nothing to copy: the rollouts use the torch module itself."""

    def rollout_costs(self, planner: MPPI, x: wp.array, z: wp.array, reference: wp.array) -> None:
        t = wp.to_torch
        with torch.inference_mode():
            cost, _ = rollout_costs_torch(
                self.model,
                planner.config,
                planner.stage_cost.torch,
                t(x),
                t(z),
                t(planner.nominal),
                t(planner.last_action),
                t(planner.noise),
                t(reference),
                t(planner.u_low),
                t(planner.u_high),
                t(planner.u_ref),
                t(planner.obstacles) if planner.obstacles.shape[0] else None,
                t(planner.z_rate) if planner.z_rate is not None else None,
                planner.z_steps,
                self.network,
                planner.stride,
                planner.ramp,
            )
            t(planner.cost).copy_(cost)


class KernelRollouts:
    """MPPI's dynamics as a robot's oracle rollout kernel (kernels/oracle.py: the true simulator), launched
    over the E K samples as kernel(model, *planner.planner_inputs(), stride, worlds, nominal, last_action, noise,
    reference) -> cost (E K,), each action held for the planner's stride (a whole number of control steps).
    ``model`` is the robot's model struct or a function returning it, called at every launch (for arrays the env
    replaces); ``worlds`` the struct of the env's live state arrays."""

    def __init__(self, kernel, device, nx: int, nu: int, model, worlds):
        self.kernel, self.device, self.nx, self.nu = kernel, device, nx, nu
        self.model, self.worlds = model, worlds

    def rollout_costs(self, planner: MPPI, x: wp.array, z: wp.array, reference: wp.array) -> None:
        e, k = planner.cost.shape
        wp.launch(
            self.kernel,
            dim=e * k,
            device=self.device,
            inputs=[
                self.model() if callable(self.model) else self.model,
                *planner.planner_inputs(),
                int(round(planner.stride)),
                self.worlds,
                planner.nominal,
                planner.last_action,
                planner.noise,
                reference,
            ],
            outputs=[planner.cost.reshape((e * k,))],
        )


class MPPI:
    """E independent MPPI planners sharing one dynamics model (a WarpStateNet, a TorchDynamics or a
    robot's oracle dynamics) and one stage cost.

    dynamics: has ``device``, ``nu`` and ``rollout_costs(planner, x, z, reference)`` writing planner.cost.
    cost: the robot's StageCost for the dynamics' state layout; its weights come from ``config``.
    u_low, u_high, u_ref: (nu,) action bounds and the action the magnitude term pulls towards (also
    the sequences' start). obstacles: (O, 4) rows [centre xyz, radius] for the barrier term.
    env_offset: global index of environment 0 (the noise streams follow it, for scale-out). stride: the
    rollouts' step in control steps (MPPIConfig.stride; the dynamics read it as ``planner.stride``)."""

    def __init__(
        self,
        dynamics,
        config: MPPIConfig,
        cost: StageCost,
        num_envs: int,
        u_low,
        u_high,
        u_ref,
        obstacles=None,
        env_offset: int = 0,
        stride: float = 1.0,
    ):
        if num_envs < 1:
            raise ConfigError(f"num_envs = {num_envs}: expected >= 1")
        nu = dynamics.nu
        for name, v in (
            ("u_low", u_low),
            ("u_high", u_high),
            ("u_ref", u_ref),
            ("mppi.noise_sigma", config.noise_sigma),
        ):
            if len(v) != nu:
                raise ConfigError(f"{name}: expected {nu} values (the model's action size), got {len(v)}")
        if np.any(np.asarray(u_low) >= np.asarray(u_high)):
            raise ConfigError("u_low: expected every bound below u_high")
        if not stride > 0:
            raise ConfigError(f"mppi.plan_dt: a rollout step of {stride} control steps; expected a positive step")
        if stride != 1 and config.latent_lead_horizon:
            raise ConfigError(
                f"mppi.latent_lead_horizon = {config.latent_lead_horizon} with mppi.plan_dt = {config.plan_dt:g}: the "
                "latent's trend along the horizon is per control step; expected one of them at its default"
            )
        self.dynamics, self.config, self.stage_cost, self.num_envs = dynamics, config, cost, num_envs
        self.stride = float(stride)
        # a linear hold: the mean of a step's control-step actions u_h + j / stride (u_{h+1} - u_h), j = 0 .. stride - 1
        self.ramp = (self.stride - 1.0) / (2.0 * self.stride) if config.plan_hold == "linear" else 0.0
        self.env_offset = int(env_offset)
        dev = self.device = dynamics.device
        e, k, h = num_envs, config.num_samples, config.horizon
        self.u_low = wp.array(np.asarray(u_low, np.float32), dtype=float, device=dev)
        self.u_high = wp.array(np.asarray(u_high, np.float32), dtype=float, device=dev)
        self.u_ref = wp.array(np.asarray(u_ref, np.float32), dtype=float, device=dev)
        self.sigma = wp.array(np.asarray(config.noise_sigma, np.float32), dtype=float, device=dev)
        self.cost_weights = wp.array(config.weight_row(cost.terms, self.stride), dtype=float, device=dev)
        self.obstacles = wp.array(
            np.zeros((0, 4), np.float32) if obstacles is None else np.asarray(obstacles, np.float32),
            dtype=float,
            device=dev,
        )
        self.nominal = wp.array(np.tile(np.asarray(u_ref, np.float32), (e, h, 1)), dtype=float, device=dev)
        self.updated = wp.zeros_like(self.nominal)
        self.last_action = wp.array(np.tile(np.asarray(u_ref, np.float32), (e, 1)), dtype=float, device=dev)
        self.noise = wp.zeros((e, k, h, nu), dtype=float, device=dev)
        self.cost = wp.zeros((e, k), dtype=float, device=dev)
        self.weight = wp.zeros((e, k), dtype=float, device=dev)
        self.temperature = wp.zeros(e, dtype=float, device=dev)  # per environment, this call's lambda
        self.ess = wp.zeros(e, dtype=float, device=dev)  # per environment, this call's effective sample size
        self.ess_sum = wp.zeros(e, dtype=float, device=dev)  # per environment: the ESS summed since reset
        self.calls = wp.zeros(e, dtype=wp.int32, device=dev)  # per environment: calls since reset
        threads = 1 if dev.is_cpu else BLOCK_THREADS
        self._weights, self._update = mppi_kernels.sample_weights(threads), mppi_kernels.weighted_update(threads)
        self.counter = wp.zeros(1, dtype=wp.int32, device=dev)
        self.flags = wp.zeros(e, dtype=wp.int32, device=dev)  # per environment, this call: kernels/mppi.py PLANNER_*
        self.flagged_steps = wp.zeros(e, dtype=wp.int32, device=dev)  # per environment: flagged calls since reset
        self.reference = wp.zeros((e, h, cost.reference_width), dtype=float, device=dev)  # a buffer for callers to fill
        self.z_rate, self.z_steps = None, 0  # the latent's change along the horizon (command)
        self.offset = None  # integral action: (E, d) the tracked error's integral
        if config.integral_gain > 0:
            if not cost.tracked_state:
                raise ConfigError(
                    f"mppi.integral_gain = {config.integral_gain:g}: this robot's cost tracks no state; expected 0"
                )
            self.tracked = [wp.array(np.asarray(c, np.int32), dtype=wp.int32, device=dev)
                            for c in (cost.tracked_state, cost.tracked_reference)]  # fmt: skip
            self.offset = wp.zeros((e, len(cost.tracked_state)), dtype=float, device=dev)
            self.shifted = wp.zeros_like(self.reference)  # the reference the samples are scored against

    def reset(self) -> None:
        """Forget the warm start: nominal sequences and last actions back to u_ref, the integral to 0
        (e.g. new episodes)."""
        e, h, _ = self.nominal.shape
        u_ref = self.u_ref.numpy()
        self.nominal.assign(np.tile(u_ref, (e, h, 1)))
        self.last_action.assign(np.tile(u_ref, (e, 1)))
        self.flagged_steps.zero_()
        self.ess_sum.zero_()
        self.calls.zero_()
        if self.offset is not None:
            self.offset.zero_()

    def planner_inputs(self) -> list:
        """The planner's arguments of every rollout kernel: bounds, action reference, cost weights, obstacles, the
        hold's ramp, K."""
        return [self.u_low, self.u_high, self.u_ref, self.cost_weights, self.obstacles, self.ramp, self.cost.shape[1]]

    def noise_correlation(self) -> float:
        """The noise's AR(1) coefficient per rollout step: mppi.noise_correlation per control step, over ``stride``."""
        return self.config.noise_correlation**self.stride

    def noise_inputs(self) -> list:
        """The noise's arguments (kernels/mppi.py sample_noise; the fused rollout kernel's ``draw``): sigma, the AR(1)
        coefficient per rollout step, seed, the global index of environment 0, the call counter."""
        return [self.sigma, self.noise_correlation(), self.config.seed, self.env_offset, self.counter]

    def sample(self) -> None:
        """Draw this call's noise (E, K, H, nu) into self.noise and advance the call counter."""
        wp.launch(
            mppi_kernels.sample_noise, dim=self.noise.shape[:2], inputs=self.noise_inputs(), outputs=[self.noise],
            device=self.device,
        )  # fmt: skip
        wp.launch(mppi_kernels.advance_counter, dim=1, inputs=[self.counter], device=self.device)

    def evaluate(self, x: wp.array, z: wp.array, reference: wp.array, draw: bool = False) -> None:
        """Costs (E, K) of the current noise around the nominal sequences from x (E, nx) with z (E, nz)
        against reference (E, H, reference_width); environments whose x or z is not finite are
        flagged (they hold their last action). ``draw`` (dynamics whose rollouts draw the noise, ``draws_noise``):
        this call's noise drawn by the rollouts themselves, the counter advanced (sample then evaluate, one launch
        less)."""
        wp.launch(mppi_kernels.check_inputs, dim=self.num_envs, inputs=[x, z], outputs=[self.flags], device=self.device)
        if draw:
            self.dynamics.rollout_costs(self, x, z, reference, draw=True)
            wp.launch(mppi_kernels.advance_counter, dim=1, inputs=[self.counter], device=self.device)
        else:
            self.dynamics.rollout_costs(self, x, z, reference)

    def update(self) -> wp.array:
        """Weights, the nominal update, the action to apply (E, nu) and the shifted warm start."""
        e, h, nu = self.nominal.shape
        c = self.config
        wp.launch_tiled(
            self._weights,
            dim=e,
            inputs=[c.lambda_, c.ess_scale, c.ess_exponent, self.cost, self.flags, self.ess_sum, self.calls],
            outputs=[self.weight, self.temperature, self.ess],
            block_dim=self._weights.module.options["block_dim"],
            device=self.device,
        )
        wp.launch_tiled(
            self._update,
            dim=(e, h),
            inputs=[self.u_low, self.u_high, self.weight, self.nominal, self.noise, self.flags],
            outputs=[self.updated],
            block_dim=self._update.module.options["block_dim"],
            device=self.device,
        )
        wp.launch(
            mppi_kernels.apply_and_shift,
            dim=(e, h, nu),
            inputs=[self.updated, self.flags, 1.0 / self.stride],
            outputs=[self.last_action, self.nominal, self.flagged_steps],
            device=self.device,
        )
        return self.last_action

    def mean_ess(self) -> np.ndarray:
        """(E,) the weights' mean effective sample size over the calls since the reset (host copy; syncs)."""
        return self.ess_sum.numpy() / np.maximum(self.calls.numpy(), 1)

    def flagged(self) -> np.ndarray:
        """(E,) bool: environments that held their last action in the last call (host copy; syncs)."""
        return self.flags.numpy() != 0

    def command(self, x: wp.array, z: wp.array, reference: wp.array, z_rate: wp.array | None = None) -> wp.array:
        """One MPPI iteration; returns the action (E, nu) to apply (a device array the planner owns).
        With integral action the samples are scored against ``self.shifted``, ``reference`` with its
        tracked columns shifted by the integral (``reference`` itself is not changed). z_rate (E, nz):
        a learned model's latent changes by it per step along the horizon for mppi.latent_lead_horizon
        steps (then held); None: z at every step."""
        self.z_rate = z_rate
        self.z_steps = self.config.latent_lead_horizon if z_rate is not None else 0
        if self.offset is not None:
            c = self.config
            wp.launch(
                mppi_kernels.offset_free_reference,
                dim=self.num_envs,
                inputs=[*self.tracked, c.integral_gain, c.integral_radius, c.integral_limit, x, reference],
                outputs=[self.offset, self.shifted],
                device=self.device,
            )
            reference = self.shifted
        drawn = getattr(self.dynamics, "draws_noise", False)
        if not drawn:
            self.sample()
        self.evaluate(x, z, reference, draw=drawn)
        return self.update()


def rollout_costs_torch(
    model: ContextDynamics,
    config: MPPIConfig,
    state_cost,
    x,
    z,
    nominal,
    last_action,
    noise,
    reference,
    u_low,
    u_high,
    u_ref,
    obstacles=None,
    z_rate=None,
    z_steps: int = 0,
    network=None,
    stride: float = 1.0,
    ramp: float = 0.0,
):
    """The samples' costs in plain torch, the same math as kernels/node.py + kernels/costs.py, rollout steps of
    ``stride`` control steps and the hold's ``ramp`` (MPPI; held_actions): x (E, nx),
    z (E, nz) (+ min(h, z_steps) z_rate (E, nz) at step h), nominal (E, H, nu), last_action (E, nu), noise
    (E, K, H, nu), reference (E, H, R); ``state_cost`` the robot's StageCost.torch; ``network`` the
    model's network for ``model.step`` (default its own). Returns (costs (E, K), the clamped actions
    (E, K, H, nu))."""
    e, k, h, nu = noise.shape
    n = e * k
    u = torch.minimum(torch.maximum(nominal[:, None] + noise, u_low), u_high)  # (E, K, H, nu): the steps' actions
    knots, u = u, held_actions(u, ramp)  # what each step applies; the update averages the knots
    step_scale = stride * config.step_discount(stride) ** torch.arange(h, dtype=x.dtype, device=x.device)
    step_scale[-1] *= 1 + config.terminal_scale  # kernels/costs.py step_scale
    total = torch.zeros(n, dtype=x.dtype, device=x.device)
    if config.w_action or config.w_action_rate:  # the action terms of every step at once
        scale = 2.0 / (u_high - u_low)
        before = torch.cat([last_action[:, None, None].expand(e, k, 1, nu), u[:, :, :-1]], dim=2)
        terms = config.w_action_rate / stride**2 * (((u - before) * scale) ** 2).sum(-1)
        terms = terms + config.w_action * (((u - u_ref) * scale) ** 2).sum(-1)  # (E, K, H)
        total = total + (terms * step_scale).sum(-1).reshape(n)
    for step, xs in rollout_states(model, x, z, u, z_rate, z_steps, network, stride):
        ref = reference[:, step, None].expand(e, k, -1)
        c = state_cost(xs, ref[0] if e == 1 else ref.reshape(n, -1), config, obstacles)
        total = total + c * step_scale[step]
    return total.reshape(e, k), knots


def held_actions(u, ramp: float):
    """What each of the steps (..., H, nu) applies: its own action, or with a ramp r > 0 (a linear hold, MPPI.ramp)
    u_h + r (u_{h+1} - u_h), the last step's held."""
    if not ramp:
        return u
    return torch.cat([u[..., :-1, :] + ramp * (u[..., 1:, :] - u[..., :-1, :]), u[..., -1:, :]], dim=-2)


def rollout_states(model: ContextDynamics, x, z, u, z_rate=None, z_steps: int = 0, network=None, stride: float = 1.0):
    """The model's states along action sequences u (E, K, H, nu) from x (E, nx) with z (E, nz) (+ min(h,
    z_steps) z_rate (E, nz) at step h), steps of ``stride`` control steps: yields (h, the states (E K, nx) after
    step h) for h = 0 .. H - 1."""
    e, k, h, nu = u.shape
    n = e * k
    xs = x[:, None].expand(e, k, -1).reshape(n, -1)
    zs = z[:, None].expand(e, k, -1).reshape(n, -1)
    for step in range(h):
        if z_rate is not None and step:
            zs = (z + min(step, z_steps) * z_rate)[:, None].expand(e, k, -1).reshape(n, -1)
        xs = model.step(xs, u[:, :, step].reshape(n, nu), zs, network, stride)
        yield step, xs


def temperature_torch(cost, config: MPPIConfig):
    """(E, 1) the temperature of the samples' finite costs (E, K): ``config.lambda_``, or with
    ``config.ess_scale`` the lambda at which the softmax weights' effective sample size is ess_scale x
    n^ess_exponent of the n finite samples (within [1, n]), found by bisection of log(lambda) in float64
    to machine precision (inf where every finite cost is equal). The reference of kernels/mppi.py
    sample_weights."""
    e = cost.shape[0]
    if not config.ess_scale:
        return torch.full((e, 1), config.lambda_, dtype=cost.dtype, device=cost.device)
    c = cost.double()
    finite = torch.isfinite(c)
    gap = torch.where(finite, c - torch.where(finite, c, torch.inf).min(1, keepdim=True).values, 0.0)
    count = finite.sum(1, keepdim=True).double()
    target = torch.minimum(torch.clamp(config.ess_scale * count**config.ess_exponent, min=1.0), count)

    def ess(lam):
        w = torch.where(finite, torch.exp(-gap / lam), 0.0)
        return w.sum(1, keepdim=True) ** 2 / (w * w).sum(1, keepdim=True)

    lo = torch.full((e, 1), 1e-300, dtype=torch.float64, device=c.device).log()
    hi = torch.full((e, 1), 1e300, dtype=torch.float64, device=c.device).log()
    for _ in range(200):  # to the float64 resolution of log(lambda)
        mid = 0.5 * (lo + hi)
        below = ess(torch.exp(mid)) < target
        lo, hi = torch.where(below, mid, lo), torch.where(below, hi, mid)
    lam = torch.where(gap.amax(1, keepdim=True) > 0, torch.exp(hi), torch.inf)
    return lam.to(cost.dtype)


def mppi_step_torch(
    model: ContextDynamics,
    config: MPPIConfig,
    state_cost,
    x,
    z,
    nominal,
    last_action,
    noise,
    reference,
    u_low,
    u_high,
    u_ref,
    obstacles=None,
    z_rate=None,
    stride: float = 1.0,
    ramp: float = 0.0,
):
    """The same MPPI step in plain torch (float64 welcome). x (E, nx), z (E, nz), nominal (E, H, nu),
    last_action (E, nu), noise (E, K, H, nu), reference (E, H, R), z_rate (E, nz) or None (MPPI.command),
    rollout steps of ``stride`` control steps. Returns (action (E, nu), next nominal (E, H, nu), costs (E, K))."""
    steps = config.latent_lead_horizon if z_rate is not None else 0
    cost, u = rollout_costs_torch(
        model, config, state_cost, x, z, nominal, last_action, noise, reference, u_low, u_high, u_ref, obstacles,
        z_rate, steps, None, stride, ramp
    )  # fmt: skip
    w = torch.softmax(-(cost - cost.min(1, keepdim=True).values) / temperature_torch(cost, config), dim=1)
    updated = nominal + (w[:, :, None, None] * (u - nominal[:, None])).sum(1)
    return updated[:, 0], shifted_warm_start(updated, 1.0 / stride), cost


def shifted_warm_start(updated, shift: float):
    """The next call's warm start: the sequence (E, H, nu) moved ``shift`` steps earlier (dt / plan_dt: one control
    step), linear between steps, its last step held (kernels/mppi.py apply_and_shift)."""
    h = updated.shape[1]
    at = torch.arange(h, dtype=torch.float64, device=updated.device) + shift
    lo = at.floor().long().clamp_max(h - 1)
    hi = (lo + 1).clamp_max(h - 1)
    frac = (at - at.floor()).to(updated.dtype)[None, :, None]
    frac = torch.where((at.floor().long() >= h - 1)[None, :, None], torch.zeros_like(frac), frac)
    return updated[:, lo] * (1 - frac) + updated[:, hi] * frac
