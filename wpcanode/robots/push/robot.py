"""The pushing robot behind the robot interface (wpcanode.robot.Robot): the paper's section VI planar
pushing platform, a box with a hidden internal weight pushed quasi-statically on mujoco-warp."""

from __future__ import annotations

import functools

import numpy as np
import torch

from ...core.config import ConfigError
from ...kernels.push.cost import COST_TERMS, REFERENCE_WIDTH, make_state_cost
from ...robot import (
    BenchFacet,
    CommandFacet,
    ControlFacet,
    DataFacet,
    Layout,
    Robot,
    Shapes,
    SimBaseline,
    StageCost,
    ViewFacet,
)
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
        from .conditions import parse_condition
        from .render import write_usd

        return write_usd(path, rollout, scene, parse_condition(context, scene).config.across / 100.0)

    def lift(self, scene, positions: np.ndarray) -> np.ndarray:
        """The box centre at its half height."""
        return np.concatenate([positions, np.full((*positions.shape[:-1], 1), scene.model.half_size[2])], axis=-1)

    def scene_shapes(self, scene, context: str, task: str) -> dict[str, Shapes]:
        """The table, the goal and, in the obstacle task, the post."""
        t = scene.task
        shapes = {
            "table": Shapes("box", np.array([[0.0, 0.0, -0.005]]), np.array([1.0, 1.0, 0.005]), colors=(140, 107, 77)),
            "goal": Shapes(
                "cylinder",
                np.array([[t.goal[0], t.goal[1], 0.001]]),
                np.array([0.01, 0.01, 0.001]),
                colors=(230, 50, 50),
            ),  # fmt: skip
        }
        if task == "obstacle":
            x, y, r = t.obstacle
            shapes["obstacle"] = Shapes(
                "cylinder", np.array([[x, y, 0.05]]), np.array([r, r, 0.05]), colors=(80, 80, 80)
            )
        return shapes

    def drawn_context(self, env) -> np.ndarray:
        """(E, 2) where the weight is: along the box's long axis (e) and across it (the condition's, outside e)."""
        return np.concatenate([env.privileged.numpy(), env.weight_across.numpy()[:, None]], axis=1)

    def body_shapes(self, scene, x: np.ndarray, e: np.ndarray, u: np.ndarray | None = None) -> dict[str, Shapes]:
        """The box, inside it the weight at e's offset along the box's long axis (and e[:, 1] across it where given:
        drawn_context), and with an action the pusher where that push starts (kernels/push/world.py plan_push: u_loc
        along the face, gap in front of it, tilted u_angle from its normal)."""
        m, p = scene.model, scene.primitive
        centre = self.lift(scene, x[:, 0:2])
        h = x[:, 2:4] / np.maximum(np.linalg.norm(x[:, 2:4], axis=-1, keepdims=True), 1e-9)
        half = 0.5 * np.arctan2(h[:, 1], h[:, 0])
        quats = np.stack([np.zeros_like(half), np.zeros_like(half), np.sin(half), np.cos(half)], axis=-1)
        across = e[:, 1] if e.shape[1] > 1 else np.zeros(len(x))  # along the box's y: the heading turned a quarter
        weight = centre + np.stack(
            [h[:, 0] * e[:, 0] - h[:, 1] * across, h[:, 1] * e[:, 0] + h[:, 0] * across, np.zeros(len(x))], axis=-1
        )
        shapes = {
            "box": Shapes("box", centre, np.asarray(m.half_size), quats, (204, 166, 102)),
            "weight": Shapes("box", weight, np.array([m.weight_half_length, 0.02, 0.015]), quats, (100, 100, 115)),
        }
        if u is not None:
            along = np.sin(u[:, 1]), np.cos(u[:, 1])  # the push direction in the box frame (face normal +y)
            bx = u[:, 2] - p.gap / along[1] * along[0]
            by = -m.half_size[1] - m.pusher_radius - p.gap
            start = np.stack([h[:, 0] * bx - h[:, 1] * by, h[:, 1] * bx + h[:, 0] * by], axis=-1) + x[:, 0:2]
            shapes["pusher"] = Shapes("cylinder", np.c_[start, np.full(len(x), m.pusher_height)],
                                      np.array([m.pusher_radius, m.pusher_radius, m.pusher_height]),
                                      colors=(60, 60, 200))  # fmt: skip
        return shapes


ROBOT = PushRobot(cli=PushCommands(), data=PushData(), control=PushControl(), bench=PushBench(), view=PushView())
__all__ = ["ROBOT", "PushRobot"]
