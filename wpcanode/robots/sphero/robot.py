"""The rolling robot behind the robot interface (wpcanode.robot.Robot): the paper's section VI mobile
robot, a Sphero BOLT on a pool table with paper patches."""

from __future__ import annotations

import functools

import numpy as np
import torch
import warp as wp

from ...core.config import ConfigError
from ...kernels.sphero.cost import COST_TERMS, REFERENCE_WIDTH, make_state_cost
from ...robot import BenchFacet, CommandFacet, DataFacet, Layout, Robot, SimBaseline, StageCost, ViewFacet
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


ROBOT = SpheroRobot(cli=SpheroCommands(), data=SpheroData(), bench=SpheroBench(), view=SpheroView())
__all__ = ["ROBOT", "SpheroRobot"]
