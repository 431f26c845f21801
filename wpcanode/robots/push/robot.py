"""The pushing robot behind the robot interface (wpcanode.robot.Robot): the paper's section VI planar
pushing platform, a box with a hidden internal weight pushed quasi-statically on mujoco-warp."""

from __future__ import annotations

import functools

import numpy as np
import torch

from ...core.config import ConfigError
from ...kernels.push.cost import COST_TERMS, REFERENCE_WIDTH, make_state_cost
from ...robot import BenchFacet, CommandFacet, ControlFacet, DataFacet, Layout, Robot, SimBaseline, StageCost, ViewFacet
from .conditions import SPEC_FORMS
from .env import ACTION_UNITS, LAYOUT, PushEnv, states
from .scene import TASKS, PushScene, load_scene


def goal_cost_torch(p, ref, config, obstacles=None):
    """kernels/push/cost.py goal_cost in torch: p (B, 2), ref (B, 2)."""
    c = config.cost["w_position"] * (ref[:, :2] - p).norm(dim=1)
    for o in obstacles if obstacles is not None else ():
        c = c + config.obstacle_lambda * torch.exp(-config.obstacle_kappa * ((p - o[:2]).norm(dim=1) - o[3]))
    return c


class PushRobot(Robot):
    name = "push"
    layout = LAYOUT
    model_blocks = ("position", "heading")  # the paper's [x, y, theta], theta as (cos, sin)
    tasks = TASKS
    default_scene = "push"

    def load_scene(self, name_or_path: str | None = None, overrides=()) -> PushScene:
        return load_scene(name_or_path or self.default_scene, overrides)

    def make_env(self, scene, num_worlds, context=None, device=None, max_steps=None, world_offset=0) -> PushEnv:
        return PushEnv(
            scene,
            num_worlds,
            condition=context or "centred",
            device=device,
            max_steps=max_steps,
            world_offset=world_offset,
        )

    def make_task(self, scene, name, num_worlds, device):
        from .tasks import Task

        return Task(scene, name, num_worlds, device)

    @functools.cache
    def stage_cost(self, layout: Layout) -> StageCost:
        block = layout.block("position")
        if block is None:
            raise ConfigError(f"state {list(layout.state)}: the pushing robot's MPPI cost needs the position block")
        p = block[0]

        def cost_torch(x, ref, config, obstacles=None):
            return goal_cost_torch(x[:, p : p + 2], ref, config, obstacles)

        return StageCost(make_state_cost(p), cost_torch, COST_TERMS, REFERENCE_WIDTH)

    def oracle_dynamics(self, env):
        from .oracle import PushOracle

        return PushOracle(env)

    def action_bounds(self, scene) -> tuple[np.ndarray, np.ndarray]:
        return scene.action_bounds()

    def nominal_action(self, scene) -> np.ndarray:
        """A push at the face's centre, straight, half the longest."""
        return np.array([0.5 * scene.primitive.u_len[1], 0.0, 0.0])


class PushCommands(CommandFacet):
    context_flag = "com"

    context_help = SPEC_FORMS

    default_context = "training"

    default_controller = "mppi-oracle"  # it replays K H pushes per step: a GPU's work (or small K, H)

    def demo(self, args, out) -> int:
        from .demo import run_demo

        return run_demo(self.robot, args, out)


class PushData(DataFacet):
    train_context = "train"

    default_train_config = "push"

    action_units = ACTION_UNITS

    def collect_bounds(self, scene) -> tuple[np.ndarray, np.ndarray]:
        return scene.collect_action_bounds()

    def plausible_ranges(self, scene) -> dict[str, tuple[float, float]]:
        """On the table (a box past table_half left it) give or take ten camera noise stds; the weight
        inside its cavity."""
        edge = scene.limits.table_half + 10 * scene.camera.position_noise
        return {"x": (-edge, edge), "y": (-edge, edge), "com_offset": (-scene.max_offset, scene.max_offset)}

    def describe(self, scene) -> dict:
        return {
            "physics_timestep_s": scene.model.timestep,
            "physics_steps_per_push": scene.push_steps + scene.settle_steps,
            "push_time_s": scene.primitive.push_time,
            "settle_time_s": scene.primitive.settle_time,
        }


class PushControl(ControlFacet):
    def reference_controllers(self) -> dict[str, type]:
        from .rma import PushRMAController

        return {"rma": PushRMAController}

    def policy_methods(self) -> dict:
        def make(scene, env, seed):
            from .rma import PushRMAMethod

            return PushRMAMethod(env, scene, seed)

        return {"rma": make}

    def fixed_node_context(self, scene) -> np.ndarray:
        """The paper's Fixed NODE: "the learned dynamics assuming the CoM is at the center of the box"."""
        return np.zeros(1)


class PushBench(BenchFacet):
    def bench_state(self, scene, num_worlds: int) -> np.ndarray:
        """Boxes at the table's centre, each in its own world: the nominal push moves them 2 cm a push."""
        return states(np.zeros((num_worlds, 2)), np.zeros(num_worlds))

    def sim_baseline(self, scene, num_worlds: int, device) -> SimBaseline:
        from .mujoco_reference import mujoco_c_baseline

        return mujoco_c_baseline(self.robot, scene, num_worlds)

    def substeps(self, scene) -> int:
        return scene.push_steps + scene.settle_steps


class PushView(ViewFacet):
    def draw_scene(self, ax, scene, context: str) -> None:
        from .render import draw_table

        draw_table(ax, scene)

    def heading(self, x: np.ndarray) -> np.ndarray:
        """The box's push direction (its +y axis)."""
        h = x[..., 2:4] / np.maximum(np.linalg.norm(x[..., 2:4], axis=-1, keepdims=True), 1e-9)
        return np.stack([-h[..., 1], h[..., 0]], axis=-1)

    def write_usd(self, path, rollout, scene, context: str):
        from .render import write_usd

        return write_usd(path, rollout, scene)


ROBOT = PushRobot(cli=PushCommands(), data=PushData(), control=PushControl(), bench=PushBench(), view=PushView())
__all__ = ["ROBOT", "PushRobot"]
