"""The quadrotor behind the robot interface (wpcanode.robot.Robot): the paper's section V platform."""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
import warp as wp

from ...core.config import ConfigError
from ...kernels.quadrotor.cost import COST_TERMS, REFERENCE_WIDTH, make_state_cost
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
from .env import ACTION_UNITS, LAYOUT, QuadrotorEnv, rest_states
from .scene import TASKS, QuadrotorScene, load_scene
from .winds import SPEC_FORMS


def pose_cost_torch(p, v, q, ref, config, obstacles=None):
    """kernels/quadrotor/cost.py pose_cost in torch: p, v (B, 3), q (B, 4), ref (B, 10) [p, v, q]."""
    w = config.cost
    c = w["w_position"] * ((p - ref[:, :3]) ** 2).sum(1) + w["w_attitude"] * (1 - (q * ref[:, 6:10]).sum(1) ** 2)
    if w["w_velocity"]:  # (a term of weight 0 is not computed)
        c = c + w["w_velocity"] * ((v - ref[:, 3:6]) ** 2).sum(1)
    for o in obstacles if obstacles is not None else ():
        c = c + config.obstacle_lambda * torch.exp(-config.obstacle_kappa * ((p - o[:3]).norm(dim=1) - o[3]))
    return c


class QuadrotorRobot(Robot):
    name = "quadrotor"
    layout = LAYOUT
    model_blocks = ("position", "velocity", "quaternion")  # the paper's [p, v, q]
    tasks = TASKS
    default_scene = "quadrotor"
    # the demo's K = 128 on 2 CPU cores: at H = 20 the shipped Phase 2 loses one start per goal cell (an
    # oscillation that grows), at H = 30 none of 32 per cell (docs/mppi.md, "The planning horizon")

    def load_scene(self, name_or_path: str | None = None, overrides=(), vehicle: str | None = None) -> QuadrotorScene:
        """scenes/quadrotor/<name>.toml; ``vehicle`` a name in scenes/quadrotor/vehicles or a path."""
        return load_scene(name_or_path or self.default_scene, vehicle, list(overrides))

    def make_env(self, scene, num_worlds, context=None, device=None, max_steps=None, world_offset=0) -> QuadrotorEnv:
        return QuadrotorEnv(
            scene, num_worlds, wind=context or "none", device=device, max_steps=max_steps, world_offset=world_offset
        )

    def make_task(self, scene, name, num_worlds, device):
        from .tasks import Task

        return Task(scene, name, num_worlds, device)

    @functools.cache
    def stage_cost(self, layout: Layout) -> StageCost:
        blocks = [layout.block(k) for k in ("position", "velocity", "quaternion")]
        if None in blocks:
            raise ConfigError(
                f"state {list(layout.state)}: the quadrotor's MPPI cost needs the position, velocity and quaternion "
                "blocks"
            )
        (p, _), (v, _), (q, _) = blocks

        def cost_torch(x, ref, config, obstacles=None):
            return pose_cost_torch(x[:, p : p + 3], x[:, v : v + 3], x[:, q : q + 4], ref, config, obstacles)

        return StageCost(
            make_state_cost(p, v, q), cost_torch, COST_TERMS, REFERENCE_WIDTH, (p, p + 1, p + 2), (0, 1, 2)
        )

    def oracle_dynamics(self, env):
        from .oracle import oracle_dynamics

        return oracle_dynamics(env)

    def action_bounds(self, scene) -> tuple[np.ndarray, np.ndarray]:
        return np.array(scene.vehicle.action_low), np.array(scene.vehicle.action_high)

    def nominal_action(self, scene) -> np.ndarray:
        return np.array([scene.vehicle.hover_thrust, 0.0, 0.0, 0.0])


class QuadrotorCommands(CommandFacet):
    context_flag = "wind"

    context_help = SPEC_FORMS

    default_context = "sinusoid"

    default_controller = "pid"

    demo_horizon = 30

    scene_options = (("vehicle", "vehicle name in scenes/quadrotor/vehicles or a .toml path (default: the scene's)"),)

    def add_commands(self, subparsers, scene_args) -> dict:
        from .cli import add_commands

        return add_commands(subparsers, scene_args)

    def demo(self, args, out) -> int:
        from .demo import run_demo

        return run_demo(self.robot, args, out)


class QuadrotorData(DataFacet):
    train_context = "train"

    default_train_config = "quadrotor"

    action_units = ACTION_UNITS

    def collect_bounds(self, scene) -> tuple[np.ndarray, np.ndarray]:
        return scene.collect_action_bounds()

    def plausible_ranges(self, scene) -> dict[str, tuple[float, float]]:
        """Inside the arena (a world is terminated past position_limit); a wind force of at most twice the
        rotors' full thrust (no vehicle flies in more); the speed that thrust and wind reach across the
        arena, sqrt(2 a 2L); body rates within 10x the largest rate command."""
        v, limit = scene.vehicle, scene.simulation.position_limit
        thrust = v.action_high[0]
        accel = 3 * thrust / v.mass + v.gravity  # the rotors' thrust and a wind of twice it, plus gravity
        speed = math.sqrt(4 * accel * limit)
        rate = 10 * max(abs(r) for r in (*v.action_low[1:], *v.action_high[1:]))
        ranges = {f"p{a}": (-limit, limit) for a in "xyz"} | {f"v{a}": (-speed, speed) for a in "xyz"}
        ranges |= {f"rate_{a}": (-rate, rate) for a in "xyz"} | {f"wind_f{a}": (-2 * thrust, 2 * thrust) for a in "xyz"}
        return ranges

    def describe(self, scene) -> dict:
        return {"vehicle": scene.vehicle.name, "substeps": scene.simulation.substeps}


class QuadrotorControl(ControlFacet):
    def reference_controllers(self) -> dict[str, type]:
        from .datt import DATTController, RMAController
        from .pid import CascadedPID

        return {"pid": CascadedPID, "datt": DATTController, "rma": RMAController}

    def policy_methods(self) -> dict:
        def method(name):
            def make(scene, env, seed):
                from . import datt

                tasks = [self.robot.make_task(scene, task, env.num_worlds, env.device) for task in self.robot.tasks]
                return getattr(datt, name)(env, tasks, seed=seed)

            return make

        return {"datt": method("DATTMethod"), "rma": method("RMAMethod")}

    def hold_controller(self, env, starts: np.ndarray):
        """The cascaded PID hovering at each start position (a real vehicle after take-off)."""
        from .pid import CascadedPID
        from .tasks import Task

        hold = Task(env.scene, "goal", env.num_worlds, env.device)
        hold.set_centre(np.asarray(starts)[:, :3])
        pid = CascadedPID(env, hold)

        def command() -> wp.array:
            hold.write_reference(env.step_count)
            return pid()

        return command


class QuadrotorBench(BenchFacet):
    def bench_state(self, scene, num_worlds: int) -> np.ndarray:
        return rest_states(num_worlds)

    def sim_baseline(self, scene, num_worlds: int, device) -> SimBaseline:
        device = torch.device(wp.device_to_torch(device))
        from .torch_reference import TorchQuadrotor

        v = scene.vehicle
        sim = TorchQuadrotor(v, scene.simulation.dt, scene.simulation.substeps, device=device)
        x = torch.zeros(num_worlds, 10, device=device)
        x[:, 9] = 1.0
        state = [
            x,
            torch.zeros(num_worlds, 3, device=device),
            torch.full((num_worlds, 4), v.motor_speed(v.hover_thrust), device=device),
            torch.zeros(num_worlds, 3, device=device),
        ]
        cmd = torch.zeros(num_worlds, 4, device=device)
        cmd[:, 0] = v.hover_thrust
        wind = torch.zeros(num_worlds, 3, device=device)

        def step():
            state[:] = sim.step(*state, cmd, wind)

        sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        return SimBaseline(
            "torch", "the quadrotor's plain torch step (its torch_reference), eager, same device", step, sync
        )

    def substeps(self, scene) -> int:
        return scene.simulation.substeps


class QuadrotorView(ViewFacet):
    def draw_scene(self, ax, scene, context: str) -> None:
        """The scene's obstacles from above: each sphere (solid) and what the planners keep the
        vehicle's centre out of (dashed: the sphere grown by the vehicle's radius)."""
        from matplotlib.patches import Circle

        for x, y, _z, r in scene.task.obstacles:
            ax.add_patch(Circle((x, y), r, color="0.3", alpha=0.6, zorder=4))
            ax.add_patch(Circle((x, y), r + scene.task.vehicle_radius, fill=False, ls="--", ec="0.5", lw=0.8, zorder=4))

    def heading(self, x: np.ndarray) -> np.ndarray:
        """The body x axis projected on the xy plane (from the quaternion)."""
        qx, qy, qz, qw = (x[..., 6 + i] for i in range(4))
        h = np.stack([1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy + qw * qz)], axis=-1)
        return h / np.maximum(np.linalg.norm(h, axis=-1, keepdims=True), 1e-9)

    def write_usd(self, path, rollout, scene, context: str):
        from .render import write_usd

        return write_usd(path, rollout, scene.vehicle)

    def scene_shapes(self, scene, context: str, task: str) -> dict[str, Shapes]:
        """The task's obstacle spheres."""
        spheres = np.asarray(scene.task.obstacles, np.float32).reshape(-1, 4)
        if not len(spheres):
            return {}
        return {
            "obstacles": Shapes("ellipsoid", spheres[:, :3], np.repeat(spheres[:, 3:], 3, axis=1), colors=(90, 90, 90))
        }

    def body_shapes(self, scene, x: np.ndarray, e: np.ndarray, u: np.ndarray | None = None) -> dict[str, Shapes]:
        """The body (a flat box) and its four rotor discs, turned by the attitude quaternion."""
        v = scene.vehicle
        arm, p, q = v.arm_length, x[:, 0:3], x[:, 6:10]
        rotors = v.motor_positions() + np.array([0.0, 0.0, 0.1 * arm])  # (4, 3) body frame
        from .torch_reference import quat_rotate

        turned = quat_rotate(torch.from_numpy(np.asarray(q, np.float64))[:, None], torch.from_numpy(rotors)[None])
        centres = p[:, None] + turned.numpy()  # (E, 4, 3)
        quats = np.repeat(q, 4, axis=0)
        return {
            "body": Shapes("box", p, np.array([0.3 * arm, 0.3 * arm, 0.075 * arm]), q, (60, 60, 70)),
            "rotors": Shapes(
                "cylinder",
                centres.reshape(-1, 3),
                np.array([0.45 * arm, 0.45 * arm, 0.01 * arm]),
                quats,
                (200, 120, 40),
            ),  # fmt: skip
        }

    def context_arrows(self, scene, x: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The wind force on each vehicle, 0.5 m per its weight (m g)."""
        v = scene.vehicle
        return x[:, 0:3], e[:, 0:3] * (0.5 / (v.mass * v.gravity))


ROBOT = QuadrotorRobot(
    cli=QuadrotorCommands(),
    data=QuadrotorData(),
    control=QuadrotorControl(),
    bench=QuadrotorBench(),
    view=QuadrotorView(),
)
__all__ = ["ROBOT", "QuadrotorRobot"]
