"""The generic MPPI controllers of any robot's E worlds: through a learned model (``LearnedMPPI``,
Phase 1 or Phase 2; ``FixedNODEMPPI``, the paper's Fixed NODE) or through the true simulator
(``OracleMPPI``). Each is built as ``Controller(env, task, checkpoint)`` and called once per control
step for the action (E, nu), a device array; the call is Warp launches only, so it can be captured."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..core.config import ConfigError
from ..core.controller import Controller
from ..kernels import mppi as mppi_kernels
from ..robot import get_robot

__all__ = ["CONTROLLERS", "CaDMMPPI", "FixedNODEMPPI", "LearnedMPPI", "MetaMPPI", "OracleMPPI"]


class LearnedMPPI(Controller):
    """MPPI with a trained context-aware model (``--model CKPT``): a Phase 1 checkpoint plans with the
    privileged latent z = g(e_k); a Phase 2 checkpoint with z~ = h(history), the (x, u) history kept on
    the device, carried mppi.latent_lead steps ahead along its trend where that is set (LatentLead), or
    with mppi.latent_estimate = fit the context fitted through f and g (ContextFit), or with handover h's
    led z~ in a settled context and the fit's from a change it detects (ContextFit.handover). The model's
    state is its blocks of the robot's observed state. Samples stay inside the action
    range the model was trained on (the checkpoint's). The rollouts run where the scene's
    mppi.rollouts says (auto: torch GEMMs on the CPU device, the fused Warp kernel on CUDA); the
    scene's per-task overrides for learned planners apply."""

    name = "mppi"
    fixed = False  # Fixed NODE: z = g(e) held for the whole episode (the robot's assumed e, or e_0)
    context = None  # the model.context a checkpoint must have (None: any)

    def __init__(self, env, task, checkpoint: str | None):
        from ..learning.checkpoint import load_checkpoint
        from .context_fit import ContextFit
        from .mppi import MPPI, TorchDynamics
        from .warp_dynamics import LatentLead, WarpAdaptiveModule, WarpEncoder, WarpStateNet, WarpTransitionEncoder

        if not checkpoint:
            raise ConfigError(f"--controller {self.name}: expected --model CKPT, a checkpoint from 'wpcanode train'")
        robot = get_robot(env.scene.robot)
        device = "cpu" if env.device.is_cpu else f"cuda:{env.device.ordinal}"
        self.model, meta = load_checkpoint(checkpoint, robot=robot, dt=env.dt, device=device)
        self.env, self.task, self.phase = env, task, meta["phase"]
        self.checkpoint, self.meta = checkpoint, meta
        self.explore = None  # set_exploration: planned action -> applied action
        context = self.model.config.context
        if self.fixed and (self.phase != 1 or self.model.end_to_end):
            raise ConfigError(
                f"--controller {self.name}: expected a Phase 1 two-phase checkpoint (Fixed NODE plans with g(e) of "
                f"the episode's start); --model {checkpoint} is phase {self.phase}, {context}"
            )
        if self.context is not None and context != self.context:
            raise ConfigError(
                f"--controller {self.name}: expected a {self.context} checkpoint (model.context = {self.context}); "
                f"--model {checkpoint} is {context}"
            )
        # z from the (x, u) history: Phase 2, or the end-to-end baselines' transition encoder
        self.from_history = self.phase == 2 or self.model.end_to_end
        robot_low, robot_high = robot.action_bounds(env.scene)
        low = np.maximum(meta.get("action_low") or robot_low, robot_low)  # the data's range, inside the robot's
        high = np.minimum(meta.get("action_high") or robot_high, robot_high)
        if low.shape != robot_low.shape or not np.all(low < high):
            raise ConfigError(
                f"--model {checkpoint}: action range {meta.get('action_low')} .. {meta.get('action_high')} does not "
                f"overlap the robot's {list(robot_low)} .. {list(robot_high)} in every action"
            )
        e = env.num_worlds
        config = env.scene.mppi.for_task(task.name, learned=True)
        stride = config.stride(env.dt)
        if stride != 1 and self.model.config.kind != "node":
            raise ConfigError(
                f"mppi.plan_dt = {config.plan_dt:g}: --model {checkpoint} is a discrete-time {self.model.config.kind} "
                f"model of the control step {env.dt:g} s; expected mppi.plan_dt = 0 or a node model"
            )
        self.horizon_trend = config.latent_lead_horizon > 0
        use_torch = config.rollouts == "torch" or (config.rollouts == "auto" and env.device.is_cpu)
        dynamics = None
        if not use_torch:
            try:
                dynamics = WarpStateNet(self.model, env.device, precision=config.precision)
            except ConfigError:  # no tile layout fits the device's shared memory
                if config.rollouts == "warp":
                    raise
                use_torch = True
        # torch rollouts, or z fitted through f and g (Phase 2, mppi.latent_estimate = fit or handover): not part of a
        # Warp graph
        fit = config.latent_estimate in ("fit", "handover") and self.phase == 2 and not self.model.end_to_end
        self.handover = fit and config.latent_estimate == "handover"
        self.capturable = not use_torch and not fit
        if fit:
            self.capture_refusal = (
                f"this planner's latent is fitted in torch (mppi.latent_estimate = {config.latent_estimate}); "
                "expected --set mppi.latent_estimate=module (and mppi.rollouts=warp) to capture the control step"
            )
        elif use_torch:
            self.capture_refusal = (
                "this controller's rollouts run in torch (mppi.rollouts = auto on the CPU device, or torch); "
                "expected --set mppi.rollouts=warp to capture the control step"
            )
        dynamics = dynamics or TorchDynamics(self.model, env.device)
        self.planner = MPPI(
            dynamics,
            config,
            robot.stage_cost(self.model.layout),
            e,
            low,
            high,
            robot.nominal_action(env.scene),
            obstacles=task.obstacles,
            env_offset=env.world_offset,
            stride=stride,
        )
        self.columns = wp.array(self.model.layout.columns_in(robot.layout), dtype=wp.int32, device=env.device)
        self.state = wp.zeros((e, self.model.nx), dtype=float, device=env.device)
        if self.from_history:
            self.adaptive = (WarpTransitionEncoder if self.model.end_to_end else WarpAdaptiveModule)(
                self.model, e, env.device
            )
            self.history = wp.zeros(
                (e, self.model.config.history, self.model.nx + self.model.nu), dtype=float, device=env.device
            )
            self.lead = None
            self.fit = None
            if fit:
                self.fit = ContextFit(
                    self.model,
                    e,
                    config.latent_fit_gamma,
                    env.device,
                    config.latent_fit_order,
                    config.latent_fit_window,
                )
            # the adaptive module's z~ (not the baselines' encoders): led, and its trend along the horizon
            if (config.latent_lead or config.latent_lead_horizon) and self.phase == 2:
                self.lead = LatentLead(
                    config.latent_lead,
                    config.latent_lead_window,
                    self.model.config.history,
                    e,
                    self.model.nz,
                    env.device,
                )
        else:
            self.encoder = WarpEncoder(self.model, e, env.device)
            self.fixed_z = wp.zeros((e, self.model.nz), dtype=float, device=env.device)
            assumed = robot.control.fixed_node_context(env.scene)  # the robot's assumed e, or None: e_0 at reset
            self.assumed_e = None
            if assumed is not None:
                rows = np.tile(np.asarray(assumed, np.float32), (e, 1))
                self.assumed_e = wp.array(rows, dtype=float, device=env.device)

    def reset(self) -> None:
        """After the env's reset: a new history (Phase 2), or the episode's fixed latent (Fixed NODE)."""
        self.planner.reset()
        if self.from_history:  # as in training (training.history_windows): the training means (zeros after
            # normalisation), or for a transition encoder the first state with the mean action (no motion)
            m, u_mean = self.model.config.history, self.model.u_mean.cpu().numpy()
            x = self.observe().numpy() if self.model.end_to_end else self.model.x_mean.cpu().numpy()[None]
            rows = np.concatenate([np.broadcast_to(x, (self.env.num_worlds, x.shape[-1])),
                                   np.tile(u_mean, (self.env.num_worlds, 1))], axis=1)  # fmt: skip
            self.history.assign(np.ascontiguousarray(np.repeat(rows[:, None], m, axis=1)))
            if self.lead is not None:
                self.lead.reset()
            if self.fit is not None:
                self.fit.reset()
        elif self.fixed:
            e = self.env.privileged if self.assumed_e is None else self.assumed_e
            wp.copy(self.fixed_z, self.encoder.encode(e))

    def observe(self) -> wp.array:
        """The env's observed state in the model's layout, into ``self.state``."""
        wp.launch(
            mppi_kernels.gather_columns,
            dim=self.state.shape,
            inputs=[self.columns, self.env.x],
            outputs=[self.state],
            device=self.env.device,
        )
        return self.state

    # -- what online learning uses (wpcanode.learning.online): model, env, phase, checkpoint, meta, planner and these
    def planned(self) -> tuple[wp.array, wp.array]:
        """The model state (E, nx) and the latent (E, nz) the last call planned from."""
        return self.state, self.z

    def set_exploration(self, explore) -> None:
        """``explore(planned action) -> applied action`` after every plan (None: the planned one), also into the
        history: online learning's epsilon-random actions."""
        self.explore = explore

    def sample_fan(self, world: int, warm_start: np.ndarray, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The viewer's picture of the last call for environment ``world``: ``count`` of its K samples (evenly
        spaced in sample index: the samples are independent draws), each as the model state path it was scored
        on (from the state it planned from, its actions the warm start ``warm_start`` (H, nu), an array or a tensor
        on the planner's device, plus its noise,
        clamped), their costs, and the chosen plan (the call's updated sequence) rolled out the same way.
        Returns (paths (F, H + 1, nx), costs (F,), plan (H + 1, nx)) of the model's state layout."""
        import torch

        from .mppi import held_actions, rollout_states

        p, t = self.planner, wp.to_torch
        k = p.cost.shape[1]
        pick = torch.as_tensor(np.unique(np.linspace(0, k - 1, min(count, k)).round().astype(np.int64)))
        pick = pick.to(t(p.noise).device)
        start = torch.as_tensor(warm_start, dtype=torch.float32, device=pick.device)
        u = torch.minimum(torch.maximum(start + t(p.noise)[world, pick], t(p.u_low)), t(p.u_high))
        u = held_actions(torch.cat([u, t(p.updated)[world][None]])[None], p.ramp)  # (1, F + 1, H, nu): samples, plan
        x, z = t(self.state)[world : world + 1], t(self.z)[world : world + 1]
        rate = t(p.z_rate)[world : world + 1] if p.z_rate is not None else None
        with torch.inference_mode():
            rolled = rollout_states(self.model, x, z, u, rate, p.z_steps, None, p.stride)
            states = [x.expand(u.shape[1], -1)] + [xs for _, xs in rolled]
        paths = torch.stack(states, dim=1).cpu().numpy()  # (F + 1, H + 1, nx)
        return paths[:-1], t(p.cost)[world, pick].cpu().numpy(), paths[-1]

    def witness(self, action: wp.array) -> None:
        """Before the episode (evaluate's pre-roll): another controller acted; a Phase 2 planner takes
        the observed (x, action) into its history as if it had acted itself."""
        if self.from_history:
            wp.launch(
                mppi_kernels.push_history,
                dim=self.env.num_worlds,
                inputs=[self.observe(), action],
                outputs=[self.history],
                device=self.env.device,
            )
            if self.lead is not None:
                self.lead.pushed(call=False)
            if self.fit is not None:
                self.fit.pushed()

    def estimate(self) -> wp.array:
        """A history-based planner's latent from its history and ``self.state``, before any lead: h's z~ (or a
        baseline's encoder), or where mppi.latent_estimate = fit the context fitted through f and g (ContextFit), or
        with handover the one of the two ContextFit.handover takes."""
        z = self.adaptive.adapt(self.history, self.state)
        if self.fit is None:
            return z
        self.z_module, self.z_fit = z, self.fit(self.history, self.state, z)
        return self.fit.handover(z, self.z_fit) if self.handover else self.z_fit

    def __call__(self) -> wp.array:
        """State, latent, horizon reference, MPPI, history: Warp launches only (capturable) unless the latent is
        fitted."""
        env = self.env
        self.observe()
        if self.from_history:
            z = self.estimate()
            if self.lead is not None:  # with the handover the lead follows h's z~ alone
                z = self.fit.handover(self.lead.lead(self.z_module), self.z_fit) if self.handover else self.lead.lead(z)
        else:
            z = self.fixed_z if self.fixed else self.encoder.encode(env.privileged)
        self.task.write_horizon_reference(env.step_count, self.planner.reference, self.planner.stride)
        self.z = z
        rate = self.lead.rate if self.from_history and self.lead is not None and self.horizon_trend else None
        action = self.planner.command(self.state, z, self.planner.reference, rate)
        if self.explore is not None:  # online learning: epsilon-random actions, also into the history
            action = self.explore(action)
        if self.from_history:
            wp.launch(
                mppi_kernels.push_history,
                dim=env.num_worlds,
                inputs=[self.state, action],
                outputs=[self.history],
                device=env.device,
            )
            if self.lead is not None:
                self.lead.pushed(call=True)
            if self.fit is not None:
                self.fit.pushed()
        return action


class FixedNODEMPPI(LearnedMPPI):
    """The paper's Fixed NODE ablation in the loop: a Phase 1 model with z = g(e) held all episode, e
    the robot's assumed context (Robot.control.fixed_node_context) or, where it has none, e_0 of the episode."""

    name = "mppi-fixed"
    fixed = True


class CaDMMPPI(LearnedMPPI):
    """The CaDM baseline (Lee et al. 2020) in the loop: a checkpoint of model.context = cadm, z from
    its transition encoder over the last transitions, planned by the same MPPI as Ours."""

    name = "cadm"
    context = "cadm"


class MetaMPPI(LearnedMPPI):
    """The meta-learning (variational context) baseline in the loop: a checkpoint of model.context =
    meta, z the posterior mean from its transition encoder, planned by the same MPPI as Ours."""

    name = "meta"
    context = "meta"


class OracleMPPI(Controller):
    """MPPI planning through the true simulator (the robot's oracle dynamics) with the scene's [mppi]
    settings (and its per-task overrides for oracle planners) and the task's reference over the horizon."""

    name = "mppi-oracle"
    capturable = True

    def __init__(self, env, task, checkpoint: str | None = None):
        from .mppi import MPPI

        robot = get_robot(env.scene.robot)
        self.env, self.task, self.robot = env, task, robot
        low, high = robot.action_bounds(env.scene)
        config = env.scene.mppi.for_task(task.name, learned=False)
        stride = config.stride(env.dt)
        if stride != round(stride) or stride < 1:  # (MPPIConfig.stride rounds whole ratios)
            raise ConfigError(
                f"mppi.plan_dt = {config.plan_dt:g}: the oracle planner holds each action for whole control steps of "
                f"the simulator ({env.dt:g} s); expected a multiple of it"
            )
        self.planner = MPPI(
            robot.oracle_dynamics(env),
            config,
            robot.stage_cost(robot.layout),
            env.num_worlds,
            low,
            high,
            robot.nominal_action(env.scene),
            obstacles=task.obstacles,
            env_offset=env.world_offset,
            stride=stride,
        )

    def reset(self) -> None:
        self.planner.reset()

    def __call__(self) -> wp.array:
        self.task.write_horizon_reference(self.env.step_count, self.planner.reference, self.planner.stride)
        return self.planner.command(self.env.x, self.env.privileged, self.planner.reference)


CONTROLLERS = {
    "mppi-oracle": OracleMPPI,
    "mppi": LearnedMPPI,
    "mppi-fixed": FixedNODEMPPI,
    "cadm": CaDMMPPI,
    "meta": MetaMPPI,
}
