"""The rolling robot's scene: the robot and its hidden controller, the floor and its patch layouts,
the camera, the tasks, MPPI and data collection, from scenes/sphero/*.toml."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ...core.config import (
    ConfigError,
    apply_overrides,
    check,
    from_dict,
    load_toml,
    non_negative,
    positive,
    unit_interval,
)
from ...kernels.sphero.cost import COST_TERMS
from ...planning.mppi import MPPIConfig, mppi_config
from ...robot import resolve_file

TASKS = ("goal", "circle", "triangle")


@dataclass(frozen=True)
class RobotConfig:
    radius: float = field(metadata=check(positive, "m"))
    speed_gain: float = field(metadata=check(positive, "1/s"))
    accel_max: float = field(metadata=check(positive, "m/s^2"))
    heading_gain: float = field(metadata=check(positive, "1/s"))
    turn_rate_max: float = field(metadata=check(positive, "rad/s"))
    turn_per_grip: float = field(metadata=check(positive, "rad/s per m/s^2 of grip"))
    drag: float = field(metadata=check(non_negative, "1/s"))
    forward_max: float = field(metadata=check(positive, "m/s"))
    turn_max: float = field(metadata=check(positive, "rad"))


@dataclass(frozen=True)
class FloorConfig:
    length: float = field(metadata=check(positive, "m"))
    width: float = field(metadata=check(positive, "m"))
    mu: float = field(metadata=check(positive, "the cloth's friction coefficient"))
    restitution: float = field(metadata=check(unit_interval))
    cloth: float = field(metadata=check(positive, "relative friction"))
    paper: float = field(metadata=check(positive, "relative friction"))
    layouts: dict[str, tuple[tuple[float, float, float, float], ...]] = field(default_factory=dict)

    def __post_init__(self):
        for name, patches in self.layouts.items():
            if name in ("cloth", "paper", "train") or name.startswith("mu"):
                raise ValueError(f"layouts.{name}: expected a name other than cloth, paper, train or mu...")
            for k, (x0, y0, x1, y1) in enumerate(patches):
                if not (x0 < x1 and y0 < y1):
                    raise ValueError(
                        f"layouts.{name}[{k}] = {[x0, y0, x1, y1]}: expected [x_min, y_min, x_max, y_max] with min < "
                        "max"
                    )


@dataclass(frozen=True)
class SimulationConfig:
    frame_dt: float = field(metadata=check(positive, "s between camera frames"))
    frames: int = field(metadata=check(positive, "camera frames per control step"))
    substeps: int = field(metadata=check(positive, "physics substeps per frame"))
    position_noise: float = field(metadata=check(non_negative, "m"))
    heading_noise: float = field(metadata=check(non_negative, "rad"))


@dataclass(frozen=True)
class TaskConfig:
    duration: float = field(metadata=check(positive, "s per episode"))
    goal: tuple[float, float]
    goal_start_distance: tuple[float, float] = field(metadata=check(positive, "m"))
    path_centre: tuple[float, float]
    path_radius: float = field(metadata=check(positive, "m"))
    path_speed: float = field(metadata=check(positive, "m/s"))
    path_phase: float
    start_jitter: float = field(metadata=check(non_negative, "m"))
    heading_jitter_deg: float = field(metadata=check(non_negative, "deg"))
    starts_per_seed: int = field(metadata=check(positive))

    def __post_init__(self):
        if self.goal_start_distance[0] > self.goal_start_distance[1]:
            raise ValueError(f"goal_start_distance = {list(self.goal_start_distance)}: expected [min, max]")


@dataclass(frozen=True)
class CollectConfig:
    margin: float = field(metadata=check(non_negative, "m from the rails"))
    speed_max: float = field(metadata=check(non_negative, "m/s"))
    forward: tuple[float, float]
    turn: tuple[float, float]
    action_hold_steps: int = field(metadata=check(positive, "control steps each random action is held"))
    shard_transitions: int = field(metadata=check(positive, "transitions per dataset shard"))


@dataclass(frozen=True)
class SpheroScene:
    robot: ClassVar[str] = "sphero"
    name: str
    sphero: RobotConfig
    floor: FloorConfig
    simulation: SimulationConfig
    task: TaskConfig
    mppi: MPPIConfig
    collect: CollectConfig
    source: str = ""

    @property
    def dt(self) -> float:
        return self.simulation.frame_dt * self.simulation.frames

    @property
    def episode_steps(self) -> int:
        return int(round(self.task.duration / self.dt))

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        r = self.sphero
        return np.array([0.0, -r.turn_max]), np.array([r.forward_max, r.turn_max])

    def collect_action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.collect
        return np.array([c.forward[0], c.turn[0]]), np.array([c.forward[1], c.turn[1]])


def load_scene(name_or_path: str = "sphero", overrides=()) -> SpheroScene:
    """A scene file (scenes/sphero/<name>.toml or a path); ``overrides`` are section.key=value strings
    (``sphero.turn_max=0.8`` reaches the robot's table)."""
    path = resolve_file("sphero", name_or_path)
    data = apply_overrides(load_toml(path), list(overrides))
    data = {
        **data,
        "source": str(path),
        "mppi": mppi_config(_table(data, "mppi", path.name), COST_TERMS, TASKS, f"{path.name}.mppi"),
    }
    scene = from_dict(SpheroScene, data, path.name)
    _check_scene(scene, path.name)
    return scene


def _table(data: dict, key: str, where: str) -> dict:
    if not isinstance(data.get(key), dict):
        raise ConfigError(f"{where}.{key}: missing; expected a table")
    return data[key]


def _check_scene(scene: SpheroScene, where: str) -> None:
    steps = scene.task.duration / scene.dt
    if abs(steps - round(steps)) > 1e-6:
        raise ConfigError(
            f"{where}: task.duration = {scene.task.duration}: expected a whole number of control steps of "
            f"{scene.dt:.6g} s"
        )
    lo, hi = scene.collect_action_bounds()
    a_lo, a_hi = scene.action_bounds()
    if not (np.all(lo >= a_lo) and np.all(hi <= a_hi) and np.all(lo < hi)):
        raise ConfigError(
            f"{where}: collect.forward / turn give actions {lo.tolist()} .. {hi.tolist()}: "
            f"expected a range inside the robot's {a_lo.tolist()} .. {a_hi.tolist()}"
        )
    t, f = scene.task, scene.floor
    inside = min(f.length, f.width) / 2 - scene.sphero.radius - scene.collect.margin
    if t.path_radius + math.hypot(*t.path_centre) > inside:
        raise ConfigError(
            f"{where}: task.path_radius = {t.path_radius}: the paths reach "
            f"{t.path_radius + math.hypot(*t.path_centre):.3f} m "
            f"from the table's centre; expected at most {inside:.3f} m (the table, the robot's radius, collect.margin)"
        )
    if abs(t.goal[0]) + t.goal_start_distance[0] > f.length / 2 - scene.sphero.radius - scene.collect.margin:
        raise ConfigError(f"{where}: task.goal_start_distance = {list(t.goal_start_distance)}: no start on the table")
