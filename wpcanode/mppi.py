"""MPPI with fused NODE rollouts for E environments at once (issue 4, first slice).

    planner = MPPI(WarpStateNet(model, device), MPPIConfig(num_samples=1024, horizon=40), num_envs=E,
                   u_low=..., u_high=..., u_ref=hover)
    action = planner.command(x, z, reference)      # wp.arrays on the device; no host sync

One command is five launches (noise, rollouts with costs, weights, weighted update, apply and
shift) on preallocated arrays, so it can be captured in a graph. ``mppi_step_torch`` is the same
step in plain torch, the correctness reference and the benchmark baseline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
import warp as wp

from .config import ConfigError, check, non_negative, positive, unit_interval
from .kernels import costs as ck
from .kernels import mppi as mk
from .kernels import oracle
from .models import ContextDynamics
from .quadrotor import QuadrotorEnv
from .warp_dynamics import WarpStateNet


@dataclass(frozen=True)
class MPPIConfig:
    num_samples: int = field(default=1024, metadata=check(positive, "K"))
    horizon: int = field(default=40, metadata=check(positive, "H"))
    lambda_: float = field(default=0.05, metadata=check(positive, "temperature"))
    noise_sigma: tuple[float, ...] = field(default=(2.45, 0.7, 0.7, 0.7), metadata=check(positive))
    # Correlated noise along the horizon: the rate loop is slower than a control step, so white
    # per-step perturbations barely change a rollout's cost and their weighted mean is mostly noise.
    noise_correlation: float = field(default=0.8, metadata=check(unit_interval, "AR(1) coefficient along the horizon, < 1"))
    w_position: float = field(default=5.0, metadata=check(non_negative))
    # Small: holding position in a 1.5 N wind needs ~9 deg of tilt, which w_q = 3 (DATT's) makes
    # cost as much as 6 cm of position error under the squared position term.
    w_attitude: float = field(default=0.05, metadata=check(non_negative))
    w_velocity: float = field(default=0.0, metadata=check(non_negative))
    w_action: float = field(default=0.0, metadata=check(non_negative))
    w_action_rate: float = field(default=0.0, metadata=check(non_negative))
    obstacle_lambda: float = field(default=0.0, metadata=check(non_negative))
    obstacle_kappa: float = field(default=10.0, metadata=check(non_negative))
    terminal_scale: float = field(default=0.0, metadata=check(non_negative))
    seed: int = 0

    def __post_init__(self):
        if self.noise_correlation >= 1.0:
            raise ValueError(f"noise_correlation = {self.noise_correlation}: expected below 1")

    def cost_row(self) -> np.ndarray:
        row = np.zeros(ck.COST_WIDTH, np.float32)
        row[ck.COST_POSITION], row[ck.COST_ATTITUDE], row[ck.COST_VELOCITY] = self.w_position, self.w_attitude, self.w_velocity
        row[ck.COST_ACTION], row[ck.COST_ACTION_RATE] = self.w_action, self.w_action_rate
        row[ck.COST_OBSTACLE_LAMBDA], row[ck.COST_OBSTACLE_KAPPA] = self.obstacle_lambda, self.obstacle_kappa
        row[ck.COST_TERMINAL_SCALE] = self.terminal_scale
        return row


class OracleDynamics:
    """The true simulator as MPPI's model: rollouts copy each world's full physical state from ``env``
    (the x and z passed to ``MPPI.command`` are then not used)."""

    def __init__(self, env: QuadrotorEnv):
        self.env, self.device, self.nx, self.nu = env, env.device, 10, 4

    def rollout_costs(self, planner: "MPPI", x: wp.array, z: wp.array, reference: wp.array) -> None:
        env, (e, k) = self.env, planner.cost.shape
        wp.launch(oracle.oracle_rollout, dim=e * k, device=self.device,
                  inputs=[env.params, env.vehicle, env.dt, env.substeps, *planner.planner_inputs(), env.x, env.body_rate, env.motor_speed,
                          env.rate_integral, env.privileged, planner.nominal, planner.last_action, planner.noise, reference],
                  outputs=[planner.cost.reshape((e * k,))])


class TorchDynamics:
    """A ContextDynamics' rollouts as batched torch GEMMs (``rollout_costs_torch``) on zero-copy views
    of the planner's Warp arrays: the fast path on the CPU device (not capturable in a Warp graph)."""

    capturable = False

    def __init__(self, model: ContextDynamics, device=None):
        self.device = wp.get_device(device)
        self.model = model.to("cpu" if self.device.is_cpu else f"cuda:{self.device.ordinal}").float().eval()
        self.nx, self.nu, self.nz = model.nx, model.nu, model.nz

    def refresh(self) -> None:
        """Nothing to copy: the rollouts use the torch module itself."""

    def rollout_costs(self, planner: "MPPI", x: wp.array, z: wp.array, reference: wp.array) -> None:
        t = wp.to_torch
        with torch.no_grad():
            cost, _ = rollout_costs_torch(self.model, planner.config, t(x), t(z), t(planner.nominal), t(planner.last_action), t(planner.noise),
                                          t(reference), t(planner.u_low), t(planner.u_high), t(planner.u_ref),
                                          t(planner.obstacles) if planner.obstacles.shape[0] else None)
            t(planner.cost).copy_(cost)


class MPPI:
    """E independent MPPI planners sharing one dynamics model (a WarpStateNet or the OracleDynamics)."""

    def __init__(self, dynamics: WarpStateNet | TorchDynamics | OracleDynamics, config: MPPIConfig, num_envs: int, u_low, u_high, u_ref, obstacles=None,
                 env_offset: int = 0):
        if num_envs < 1:
            raise ConfigError(f"num_envs = {num_envs}: expected >= 1")
        nu = dynamics.nu
        for name, v in (("u_low", u_low), ("u_high", u_high), ("u_ref", u_ref), ("noise_sigma", config.noise_sigma)):
            if len(v) != nu:
                raise ConfigError(f"{name}: expected {nu} values (the model's action size), got {len(v)}")
        if np.any(np.asarray(u_low) >= np.asarray(u_high)):
            raise ConfigError("u_low: expected every bound below u_high")
        self.dynamics, self.config, self.num_envs = dynamics, config, num_envs
        self.env_offset = int(env_offset)  # global index of env 0: the noise streams follow it (scale-out)
        dev = self.device = dynamics.device
        e, k, h = num_envs, config.num_samples, config.horizon
        self.u_low = wp.array(np.asarray(u_low, np.float32), dtype=float, device=dev)
        self.u_high = wp.array(np.asarray(u_high, np.float32), dtype=float, device=dev)
        self.u_ref = wp.array(np.asarray(u_ref, np.float32), dtype=float, device=dev)
        self.sigma = wp.array(np.asarray(config.noise_sigma, np.float32), dtype=float, device=dev)
        self.cost_weights = wp.array(config.cost_row(), dtype=float, device=dev)
        self.obstacles = wp.array(np.zeros((0, 4), np.float32) if obstacles is None else np.asarray(obstacles, np.float32), dtype=float, device=dev)
        self.nominal = wp.array(np.tile(np.asarray(u_ref, np.float32), (e, h, 1)), dtype=float, device=dev)
        self.updated = wp.zeros_like(self.nominal)
        self.last_action = wp.array(np.tile(np.asarray(u_ref, np.float32), (e, 1)), dtype=float, device=dev)
        self.noise = wp.zeros((e, k, h, nu), dtype=float, device=dev)
        self.cost = wp.zeros((e, k), dtype=float, device=dev)
        self.weight = wp.zeros((e, k), dtype=float, device=dev)
        self.counter = wp.zeros(1, dtype=wp.int32, device=dev)
        self.flags = wp.zeros(e, dtype=wp.int32, device=dev)  # per environment, this call: kernels/mppi.py PLANNER_*
        self.reference = wp.zeros((e, h, ck.REFERENCE_WIDTH), dtype=float, device=dev)  # a buffer for callers to fill

    def reset(self) -> None:
        """Forget the warm start: nominal sequences and last actions back to u_ref (e.g. new episodes)."""
        e, h, _ = self.nominal.shape
        u_ref = self.u_ref.numpy()
        self.nominal.assign(np.tile(u_ref, (e, h, 1)))
        self.last_action.assign(np.tile(u_ref, (e, 1)))

    def planner_inputs(self) -> list:
        """The planner's arguments of every rollout kernel: bounds, action reference, costs, K."""
        return [self.u_low, self.u_high, self.u_ref, self.cost_weights, self.obstacles, self.cost.shape[1]]

    def sample(self) -> None:
        wp.launch(mk.sample_noise, dim=self.noise.shape[:2], inputs=[self.sigma, self.config.noise_correlation, self.config.seed, self.env_offset, self.counter],
                  outputs=[self.noise], device=self.device)
        wp.launch(mk.advance_counter, dim=1, inputs=[self.counter], device=self.device)

    def evaluate(self, x: wp.array, z: wp.array, reference: wp.array) -> None:
        """Costs (E, K) of the current noise around the nominal sequences from x (E, nx) with z (E, nz)
        against reference (E, H, 10) = [p, v, q] per step; environments whose x or z is not finite
        are flagged (they hold their last action)."""
        wp.launch(mk.check_inputs, dim=self.num_envs, inputs=[x, z], outputs=[self.flags], device=self.device)
        self.dynamics.rollout_costs(self, x, z, reference)

    def update(self) -> wp.array:
        """Weights, the nominal update, the action to apply (E, nu) and the shifted warm start."""
        e, h, nu = self.nominal.shape
        wp.launch(mk.sample_weights, dim=e, inputs=[self.config.lambda_, self.cost, self.flags], outputs=[self.weight], device=self.device)
        wp.launch(mk.weighted_update, dim=(e, h, nu), inputs=[self.u_low, self.u_high, self.weight, self.nominal, self.noise, self.flags],
                  outputs=[self.updated], device=self.device)
        wp.launch(mk.apply_and_shift, dim=(e, h, nu), inputs=[self.updated, self.flags], outputs=[self.last_action, self.nominal], device=self.device)
        return self.last_action

    def flagged(self) -> np.ndarray:
        """(E,) bool: environments that held their last action in the last call (host copy; syncs)."""
        return self.flags.numpy() != 0

    def command(self, x: wp.array, z: wp.array, reference: wp.array) -> wp.array:
        """One MPPI iteration; returns the action (E, nu) to apply (a device array the planner owns)."""
        self.sample()
        self.evaluate(x, z, reference)
        return self.update()


def rollout_costs_torch(model: ContextDynamics, config: MPPIConfig, x, z, nominal, last_action, noise, reference, u_low, u_high, u_ref,
                        obstacles=None):
    """The samples' costs in plain torch, the same math as kernels/node.py + kernels/costs.py: x (E, nx),
    z (E, nz), nominal (E, H, nu), last_action (E, nu), noise (E, K, H, nu), reference (E, H, 10).
    Returns (costs (E, K), the clamped actions (E, K, H, nu))."""
    e, k, h, nu = noise.shape
    lay = model.layout
    pa, qa = lay.position[0], lay.quaternion[0]
    u = torch.minimum(torch.maximum(nominal[:, None] + noise, u_low), u_high)  # (E, K, H, nu)
    xs = x[:, None].expand(e, k, -1).reshape(e * k, -1)
    zs = z[:, None].expand(e, k, -1).reshape(e * k, -1)
    scale = 2.0 / (u_high - u_low)
    u_prev = last_action[:, None].expand(e, k, nu).reshape(e * k, nu)
    total = torch.zeros(e * k, dtype=x.dtype, device=x.device)
    ref = reference[:, None].expand(e, k, h, -1).reshape(e * k, h, -1)
    for step in range(h):
        ut = u[:, :, step].reshape(e * k, nu)
        xs = model.step(xs, ut, zs)
        p, v, q = xs[:, pa:pa + 3], xs[:, pa + 3:pa + 6], xs[:, qa:qa + 4]
        r = ref[:, step]
        c = config.w_position * ((p - r[:, :3]) ** 2).sum(1) + config.w_attitude * (1 - (q * r[:, 6:10]).sum(1) ** 2)
        c = c + config.w_velocity * ((v - r[:, 3:6]) ** 2).sum(1)
        for o in obstacles if obstacles is not None else ():
            c = c + config.obstacle_lambda * torch.exp(-config.obstacle_kappa * ((p - o[:3]).norm(dim=1) - o[3]))
        c = c + config.w_action_rate * (((ut - u_prev) * scale) ** 2).sum(1) + config.w_action * (((ut - u_ref) * scale) ** 2).sum(1)
        if step == h - 1:
            c = c * (1 + config.terminal_scale)
        total = total + c
        u_prev = ut
    return total.reshape(e, k), u


def mppi_step_torch(model: ContextDynamics, config: MPPIConfig, x, z, nominal, last_action, noise, reference, u_low, u_high, u_ref,
                    obstacles=None):
    """The same MPPI step in plain torch (float64 welcome). x (E, nx), z (E, nz), nominal (E, H, nu),
    last_action (E, nu), noise (E, K, H, nu), reference (E, H, 10). Returns (action (E, nu),
    next nominal (E, H, nu), costs (E, K))."""
    cost, u = rollout_costs_torch(model, config, x, z, nominal, last_action, noise, reference, u_low, u_high, u_ref, obstacles)
    w = torch.softmax(-(cost - cost.min(1, keepdim=True).values) / config.lambda_, dim=1)
    updated = nominal + (w[:, :, None, None] * (u - nominal[:, None])).sum(1)
    next_nominal = torch.cat([updated[:, 1:], updated[:, -1:]], dim=1)
    return updated[:, 0], next_nominal, cost
