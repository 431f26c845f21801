"""The rolling robot behind the robot interface (wpcanode.robot.Robot): the paper's section VI mobile
robot, a Sphero BOLT on a pool table with paper patches."""

from __future__ import annotations

import functools

import numpy as np
import torch
import warp as wp

from ...core.config import ConfigError
from ...kernels.sphero.cost import COST_TERMS, REFERENCE_WIDTH, make_state_cost
from ...robot import BenchFacet, CommandFacet, DataFacet, Layout, Robot, Shapes, SimBaseline, StageCost, ViewFacet
from .env import ACTION_UNITS, LAYOUT, SpheroEnv, states
from .floors import MU_MAX, SPEC_FORMS, parse_floor
from .scene import TASKS, SpheroScene, load_scene


def rolling_cost_torch(p, heading, v, ref, config, obstacles=None):
    """kernels/sphero/cost.py rolling_cost in torch: p, heading, v (B, 2), ref (B, 6)."""
    w = config.cost
    d = ref[:, :2] - p
    dist2 = (d * d).sum(1)
    pursuit = ref[:, 5] > 0.5
    h_ref = torch.where(pursuit[:, None], d / dist2.clamp_min(1e-12).sqrt()[:, None], ref[:, 3:5])
    fade = torch.where(pursuit, dist2 / (dist2 + w["heading_radius"] ** 2 + 1e-12), torch.ones_like(dist2))
    dv = v.norm(dim=1) - ref[:, 2]
    c = w["w_position"] * dist2 + w["w_heading"] * fade * ((heading - h_ref) ** 2).sum(1) + w["w_speed"] * dv * dv
    for o in obstacles if obstacles is not None else ():
        c = c + config.obstacle_lambda * torch.exp(-config.obstacle_kappa * ((p - o[:2]).norm(dim=1) - o[3]))
    return c


class SpheroRobot(Robot):
    name = "sphero"
    layout = LAYOUT
    model_blocks = ("position", "heading", "velocity")  # the paper's [x, y, dx, dy, x_dot, y_dot]
    tasks = TASKS
    default_scene = "sphero"

    def load_scene(self, name_or_path: str | None = None, overrides=()) -> SpheroScene:
        return load_scene(name_or_path or self.default_scene, overrides)

    def make_env(self, scene, num_worlds, context=None, device=None, max_steps=None, world_offset=0) -> SpheroEnv:
        return SpheroEnv(
            scene, num_worlds, floor=context or "cloth", device=device, max_steps=max_steps, world_offset=world_offset
        )

    def make_task(self, scene, name, num_worlds, device):
        from .tasks import Task

        return Task(scene, name, num_worlds, device)

    @functools.cache
    def stage_cost(self, layout: Layout) -> StageCost:
        blocks = [layout.block(k) for k in ("position", "heading", "velocity")]
        if None in blocks:
            raise ConfigError(
                f"state {list(layout.state)}: the rolling robot's MPPI cost needs the position, heading and velocity "
                "blocks"
            )
        (p, _), (h, _), (v, _) = blocks

        def cost_torch(x, ref, config, obstacles=None):
            return rolling_cost_torch(x[:, p : p + 2], x[:, h : h + 2], x[:, v : v + 2], ref, config, obstacles)

        return StageCost(make_state_cost(p, h, v), cost_torch, COST_TERMS, REFERENCE_WIDTH)

    def oracle_dynamics(self, env):
        from .oracle import oracle_dynamics

        return oracle_dynamics(env)

    def action_bounds(self, scene) -> tuple[np.ndarray, np.ndarray]:
        return scene.action_bounds()

    def nominal_action(self, scene) -> np.ndarray:
        return np.zeros(2)


class SpheroCommands(CommandFacet):
    context_flag = "floor"

    context_help = SPEC_FORMS

    default_context = "layout1"

    default_controller = "mppi-oracle"

    def demo(self, args, out) -> int:
        from .demo import run_demo

        return run_demo(self.robot, args, out)


class SpheroData(DataFacet):
    train_context = "train"

    default_train_config = "sphero"

    action_units = ACTION_UNITS

    def collect_bounds(self, scene) -> tuple[np.ndarray, np.ndarray]:
        return scene.collect_action_bounds()

    def plausible_ranges(self, scene) -> dict[str, tuple[float, float]]:
        """On the table (inside its rails) give or take ten camera noise stds; speeds within 10x the
        largest forward command; a relative friction in (0, MU_MAX]."""
        f, noise = scene.floor, 10 * scene.simulation.position_noise
        speed = 10 * scene.sphero.forward_max
        ranges = {"x": (-f.length / 2 - noise, f.length / 2 + noise), "y": (-f.width / 2 - noise, f.width / 2 + noise)}
        return ranges | {"vx": (-speed, speed), "vy": (-speed, speed), "friction": (0.0, MU_MAX)}

    def describe(self, scene) -> dict:
        s = scene.simulation
        return {"camera_hz": 1.0 / s.frame_dt, "control_hz": 1.0 / scene.dt, "substeps": s.frames * s.substeps}


class SpheroBench(BenchFacet):
    def bench_state(self, scene, num_worlds: int) -> np.ndarray:
        """Spread along the table, heading along it: at bench sim's nominal action (rest) they stay put."""
        x = np.linspace(-0.5, 0.5, num_worlds)
        return states(np.stack([x, np.zeros(num_worlds)], axis=1), np.zeros(num_worlds))

    def sim_baseline(self, scene, num_worlds: int, device) -> SimBaseline:
        device = torch.device(wp.device_to_torch(device))
        from .torch_reference import TorchSphero

        sim = TorchSphero(scene, parse_floor("cloth", scene).floors[0], device=device)
        x = torch.tensor(self.bench_state(scene, num_worlds), device=device)
        state = [x[:, :2].clone(), x[:, 4:6].clone(), torch.atan2(x[:, 3], x[:, 2])]
        cmd = torch.zeros(num_worlds, 2, device=device)

        def step():
            state[:] = sim.step(*state, cmd)

        sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
        return SimBaseline(
            "torch", "the rolling robot's plain torch step (its torch_reference), eager, same device", step, sync
        )

    def substeps(self, scene) -> int:
        return scene.simulation.frames * scene.simulation.substeps


class SpheroView(ViewFacet):
    def draw_scene(self, ax, scene, context: str) -> None:
        from .render import draw_floor

        draw_floor(ax, scene, context)

    def heading(self, x: np.ndarray) -> np.ndarray:
        return x[..., 2:4] / np.maximum(np.linalg.norm(x[..., 2:4], axis=-1, keepdims=True), 1e-9)

    def write_usd(self, path, rollout, scene, context: str):
        from .render import write_usd

        return write_usd(path, rollout, scene, context)

    def lift(self, scene, positions: np.ndarray) -> np.ndarray:
        """The sphere's centre, one radius above the table."""
        return np.concatenate([positions, np.full((*positions.shape[:-1], 1), scene.sphero.radius)], axis=-1)

    def scene_shapes(self, scene, context: str, task: str) -> dict[str, Shapes]:
        """The table (cloth, or paper for a paper floor) and the context's paper patches."""
        from .floors import parse_floor
        from .render import CLOTH, PAPER

        f = scene.floor
        shapes = {"table": Shapes("box", np.array([[0.0, 0.0, -0.005]]), np.array([f.length / 2, f.width / 2, 0.005]),
                                  colors=_rgb(PAPER if context == "paper" else CLOTH))}  # fmt: skip
        patches = np.asarray(parse_floor(context, scene).floors[0].patches, np.float32).reshape(-1, 5)
        if len(patches):
            centres = np.c_[
                (patches[:, 0] + patches[:, 2]) / 2, (patches[:, 1] + patches[:, 3]) / 2, np.full(len(patches), 0.0005)
            ]
            halves = np.c_[
                (patches[:, 2] - patches[:, 0]) / 2, (patches[:, 3] - patches[:, 1]) / 2, np.full(len(patches), 0.0005)
            ]
            shapes["patches"] = Shapes("box", centres, halves, colors=_rgb(PAPER))
        return shapes

    def body_shapes(self, scene, x: np.ndarray, e: np.ndarray, u: np.ndarray | None = None) -> dict[str, Shapes]:
        """The sphere and a small cube on the side it heads to."""
        r = scene.sphero.radius
        centre = self.lift(scene, x[:, 0:2])
        nose = centre + np.c_[0.8 * r * self.heading(x), np.zeros(len(x))]
        return {
            "body": Shapes("ellipsoid", centre, np.full(3, r), colors=(70, 110, 200)),
            "heading": Shapes("box", nose, np.full(3, 0.25 * r), colors=(240, 240, 240)),
        }


def _rgb(hex_colour: str) -> tuple[int, int, int]:
    return tuple(int(hex_colour[i : i + 2], 16) for i in (1, 3, 5))


ROBOT = SpheroRobot(cli=SpheroCommands(), data=SpheroData(), bench=SpheroBench(), view=SpheroView())
__all__ = ["ROBOT", "SpheroRobot"]
