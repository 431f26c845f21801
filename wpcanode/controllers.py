"""Controllers that emit the world's [T, wx, wy, wz] command for E worlds on the device."""

from __future__ import annotations

import math

import numpy as np
import torch
import warp as wp

from .config import ConfigError
from .dataset import BODY_RATE_NAMES
from .kernels import cascaded_pid as pk
from .kernels import mppi as mk
from .quadrotor import ACTION_NAMES, PRIVILEGED_NAMES, STATE_NAMES, QuadrotorEnv
from .tasks import Task


def planner_config(env: QuadrotorEnv, w_velocity: float | None = None):
    """wpcanode.mppi.MPPIConfig from the scene's [mppi] table (noise in absolute units)."""
    from .mppi import MPPIConfig

    c, v = env.scene.mppi, env.scene.vehicle
    return MPPIConfig(num_samples=c.num_samples, horizon=c.horizon, lambda_=c.lambda_,
                      noise_sigma=(c.thrust_sigma_ratio * v.hover_thrust, *c.rate_sigma), noise_correlation=c.noise_correlation,
                      w_position=c.w_position, w_attitude=c.w_attitude, w_velocity=c.w_velocity if w_velocity is None else w_velocity,
                      w_action=c.w_action,
                      w_action_rate=c.w_action_rate, seed=c.seed)


class LearnedMPPI:
    """MPPI with a trained context-aware model (``--model CKPT``): a Phase 1 checkpoint plans with the
    privileged latent z = g(e_k); a Phase 2 checkpoint with z~ = h(history), the (x, u) history kept on
    the device. Samples stay inside the action range the model was trained on (the checkpoint's).
    The rollouts run where the scene's mppi.rollouts says (auto: torch GEMMs on the CPU device, the
    fused Warp kernel on CUDA)."""

    name = "mppi"
    fixed = False  # Fixed NODE: z = g(e_0), the environment at the episode's start, for the whole episode

    def __init__(self, env: QuadrotorEnv, task: Task, checkpoint: str):
        from .checkpoint import load_checkpoint
        from .mppi import MPPI, TorchDynamics
        from .train_job import layout_from_names
        from .warp_dynamics import WarpAdaptiveModule, WarpEncoder, WarpStateNet

        if not checkpoint:
            raise ConfigError("--controller mppi: expected --model CKPT, a checkpoint from 'wpcanode train'")
        def layout(config):  # the env's layout, with the body rates if the model's state has them
            return layout_from_names(STATE_NAMES + (BODY_RATE_NAMES if config.body_rates else ()), ACTION_NAMES, PRIVILEGED_NAMES)

        device = "cpu" if env.device.is_cpu else f"cuda:{env.device.ordinal}"
        self.model, meta = load_checkpoint(checkpoint, layout=layout, dt=env.dt, device=device)
        self.env, self.task, self.phase = env, task, meta["phase"]
        self.explore = None  # set by OnlineLearning: planned action -> applied action
        if self.fixed and self.phase != 1:
            raise ConfigError(f"--controller {self.name}: expected a Phase 1 checkpoint (Fixed NODE plans with g(e) of the episode's start)")
        v = env.scene.vehicle
        low = meta.get("action_low") or list(v.action_low)
        high = meta.get("action_high") or list(v.action_high)
        e = env.num_worlds
        rollouts = env.scene.mppi.rollouts
        use_torch = rollouts == "torch" or (rollouts == "auto" and env.device.is_cpu)
        dynamics = None
        if not use_torch:
            try:
                dynamics = WarpStateNet(self.model, env.device)
            except ConfigError:  # no tile layout fits the device's shared memory
                if rollouts == "warp":
                    raise
                use_torch = True
        self.capturable = not use_torch  # torch rollouts are not part of a Warp graph
        dynamics = dynamics or TorchDynamics(self.model, env.device)
        w_velocity = env.scene.mppi.w_velocity_learned_path if task.name == "circle" else None
        self.planner = MPPI(dynamics, planner_config(env, w_velocity), e, low, high, [v.hover_thrust, 0.0, 0.0, 0.0], env_offset=env.world_offset)
        self.state = wp.zeros((e, self.model.nx), dtype=float, device=env.device)
        if self.phase == 2:
            self.adaptive = WarpAdaptiveModule(self.model, e, env.device)
            self.history = wp.zeros((e, self.model.config.history, self.model.nx + self.model.nu), dtype=float, device=env.device)
        else:
            self.encoder = WarpEncoder(self.model, e, env.device)
            self.fixed_z = wp.zeros((e, self.model.nz), dtype=float, device=env.device)

    def reset(self) -> None:
        """After the env's reset: a new history (Phase 2), or the episode's fixed latent (Fixed NODE)."""
        self.planner.reset()
        if self.phase == 2:  # the training means: zeros after normalisation, as in Phase 2 training
            fill = torch.cat([self.model.x_mean, self.model.u_mean]).cpu().numpy()
            self.history.assign(np.tile(fill, (self.env.num_worlds, self.model.config.history, 1)))
        elif self.fixed:
            wp.copy(self.fixed_z, self.encoder.encode(self.env.privileged))

    def observe(self) -> wp.array:
        """The env's current state in the model's layout ([p, v, q] or [p, v, q, w]), into ``self.state``."""
        env = self.env
        wp.launch(mk.pack_state, dim=self.state.shape, inputs=[env.x, env.body_rate], outputs=[self.state], device=env.device)
        return self.state

    def __call__(self) -> wp.array:
        """Warp launches only (capturable): state, latent, horizon reference, MPPI, history."""
        env = self.env
        self.observe()
        if self.phase == 2:
            z = self.adaptive.adapt(self.history)
        else:
            z = self.fixed_z if self.fixed else self.encoder.encode(env.privileged)
        self.task.write_horizon_reference(env.step_count, self.planner.reference)
        self.z = z
        action = self.planner.command(self.state, z, self.planner.reference)
        if self.explore is not None:  # online learning: epsilon-random actions, also into the history
            action = self.explore(action)
        if self.phase == 2:
            wp.launch(mk.push_history, dim=env.num_worlds, inputs=[self.state, action], outputs=[self.history], device=env.device)
        return action


class FixedNODEMPPI(LearnedMPPI):
    """The paper's Fixed NODE ablation in the loop: a Phase 1 model with z = g(e_0) held all episode."""

    name = "mppi-fixed"
    fixed = True


class OracleMPPI:
    """MPPI planning through the true simulator (wpcanode.mppi.OracleDynamics) with the scene's [mppi]
    settings and the task's reference over the horizon."""

    name = "mppi-oracle"
    capturable = True

    def __init__(self, env: QuadrotorEnv, task: Task, checkpoint: str | None = None):
        from .mppi import MPPI, OracleDynamics

        v = env.scene.vehicle
        if len(env.vehicles) != 1:
            raise ConfigError("--controller mppi-oracle: expected one vehicle for all worlds")
        self.env, self.task = env, task
        self.planner = MPPI(OracleDynamics(env), planner_config(env), env.num_worlds, v.action_low, v.action_high, [v.hover_thrust, 0.0, 0.0, 0.0],
                            env_offset=env.world_offset)

    def reset(self) -> None:
        self.planner.reset()

    def __call__(self) -> wp.array:
        self.task.write_horizon_reference(self.env.step_count, self.planner.reference)
        return self.planner.command(self.env.x, self.env.x, self.planner.reference)


class CascadedPID:
    """The classical cascaded position -> attitude -> body-rate controller (kernels/cascaded_pid.py),
    with the scene's [pid] gains."""

    name = "pid"
    capturable = True

    def __init__(self, env: QuadrotorEnv, task: Task, checkpoint: str | None = None):
        self.env, self.task = env, task
        g = env.scene.pid
        self.gains = pk.CascadedPIDGains()
        self.gains.position_kp = wp.vec3(*g.position_kp)
        self.gains.velocity_kp = wp.vec3(*g.velocity_kp)
        self.gains.velocity_ki = wp.vec3(*g.velocity_ki)
        self.gains.velocity_integral_limit = wp.vec3(*g.velocity_integral_limit)
        self.gains.speed_max = g.speed_max
        self.gains.attitude_kp = wp.vec3(*g.attitude_kp)
        self.gains.tilt_max = math.radians(g.tilt_max_deg)
        self.gains.yaw = 0.0
        self.integral = wp.zeros(env.num_worlds, dtype=wp.vec3, device=env.device)
        self.command = wp.zeros((env.num_worlds, 4), dtype=float, device=env.device)

    def reset(self) -> None:
        self.integral.zero_()

    def __call__(self) -> wp.array:
        """Command (E, 4) for the env's current state and the task's current reference (E, 12) =
        [p, v, a, jerk], which the caller writes (Task.write_reference) before each call."""
        env, reference = self.env, self.task.reference
        wp.launch(
            pk.cascaded_pid_command,
            dim=env.num_worlds,
            inputs=[env.params, env.vehicle, self.gains, env.dt, env.x, reference, env.status],
            outputs=[self.integral, self.command],
            device=env.device,
        )
        return self.command
