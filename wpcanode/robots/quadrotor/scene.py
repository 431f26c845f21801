"""The quadrotor scene: vehicle, simulation, tasks, winds, reference controller, MPPI and data
collection, loaded from TOML files in scenes/quadrotor/ (shipped inside the package as
``wpcanode.scenes``)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from ...core.config import ConfigError, apply_overrides, check, from_dict, load_toml, non_negative, positive
from ...kernels.quadrotor.cost import COST_TERMS
from ...planning.mppi import MPPIConfig, mppi_config
from ...robot import resolve_file

TASKS = ("goal", "circle")


@dataclass(frozen=True)
class VehicleConfig:
    """Rigid body, motors, rate controller and command bounds of one quadrotor (body FLU, SI)."""

    name: str
    mass: float = field(metadata=check(positive, "kg"))
    inertia: tuple[float, float, float] = field(metadata=check(positive, "principal moments, kg m^2"))
    gravity: float = field(metadata=check(positive, "m/s^2"))
    arm_length: float = field(metadata=check(positive, "m, centre to motor axis"))
    motor_angles_deg: tuple[float, float, float, float]
    motor_spin: tuple[str, str, str, str]
    thrust_coefficient: float = field(metadata=check(positive, "N / (rad/s)^2"))
    torque_to_thrust: float = field(metadata=check(positive, "m, yaw reaction torque per N of thrust"))
    motor_speed_min: float = field(metadata=check(non_negative, "rad/s"))
    motor_speed_max: float = field(metadata=check(positive, "rad/s"))
    motor_time_constant: float = field(metadata=check(positive, "s"))
    rate_kp: tuple[float, float, float] = field(metadata=check(non_negative, "1/s"))
    rate_ki: tuple[float, float, float] = field(metadata=check(non_negative, "1/s^2"))
    rate_integral_limit: tuple[float, float, float] = field(metadata=check(non_negative, "rad"))
    action_low: tuple[float, float, float, float]
    action_high: tuple[float, float, float, float]

    def __post_init__(self):
        if self.motor_speed_min >= self.motor_speed_max:
            raise ValueError(
                f"motor_speed_min = {self.motor_speed_min}: expected below motor_speed_max ({self.motor_speed_max})"
            )
        for spin in self.motor_spin:
            if spin not in ("cw", "ccw"):
                raise ValueError(f"motor_spin = {spin!r}: expected 'cw' or 'ccw'")
        for k in range(4):
            if self.action_low[k] >= self.action_high[k]:
                raise ValueError(
                    f"action_low[{k}] = {self.action_low[k]}: expected below action_high[{k}] ({self.action_high[k]})"
                )
        if self.action_low[0] < 0:
            raise ValueError(f"action_low[0] = {self.action_low[0]}: expected a thrust >= 0 N")
        if self.action_high[0] > self.max_thrust:
            raise ValueError(
                f"action_high[0] = {self.action_high[0]}: expected at most the motors' total {self.max_thrust:.3f} N"
            )
        if np.linalg.matrix_rank(self.actuation_matrix()) < 4:
            raise ValueError("motor_angles_deg: the motor layout cannot produce independent thrust and torques")

    @property
    def max_thrust(self) -> float:
        return 4 * self.thrust_coefficient * self.motor_speed_max**2

    @property
    def hover_thrust(self) -> float:
        return self.mass * self.gravity

    def motor_speed(self, thrust: float) -> float:
        """The equal speed of the four motors that gives total ``thrust`` (N), rad/s."""
        return float(np.sqrt(max(thrust, 0.0) / (4 * self.thrust_coefficient)))

    def motor_positions(self) -> np.ndarray:
        """(4, 3) motor positions in the body frame (m)."""
        a = np.deg2rad(self.motor_angles_deg)
        return np.stack([self.arm_length * np.cos(a), self.arm_length * np.sin(a), np.zeros(4)], axis=1)

    def yaw_signs(self) -> np.ndarray:
        """Reaction torque sign about body z per motor: a ccw propeller (seen from above) yaws the body cw."""
        return np.array([-1.0 if s == "ccw" else 1.0 for s in self.motor_spin])

    def actuation_matrix(self) -> np.ndarray:
        """(4, 4) per-motor thrust (N) -> [T, tau_x, tau_y, tau_z]."""
        r = self.motor_positions()
        return np.stack([np.ones(4), r[:, 1], -r[:, 0], self.yaw_signs() * self.torque_to_thrust])


@dataclass(frozen=True)
class SimulationConfig:
    dt: float = field(metadata=check(positive, "s, control step"))
    substeps: int = field(metadata=check(positive, "physics substeps per control step"))
    position_limit: float = field(metadata=check(positive, "m from the origin before a world is terminated"))


@dataclass(frozen=True)
class TaskConfig:
    box_half_size: float = field(metadata=check(positive, "m; starts at the 8 vertices"))
    centre: tuple[float, float, float]
    duration: float = field(metadata=check(positive, "s per episode"))
    final_window: float = field(metadata=check(positive, "s at the end used for the RMSE"))
    circle_radius: float = field(metadata=check(positive, "m"))
    circle_period: float = field(metadata=check(positive, "s"))
    circle_phase: float
    failure_rmse: float = field(metadata=check(positive, "m: an episode whose final-window RMSE is above it failed"))
    vehicle_radius: float = field(metadata=check(positive, "m: the vehicle's extent, for obstacle clearance"))
    obstacles: tuple[tuple[float, float, float, float], ...] = ()  # spheres [x, y, z, radius] m, at test time

    def __post_init__(self):
        for i, o in enumerate(self.obstacles):
            if not o[3] > 0:
                raise ValueError(f"obstacles[{i}] = {list(o)}: expected [x, y, z, radius] with a radius > 0 m")
        if self.final_window > self.duration:
            raise ValueError(f"final_window = {self.final_window}: expected at most duration ({self.duration})")


@dataclass(frozen=True)
class SinusoidWindConfig:
    mean: float
    amplitude: float
    period: float = field(metadata=check(positive, "s"))
    hold_steps: int = field(metadata=check(positive, "control steps between updates"))
    phase: float
    direction: tuple[float, float, float]


@dataclass(frozen=True)
class FanWindConfig:
    origin: tuple[float, float, float]
    direction: tuple[float, float, float]
    v_max: float = field(metadata=check(positive, "m/s"))
    k_perp: float = field(metadata=check(non_negative, "1/m"))
    k_para: float = field(metadata=check(non_negative, "1/m"))
    radius: float = field(metadata=check(non_negative, "m"))
    spread_deg: float = field(metadata=check(non_negative, "deg"))
    force_per_speed: float = field(metadata=check(non_negative, "N s/m"))
    noise_per_speed_ratio: float = field(metadata=check(non_negative, "N"))


@dataclass(frozen=True)
class TrainWindConfig:
    low: float
    high: float
    direction: tuple[float, float, float]

    def __post_init__(self):
        if self.low > self.high:
            raise ValueError(f"low = {self.low}: expected at most high ({self.high})")


@dataclass(frozen=True)
class WindsConfig:
    train: TrainWindConfig
    sinusoid: SinusoidWindConfig
    fan: FanWindConfig
    alpha_unit: tuple[float, float, float]  # N: the constant force that alpha = 1 means
    # The oracle MPPI's rollouts: the current wind held (False), or each step's true wind at the rollout's own
    # position and time (True; the bound of what a context along the horizon can give, docs/mppi.md).
    oracle_foresight: bool = False


@dataclass(frozen=True)
class PIDConfig:
    position_kp: tuple[float, float, float] = field(metadata=check(non_negative, "1/s"))
    velocity_kp: tuple[float, float, float] = field(metadata=check(non_negative, "1/s"))
    velocity_ki: tuple[float, float, float] = field(metadata=check(non_negative, "1/s^2"))
    velocity_integral_limit: tuple[float, float, float] = field(metadata=check(non_negative, "m/s"))
    speed_max: float = field(metadata=check(positive, "m/s"))
    attitude_kp: tuple[float, float, float] = field(metadata=check(non_negative, "1/s"))
    tilt_max_deg: float = field(metadata=check(positive, "deg"))


@dataclass(frozen=True)
class CollectConfig:
    position_low: tuple[float, float, float]
    position_high: tuple[float, float, float]
    speed_max: float = field(metadata=check(non_negative, "m/s per component"))
    tilt_max_deg: float = field(metadata=check(non_negative, "deg"))
    body_rate_max: float = field(metadata=check(non_negative, "rad/s per component"))
    thrust_ratio: tuple[float, float] = field(metadata=check(positive, "times the hover thrust"))
    rate_max: tuple[float, float, float] = field(metadata=check(non_negative, "rad/s"))
    action_hold_steps: int = field(metadata=check(positive, "control steps each random action is held"))
    shard_transitions: int = field(metadata=check(positive, "transitions per dataset shard"))


@dataclass(frozen=True)
class QuadrotorScene:
    robot: ClassVar[str] = "quadrotor"
    name: str
    vehicle: VehicleConfig
    simulation: SimulationConfig
    task: TaskConfig
    winds: WindsConfig
    pid: PIDConfig
    mppi: MPPIConfig
    collect: CollectConfig
    source: str = ""  # the file it came from

    def __post_init__(self):
        dt = self.simulation.dt
        if self.task.final_window < dt or self.task.duration < dt:
            raise ValueError(  # from_dict prefixes the file: "quadrotor.toml.task.final_window = ..."
                f"task.final_window = {self.task.final_window} s, task.duration = {self.task.duration} s: expected "
                f"both at least one control step (simulation.dt = {dt} s)"
            )

    @property
    def dt(self) -> float:
        return self.simulation.dt

    @property
    def episode_steps(self) -> int:
        return int(round(self.task.duration / self.simulation.dt))

    @property
    def final_window_steps(self) -> int:
        """Control steps at the end of an episode that the RMSE is taken over (task.final_window)."""
        return int(round(self.task.final_window / self.simulation.dt))

    def collect_action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) of the random actions of data collection, [T, wx, wy, wz]."""
        c, h = self.collect, self.vehicle.hover_thrust
        r = np.array(c.rate_max)
        return np.array([c.thrust_ratio[0] * h, *(-r)]), np.array([c.thrust_ratio[1] * h, *r])


def load_vehicle(name_or_path: str, overrides: list[str] | None = None) -> VehicleConfig:
    path = resolve_file("quadrotor", name_or_path, "vehicles", "vehicle")
    return from_dict(VehicleConfig, apply_overrides(load_toml(path), overrides or []), path.name)


def load_scene(
    name_or_path: str = "quadrotor", vehicle: str | None = None, overrides: list[str] | None = None
) -> QuadrotorScene:
    """Load a scene file; ``vehicle`` replaces its vehicle (a name in scenes/quadrotor/vehicles or a
    path); ``overrides`` are ``section.key=value`` strings (``vehicle.mass=1.2`` reaches the vehicle file)."""
    path = resolve_file("quadrotor", name_or_path)
    overrides = list(overrides or [])
    vehicle_overrides = [o.split(".", 1)[1] for o in overrides if o.startswith("vehicle.")]
    data = apply_overrides(load_toml(path), [o for o in overrides if not o.startswith("vehicle.")])
    vehicle_ref = vehicle or data.get("vehicle")
    if not isinstance(vehicle_ref, str):
        raise ConfigError(f"{path.name}.vehicle: expected the name of a file in scenes/quadrotor/vehicles")
    vehicle_cfg = load_vehicle(vehicle_ref, vehicle_overrides)
    data = {
        **data,
        "vehicle": dataclasses.asdict(vehicle_cfg),
        "source": str(path),
        "mppi": _mppi(data.get("mppi"), vehicle_cfg, f"{path.name}.mppi"),
    }
    scene = from_dict(QuadrotorScene, data, path.name)
    _check_scene(scene, path.name)
    return scene


def _mppi(table, vehicle: VehicleConfig, where: str) -> MPPIConfig:
    """The [mppi] table with the quadrotor's noise in relative units (thrust_sigma_ratio times the
    vehicle's hover thrust, rate_sigma in rad/s) as the planner's absolute noise_sigma."""
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: missing; expected a table")
    table = dict(table)
    for key in ("thrust_sigma_ratio", "rate_sigma"):
        if key not in table:
            raise ConfigError(
                f"{where}.{key}: missing; expected "
                f"{'a positive number' if key == 'thrust_sigma_ratio' else 'a list of 3 numbers'}"
            )
    ratio, rates = table.pop("thrust_sigma_ratio"), table.pop("rate_sigma")
    if isinstance(ratio, bool) or not isinstance(ratio, (int, float)) or not ratio > 0:
        raise ConfigError(f"{where}.thrust_sigma_ratio = {ratio!r}: expected a positive number")
    if not isinstance(rates, list) or len(rates) != 3:
        raise ConfigError(f"{where}.rate_sigma = {rates!r}: expected a list of 3 numbers")
    return mppi_config({**table, "noise_sigma": [ratio * vehicle.hover_thrust, *rates]}, COST_TERMS, TASKS, where)


def _check_scene(scene: QuadrotorScene, where: str) -> None:
    steps = scene.task.duration / scene.simulation.dt
    if abs(steps - round(steps)) > 1e-6:
        raise ConfigError(
            f"{where}: task.duration = {scene.task.duration}: expected a whole number of control steps of "
            f"{scene.simulation.dt} s"
        )
    lo, hi = scene.collect_action_bounds()
    v = scene.vehicle
    if not (np.all(lo >= np.array(v.action_low)) and np.all(hi <= np.array(v.action_high)) and np.all(lo < hi)):
        raise ConfigError(
            f"{where}: collect.thrust_ratio / rate_max give actions {lo.tolist()} .. {hi.tolist()}: "
            f"expected a range inside the vehicle's bounds {list(v.action_low)} .. {list(v.action_high)}"
        )
    if math.radians(scene.pid.tilt_max_deg) >= math.pi / 2:
        raise ConfigError(f"{where}: pid.tilt_max_deg = {scene.pid.tilt_max_deg}: expected below 90")
