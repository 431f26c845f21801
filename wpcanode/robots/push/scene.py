"""The pushing scene: the MJCF (box, weight, table, pusher, solver) and, from scenes/push/*.toml, the
push primitive, the camera, the centre-of-mass conditions, the disturbance, the tasks, MPPI and data
collection. The box's geometry and masses are read from the MJCF (MuJoCo's own compile gives the
centred inertia), so the file is the one home of the physical values."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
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
)
from ...kernels.push.cost import COST_TERMS
from ...kernels.push.world import MAX_CHOICES, MAX_KICKS
from ...planning.mppi import MPPIConfig, mppi_config
from ...robot import resolve_file

TASKS = ("goal", "obstacle")
CONDITIONS = ("training", "moderate", "extreme", "time_varying", "disturbance")  # the paper's table, in order


@dataclass(frozen=True)
class PrimitiveConfig:
    gap: float = field(metadata=check(positive, "m"))
    push_time: float = field(metadata=check(positive, "s"))
    settle_time: float = field(metadata=check(positive, "s"))
    park_height: float = field(metadata=check(positive, "m"))
    u_len: tuple[float, float] = field(metadata=check(non_negative, "m"))
    u_angle: tuple[float, float]
    u_loc: tuple[float, float]

    def __post_init__(self):
        for name in ("u_len", "u_angle", "u_loc"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ValueError(f"{name} = {[lo, hi]}: expected [low, high] with low < high")
        if max(abs(a) for a in self.u_angle) >= 1.2:
            raise ValueError(f"u_angle = {list(self.u_angle)}: expected angles within +-1.2 rad of the face normal")


@dataclass(frozen=True)
class CameraConfig:
    position_noise: float = field(metadata=check(non_negative, "m"))
    heading_noise: float = field(metadata=check(non_negative, "rad"))


@dataclass(frozen=True)
class LimitsConfig:
    table_half: float = field(metadata=check(positive, "m"))
    tip_deg: float = field(metadata=check(positive, "deg"))


@dataclass(frozen=True)
class ConditionConfig:
    """Where the weight is (cm): along the box's long axis d_0 from ``com`` (or uniform in ``com_range``), then from
    push ``switch_step`` on a draw from ``after``; ``across`` it (toward the box's +y, the whole episode; 0 in the
    paper's conditions, and outside the models' e); the disturbance after the pushes in ``kicks``."""

    com: tuple[float, ...] = ()
    com_range: tuple[float, ...] = ()
    switch_step: int = -1
    after: tuple[float, ...] = ()
    kicks: tuple[int, ...] = ()
    across: float = 0.0

    def __post_init__(self):
        if bool(self.com) == bool(self.com_range):
            raise ValueError("com: expected one of com (values) or com_range ([lo, hi])")
        if len(self.com) > MAX_CHOICES:
            raise ValueError(f"com = {list(self.com)}: expected at most {MAX_CHOICES} values")
        for name in ("com_range", "after"):
            v = getattr(self, name)
            if v and (len(v) != 2 or v[0] > v[1]):
                raise ValueError(f"{name} = {list(v)}: expected [lo, hi] (cm) with lo <= hi")
        if (self.switch_step >= 0) != bool(self.after):
            raise ValueError("switch_step: expected switch_step >= 0 and after = [lo, hi] together")
        if len(self.kicks) > MAX_KICKS or any(k < 0 for k in self.kicks):
            raise ValueError(f"kicks = {list(self.kicks)}: expected at most {MAX_KICKS} push indices >= 0")

    def offsets_cm(self) -> tuple[float, ...]:
        """Every offset this condition can put the weight at (its bounds for ranges)."""
        return self.com + self.com_range + self.after


@dataclass(frozen=True)
class DisturbanceConfig:
    force: tuple[float, float, float]
    time: float = field(metadata=check(positive, "s"))


@dataclass(frozen=True)
class BoxConfig:
    wall: float = field(metadata=check(positive, "m, the box's wall thickness"))


@dataclass(frozen=True)
class TaskConfig:
    pushes: int = field(metadata=check(positive, "pushes per episode"))
    start: tuple[float, float, float]
    start_jitter: float = field(metadata=check(non_negative, "m"))
    heading_jitter_deg: float = field(metadata=check(non_negative, "deg"))
    goal: tuple[float, float]
    obstacle: tuple[float, float, float]
    obstacle_clearance: float = field(metadata=check(non_negative, "m"))
    starts_per_seed: int = field(metadata=check(positive))


@dataclass(frozen=True)
class CollectConfig:
    start_range: float = field(metadata=check(positive, "m"))
    u_len: tuple[float, float]
    u_angle: tuple[float, float]
    u_loc: tuple[float, float]
    action_hold_steps: int = field(metadata=check(positive, "control steps each random action is held"))
    shard_transitions: int = field(metadata=check(positive, "transitions per dataset shard"))


@dataclass(frozen=True)
class BoxModel:
    """What the kernels need of the MJCF, read from it (MuJoCo compiles the centred inertia)."""

    xml: str  # the MJCF file
    timestep: float  # s
    box_body: int
    half_size: tuple[float, float, float]  # m, the shell
    mass_shell: float  # kg
    mass_weight: float  # kg
    weight_half_length: float  # m
    weight_half_width: float  # m
    inertia0: tuple[float, float, float]  # kg m^2 about the centre, box axes, weight centred
    pusher_radius: float  # m
    pusher_height: float  # m, its centre above the table

    @property
    def box_height(self) -> float:
        return self.half_size[2]


@dataclass(frozen=True)
class PushScene:
    robot: ClassVar[str] = "push"
    name: str
    mjcf: str
    box: BoxConfig
    primitive: PrimitiveConfig
    camera: CameraConfig
    limits: LimitsConfig
    conditions: dict[str, ConditionConfig]
    disturbance: DisturbanceConfig
    task: TaskConfig
    mppi: MPPIConfig
    collect: CollectConfig
    model: BoxModel | None = None  # filled by load_scene from the MJCF
    source: str = ""

    @property
    def dt(self) -> float:
        """s per control step: one push, settled."""
        return self.primitive.push_time + self.primitive.settle_time

    @property
    def episode_steps(self) -> int:
        return self.task.pushes

    @property
    def push_steps(self) -> int:
        return round(self.primitive.push_time / self.model.timestep)

    @property
    def settle_steps(self) -> int:
        return round(self.primitive.settle_time / self.model.timestep)

    @property
    def kick_steps(self) -> int:
        return round(self.disturbance.time / self.model.timestep)

    @property
    def max_offset(self) -> float:
        """m: the weight's centre can move this far either way (the cavity's half length minus its own)."""
        return self.model.half_size[0] - self.box.wall - self.model.weight_half_length

    @property
    def max_across(self) -> float:
        """m: ... and this far across the long axis (the cavity's half width minus the weight's)."""
        return self.model.half_size[1] - self.box.wall - self.model.weight_half_width

    def action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        p = self.primitive
        return np.array([p.u_len[0], p.u_angle[0], p.u_loc[0]]), np.array([p.u_len[1], p.u_angle[1], p.u_loc[1]])

    def collect_action_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.collect
        return np.array([c.u_len[0], c.u_angle[0], c.u_loc[0]]), np.array([c.u_len[1], c.u_angle[1], c.u_loc[1]])


def load_scene(name_or_path: str = "push", overrides=()) -> PushScene:
    """A scene file (scenes/push/<name>.toml or a path); ``overrides`` are section.key=value strings."""
    path = resolve_file("push", name_or_path)
    data = apply_overrides(load_toml(path), list(overrides))
    mppi = data.get("mppi")
    if not isinstance(mppi, dict):
        raise ConfigError(f"{path.name}.mppi: missing; expected a table")
    data = {**data, "source": str(path), "mppi": mppi_config(mppi, COST_TERMS, TASKS, f"{path.name}.mppi")}
    scene = from_dict(PushScene, data, path.name)
    xml = Path(scene.mjcf) if Path(scene.mjcf).is_absolute() else path.parent / scene.mjcf
    scene = _replace_model(scene, read_box_model(xml))
    _check_scene(scene, path.name)
    return scene


def _replace_model(scene: PushScene, model: BoxModel) -> PushScene:
    import dataclasses

    return dataclasses.replace(scene, model=model)


def read_box_model(xml: Path) -> BoxModel:
    """The box, weight and pusher of an MJCF with bodies "box" (geoms "shell", "weight") and "pusher"
    (a mocap body with one capsule); ConfigError naming what is missing."""
    import mujoco

    if not xml.exists():
        raise ConfigError(f"mjcf = {str(xml)!r}: no such file; expected the scene's MJCF")
    try:
        spec = mujoco.MjSpec.from_file(str(xml))
        m = spec.compile()
    except ValueError as err:
        raise ConfigError(f"{xml.name}: MuJoCo could not load it ({err})") from None
    geoms = {g.name: g for g in spec.geoms}
    for name in ("shell", "weight", "pusher"):
        if name not in geoms:
            raise ConfigError(f"{xml.name}: no geom named {name!r}; expected the box's shell and weight and the pusher")
    shell, weight, pusher = geoms["shell"], geoms["weight"], geoms["pusher"]
    if np.any(np.asarray(weight.pos) != 0.0):
        raise ConfigError(
            f"{xml.name}: the weight geom sits at {list(weight.pos)}; expected the box's centre (the env moves it)"
        )
    if pusher.type != mujoco.mjtGeom.mjGEOM_CAPSULE or shell.type != mujoco.mjtGeom.mjGEOM_BOX:
        raise ConfigError(f"{xml.name}: expected a box shell and a capsule pusher")
    box = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "box")
    pusher_body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "pusher")
    if box < 0 or pusher_body < 0 or m.body_mocapid[pusher_body] != 0 or m.nmocap != 1:
        raise ConfigError(f"{xml.name}: expected a body 'box' and the one mocap body 'pusher'")
    r = np.zeros(9)
    mujoco.mju_quat2Mat(r, m.body_iquat[box])
    r = r.reshape(3, 3)
    inertia = r @ np.diag(m.body_inertia[box]) @ r.T
    return BoxModel(
        xml=str(xml),
        timestep=float(m.opt.timestep),
        box_body=int(box),
        half_size=tuple(float(v) for v in shell.size),
        mass_shell=float(shell.mass),
        mass_weight=float(weight.mass),
        weight_half_length=float(weight.size[0]),
        weight_half_width=float(weight.size[1]),
        inertia0=tuple(float(v) for v in np.diag(inertia)),
        pusher_radius=float(pusher.size[0]),
        pusher_height=float(m.body_pos[pusher_body][2]),
    )


def offset_problem(condition: ConditionConfig, scene: PushScene) -> str | None:
    """What puts a condition's weight outside the box's cavity (one line), or None."""
    limit = scene.max_offset * 100.0
    bad = [v for v in condition.offsets_cm() if not abs(v) <= limit + 1e-9]
    if bad:
        return f"offset {bad[0]} cm: expected within +-{limit:.2f} cm (the weight inside the box)"
    across = scene.max_across * 100.0
    if not abs(condition.across) <= across + 1e-9:
        return f"across = {condition.across} cm: expected within +-{across:.2f} cm (the weight inside the box)"
    return None


def _check_scene(scene: PushScene, where: str) -> None:
    lo, hi = scene.collect_action_bounds()
    a_lo, a_hi = scene.action_bounds()
    if not (np.all(lo >= a_lo) and np.all(hi <= a_hi) and np.all(lo < hi)):
        raise ConfigError(
            f"{where}: collect.u_len / u_angle / u_loc give actions {lo.tolist()} .. {hi.tolist()}: "
            f"expected a range inside the primitive's {a_lo.tolist()} .. {a_hi.tolist()}"
        )
    half_length = scene.model.half_size[0]
    if max(abs(v) for v in scene.primitive.u_loc) > half_length - scene.model.pusher_radius:
        raise ConfigError(
            f"{where}: primitive.u_loc = {list(scene.primitive.u_loc)}: expected contact points on the face, "
            f"within +-{half_length - scene.model.pusher_radius:.3f} m"
        )
    for name, c in scene.conditions.items():
        problem = offset_problem(c, scene)
        if problem:
            raise ConfigError(f"{where}: conditions.{name}: {problem}")
    missing = [c for c in (*CONDITIONS, "train", "centred") if c not in scene.conditions]
    if missing:
        raise ConfigError(f"{where}: conditions.{missing[0]}: missing; expected the paper's conditions and train")
    for name, steps in (("primitive.push_time", scene.push_steps), ("primitive.settle_time", scene.settle_steps)):
        if steps < 2:
            raise ConfigError(f"{where}: {name}: expected at least 2 physics steps of {scene.model.timestep} s")
    if scene.kick_steps > scene.settle_steps:
        raise ConfigError(
            f"{where}: disturbance.time = {scene.disturbance.time}: expected at most primitive.settle_time"
        )
    if not math.isclose(scene.dt, (scene.push_steps + scene.settle_steps) * scene.model.timestep, rel_tol=1e-6):
        raise ConfigError(
            f"{where}: primitive.push_time and settle_time: expected whole numbers of {scene.model.timestep} s steps"
        )
