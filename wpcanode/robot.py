"""What a robot provides, and the registry of robots.

A robot is a plug-in: host code in ``wpcanode/robots/<name>/``, device code in ``kernels/<name>/``,
data in ``scenes/<name>/``. The generic engine (learning, planning, evaluation, benchmarks, the CLI)
reaches a robot only through :class:`Robot`, looked up by name with :func:`get_robot`, which imports
the robot's package on first use: ``import wpcanode`` imports no robot, and a robot that needs a heavy
simulator (mujoco-warp) loads it only when it is asked for.

The pieces (docs/robots.md has a worked example):

- :class:`Layout`: the names of the state, action and privileged components and the state's named
  blocks (position, velocity, quaternion, heading as cos/sin, body rates). Models, losses, metrics
  and costs find what they need by block kind, never by index.
- the **scene** (a frozen dataclass from ``scenes/<name>/*.toml``, see :class:`Scene`): rates, tasks,
  contexts, the MPPI settings (``wpcanode.planning.mppi.MPPIConfig``), data collection.
- the **env** (:class:`Env`): E worlds on one Warp device, ``reset`` / ``step`` / ``capture_step``,
  the observed state ``x`` (E, nx) in the robot's layout and the privileged ``e`` (E, ne).
- the **tasks** (:class:`Task`): references on the device, episode starts, metrics.
- the **stage cost** (:class:`StageCost`): a ``wp.func`` the rollout-kernel factories close over,
  its torch twin, and the names of its weights in the ``[mppi]`` table.
- the **oracle dynamics** (MPPI through the true simulator) and any reference controllers.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from .core.config import ConfigError

__all__ = [
    "BLOCK_KINDS",
    "BenchFacet",
    "CommandFacet",
    "ControlFacet",
    "DataFacet",
    "Env",
    "Layout",
    "Robot",
    "Scene",
    "Shapes",
    "SimBaseline",
    "StageCost",
    "Task",
    "ViewFacet",
    "get_robot",
    "register",
    "robot_names",
]

# Block kinds and what the generic engine does with each.
BLOCK_KINDS = {
    "position": "m; left out of the State Net's input unless model.use_position (the dynamics do not depend on where "
    "the robot is)",
    "velocity": "m/s",
    "quaternion": "unit quaternion (x, y, z, w): renormalised after every model step, attitude loss 1 - (q . q')^2",
    "heading": "unit heading vector (cos, sin): renormalised after every model step",
    "body_rate": "rad/s, body frame",
}
UNIT_BLOCKS = ("quaternion", "heading")  # renormalised to unit length after every model step


@dataclass(frozen=True)
class Layout:
    """Names of the state, action and privileged components, and the state's blocks: (kind, start,
    stop) triples that cover the state, each kind at most once, in state order."""

    state: tuple[str, ...]
    action: tuple[str, ...]
    privileged: tuple[str, ...]
    blocks: tuple[tuple[str, int, int], ...]

    def __post_init__(self):
        covered = 0
        for kind, start, stop in self.blocks:
            if kind not in BLOCK_KINDS:
                raise ConfigError(f"layout block {kind!r}: expected one of {', '.join(BLOCK_KINDS)}")
            if start != covered or stop <= start:
                raise ConfigError(
                    f"layout block {kind!r} = [{start}, {stop}): expected blocks that cover the state in order, from "
                    f"{covered}"
                )
            covered = stop
        if covered != len(self.state):
            raise ConfigError(
                f"layout blocks cover {covered} of the state's {len(self.state)} components; expected all"
            )
        kinds = [b[0] for b in self.blocks]
        if len(set(kinds)) != len(kinds):
            raise ConfigError(f"layout blocks {kinds}: expected each kind at most once")
        for kind in UNIT_BLOCKS:
            if kind in kinds and self.block(kind)[1] - self.block(kind)[0] != {"quaternion": 4, "heading": 2}[kind]:
                raise ConfigError(f"layout block {kind!r}: expected {'4' if kind == 'quaternion' else '2'} components")

    @property
    def nx(self) -> int:
        return len(self.state)

    @property
    def nu(self) -> int:
        return len(self.action)

    @property
    def ne(self) -> int:
        return len(self.privileged)

    def block(self, kind: str) -> tuple[int, int] | None:
        """[start, stop) of the block of this kind, or None."""
        for k, start, stop in self.blocks:
            if k == kind:
                return start, stop
        return None

    def unit_blocks(self) -> tuple[tuple[int, int], ...]:
        """[start, stop) of every block renormalised after a model step, in state order."""
        return tuple((a, b) for k, a, b in self.blocks if k in UNIT_BLOCKS)

    def select(self, kinds: Sequence[str]) -> Layout:
        """The layout of just these blocks (in this layout's order): what a model keeps of the state."""
        missing = [k for k in kinds if self.block(k) is None]
        if missing:
            raise ConfigError(
                f"model.blocks {list(kinds)}: {missing[0]!r} is not a block of this robot's state; "
                f"expected some of {', '.join(b[0] for b in self.blocks)}"
            )
        state, blocks = [], []
        for kind, start, stop in self.blocks:
            if kind in kinds:
                blocks.append((kind, len(state), len(state) + stop - start))
                state += self.state[start:stop]
        return Layout(tuple(state), self.action, self.privileged, tuple(blocks))

    def columns_in(self, full: Layout) -> np.ndarray:
        """Indices into ``full``'s state of this layout's components (a model's state in the robot's
        observation); ConfigError unless this layout is part of ``full`` with the same actions and context."""
        if self.action != full.action or self.privileged != full.privileged or not set(self.state) <= set(full.state):
            raise ConfigError(
                f"layout state {list(self.state)}, action {list(self.action)}, privileged {list(self.privileged)}: "
                "expected "
                f"part of state {list(full.state)} with action {list(full.action)}, privileged {list(full.privileged)}"
            )
        return np.array([full.state.index(n) for n in self.state], np.int32)

    def to_dict(self) -> dict:
        return {
            "state": list(self.state),
            "action": list(self.action),
            "privileged": list(self.privileged),
            "blocks": [list(b) for b in self.blocks],
        }

    @staticmethod
    def from_dict(d: dict) -> Layout:
        try:
            return Layout(
                tuple(d["state"]),
                tuple(d["action"]),
                tuple(d["privileged"]),
                tuple((str(k), int(a), int(b)) for k, a, b in d["blocks"]),
            )
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"layout {d!r}: expected state, action, privileged and blocks ({err})") from None


@dataclass(frozen=True)
class StageCost:
    """A robot's state cost for one model layout.

    func: a ``wp.func`` ``state_cost(x, reference, e, h, weights, obstacles) -> float`` with x the
        model state (a Warp vector of the layout's width), reference (E, H, reference_width) the
        task's reference over the horizon, e the environment, h the step, weights the planner's row
        (``kernels/costs.py``: generic terms first, this cost's terms from COST_STATE on, in ``terms``
        order), obstacles (O, 4) rows [centre xyz, radius]. The rollout kernels add the generic action
        terms and the terminal scale.
    torch: the same cost in torch, ``(x (B, nx), reference (B, R), config, obstacles (O, 4) | None) -> (B,)``
        with the weights read from ``config.cost`` and ``config.obstacle_*``.
    terms: the cost's weight names (keys of the [mppi] table).
    tracked_state, tracked_reference: the state columns that the reference columns track, for the
        planner's integral action (MPPIConfig.integral_gain); empty: the cost has none.
    """

    func: Any
    torch: Callable
    terms: tuple[str, ...]
    reference_width: int
    tracked_state: tuple[int, ...] = ()
    tracked_reference: tuple[int, ...] = ()


@dataclass(frozen=True)
class SimBaseline:
    """``bench sim``'s baseline for E worlds, measured in the same run: ``step()`` advances them one
    control step (a closure over its own state), ``sync()`` waits for it to finish.

    name: the JSON keys' prefix (``<name>_control_steps_per_s``, ``speedup_vs_<name>``).
    about: what it is, for the JSON.
    """

    name: str
    about: str
    step: Callable[[], None]
    sync: Callable[[], None] = lambda: None


class Scene(Protocol):
    """What the generic engine reads of a robot's scene (each robot's scene is its own frozen dataclass)."""

    robot: ClassVar[str]  # the registered robot name
    name: str
    source: str  # the file it came from

    @property
    def dt(self) -> float: ...  # s per control step (one model step)

    @property
    def episode_steps(self) -> int: ...  # control steps per evaluation episode

    @property
    def mppi(self) -> Any: ...  # wpcanode.planning.mppi.MPPIConfig

    @property
    def collect(self) -> Any: ...  # has shard_transitions and action_hold_steps


class Env(Protocol):
    """E worlds of one robot on one Warp device. ``step`` is launches only (no host sync), so it can be
    captured; ``x``, ``privileged``, ``step_count`` and ``status`` are device arrays that the step writes."""

    scene: Any
    num_worlds: int
    world_offset: int  # global index of world 0 (seeds follow it: scale-out)
    device: Any
    dt: float
    max_steps: int
    x: Any  # (E, nx) float: the observed state in the robot's layout
    privileged: Any  # (E, ne) float: e_k, the context the next step applies
    seed: Any  # (E,) int32: every world's RNG seed (random actions draw from it)
    step_count: Any  # (E,) int32
    status: Any  # (E,) int32: kernels/status.py bits

    def reset(self, seed: int | np.ndarray = 0, mask: np.ndarray | None = None, initial_state=None) -> None: ...

    def step(self, actions) -> None: ...

    def capture_step(self, actions) -> Any: ...


class Task(Protocol):
    """One task for E worlds: references on the device, the episodes' starts and their metrics."""

    name: str
    num_worlds: int
    reference: Any  # (E, R0) the reference now; its first columns are the reference position
    starts_per_seed: int  # episodes per seed
    obstacles: np.ndarray | None  # (O, 4) rows [centre xyz, radius] for the planners' barrier, or None
    failure_limits: list[tuple[str, str, float]]  # (metric, ">" or "<", m): an episode beyond one failed

    def reset(self) -> None: ...

    def write_reference(self, step_count) -> None: ...  # reference at each world's current time

    def write_horizon_reference(self, step_count, out, stride: float = 1.0) -> None: ...  # (E, H, reference_width)

    # for the planner, at the times of its predicted states: stride control steps apart (mppi.plan_dt / dt)

    def accumulate(self, env: Env) -> None: ...  # after every control step

    def episode_starts(
        self, seeds: int, seed: int
    ) -> np.ndarray: ...  # (starts_per_seed * seeds, nx) initial states of all episodes

    def metrics(self) -> dict[str, np.ndarray]: ...  # per world; the first is the task's headline metric (m)

    def describe(self) -> dict: ...  # what the evaluation JSON records of the task


class Facet:
    """A part of a robot the engine's core does not need (the CLI and demo, data checks, reference
    controllers, benchmarks, pictures); ``robot`` is set when the robot is built."""

    robot: Robot


class CommandFacet(Facet):
    """What the command line and the demo read of a robot."""

    context_flag: ClassVar[str] = "context"  # the CLI's name for the context (quadrotor: wind), an alias of --context
    context_help: ClassVar[str] = ""  # the context forms, for --help
    default_context: ClassVar[str]  # for eval
    default_controller: ClassVar[str] = "mppi-oracle"
    scene_options: ClassVar[tuple[tuple[str, str], ...]] = ()  # extra load_scene keyword arguments: (name, help)
    demo_horizon: ClassVar[int | None] = None  # the demo's MPPI horizon H without --horizon (None: the scene's)

    def add_commands(self, subparsers, scene_args: Callable) -> dict[str, Callable]:
        """Extra CLI commands of this robot (name -> handler(args) -> exit code); ``scene_args(parser)``
        adds the generic --robot, --scene, --set and --device options to a subparser."""
        return {}

    def demo_overrides(self, args) -> list[str]:
        """The demo's planner settings as scene overrides: K = --samples, H = --horizon, else demo_horizon."""
        horizon = self.demo_horizon if args.horizon is None else args.horizon
        return [f"mppi.num_samples={args.samples}", *([] if horizon is None else [f"mppi.horizon={horizon}"])]

    def demo(self, args, out: Path) -> int:
        """``wpcanode demo``: the robot's embedded default run with its shipped models, written into
        ``out`` (a staging directory that becomes ``args.out`` only when the demo succeeds)."""
        raise NotImplementedError


class DataFacet(Facet):
    """What data collection and its checks read of a robot."""

    train_context: ClassVar[str]  # for collect
    default_train_config: ClassVar[str]  # scenes/<name>/train/<default_train_config>.toml
    action_units: ClassVar[tuple[str, ...]]

    def collect_bounds(self, scene) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) (nu,) of data collection's random actions (inside action_bounds)."""
        raise NotImplementedError

    def plausible_ranges(self, scene) -> dict[str, tuple[float, float]]:
        """Per state or privileged component name: the closed range any real run of ``scene`` stays in,
        from the scene's physics (its arena, the actuators' limits), loose by design: a value outside it
        is corrupt or made up, not rare. Datasets are checked against it on write and on load (with the
        unit length of the layout's unit blocks); a component not named is only checked finite."""
        return {}

    def describe(self, scene) -> dict:
        """What the evaluation JSON and the dataset manifest record of the scene (beyond its name)."""
        return {}


class ControlFacet(Facet):
    """The robot's own controllers and the assumptions of the paper's baselines."""

    def reference_controllers(self) -> dict[str, type]:
        """Controllers of this robot beside the generic planners (name -> a Controller class(env, task, checkpoint))."""
        return {}

    def policy_methods(self) -> dict[str, Callable]:
        """The model-free methods ``wpcanode train-policy`` trains for this robot (name -> factory(scene,
        env, seed) of a wpcanode.rl.vec_env.PolicyMethod); their controllers are among reference_controllers."""
        return {}

    def hold_controller(self, env, starts: np.ndarray):
        """A controller (called once per control step for the action (E, nu)) that holds every world at
        its start state ``starts`` (E, nx): what the robot does before an episode begins (the
        quadrotor: its flight stack hovering after take-off), for ``evaluate``'s pre-roll; None: the
        robot has none."""
        return None

    def fixed_node_context(self, scene) -> np.ndarray | None:
        """(ne,) the context the Fixed NODE assumes all episode, or None for e_0, the episode's start."""
        return None


class BenchFacet(Facet):
    """What ``bench sim`` needs: states that stay alive while timed and the baseline of the same step."""

    def bench_state(self, scene, num_worlds: int) -> np.ndarray:
        """(E, nx) initial states for ``bench sim`` (worlds that stay alive while timed)."""
        raise NotImplementedError

    def sim_baseline(self, scene, num_worlds: int, device) -> SimBaseline:
        """bench sim's baseline: the same control step of E worlds outside the engine (a plain torch
        step on the Warp ``device``'s torch twin, or the simulator's own C stepping)."""
        raise NotImplementedError

    def bench_action(self, scene) -> np.ndarray:
        """(nu,) the action bench sim applies every step (default: the nominal action)."""
        return self.robot.nominal_action(scene)

    def substeps(self, scene) -> int:
        """Physics substeps per control step (bench sim counts them)."""
        raise NotImplementedError


@dataclass(frozen=True)
class Shapes:
    """One batch of solids for the 3-D viewer (wpcanode.viewer): ``kind`` "box" or "ellipsoid", centres (N, 3),
    half sizes (N, 3) or (3,) for all, rotations as unit quaternions (x, y, z, w) (N, 4) or None, an RGB colour
    (0-255) for all or one per solid (N, 3)."""

    kind: str
    centers: np.ndarray
    half_sizes: np.ndarray
    quaternions: np.ndarray | None = None
    colors: Any = (180, 180, 180)


class ViewFacet(Facet):
    """How a rollout of the robot is drawn: the pictures' floor and heading, the USD export, the 3-D viewer's
    solids (wpcanode.viewer)."""

    def lift(self, scene, positions: np.ndarray) -> np.ndarray:
        """(..., 3) world points of positions (..., d) of the state's position block (a planar robot's at its
        height above the floor; by default the missing coordinates are 0)."""
        pad = [(0, 0)] * (positions.ndim - 1) + [(0, 3 - positions.shape[-1])]
        return np.pad(positions, pad)

    def scene_shapes(self, scene, context: str, task: str) -> dict[str, Shapes]:
        """The still solids the robots move among in ``task`` under ``context`` (floors, patches, obstacles), by
        name; none by default."""
        return {}

    def body_shapes(self, scene, x: np.ndarray, e: np.ndarray, u: np.ndarray | None = None) -> dict[str, Shapes]:
        """The robots of states x (E, nx) with privileged e (E, ne) as solids, by part name, with the action u (E, nu)
        about to be applied where there is one (default: a 2 cm sphere at each position)."""
        start, stop = self.robot.layout.block("position")
        return {"body": Shapes("ellipsoid", self.lift(scene, x[:, start:stop]), np.full(3, 0.02))}

    def drawn_context(self, env) -> np.ndarray:
        """(E, .) the context the viewer's solids are drawn with (body_shapes' e): the privileged e by default; a robot
        whose true context holds more than e draws that (host copy)."""
        return env.privileged.numpy()

    def context_arrows(self, scene, x: np.ndarray, e: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """Arrows (origins (N, 3), vectors (N, 3)) that show the context acting on each robot (the quadrotor's
        wind), or None where the solids show it."""
        return None

    def draw_scene(self, ax, scene, context: str) -> None:
        """Draw what lies under the robot's top view (floors, obstacles) on a matplotlib axis; nothing by default."""

    def heading(self, x: np.ndarray) -> np.ndarray:
        """(..., 2) unit heading in the xy plane of states (..., nx), for the animation's arrows."""
        raise NotImplementedError

    def write_usd(self, path, rollout, scene, context: str) -> Path:
        """The rollout as time-sampled USD (usdview, Omniverse)."""
        raise NotImplementedError


class Robot(ABC):
    """A robot behind the engine: the core every part of the engine uses (the class attributes and the
    abstract methods below), and its facets, built with it: ``cli`` (CommandFacet), ``data``
    (DataFacet), ``control`` (ControlFacet), ``bench`` (BenchFacet), ``view`` (ViewFacet)."""

    name: ClassVar[str]
    layout: ClassVar[Layout]  # the observed state (the env's x), actions, privileged information
    model_blocks: ClassVar[tuple[str, ...]]  # the blocks a model uses by default (the paper's state)
    tasks: ClassVar[tuple[str, ...]]  # task names; the first is the default
    default_scene: ClassVar[str]  # scenes/<name>/<default_scene>.toml

    def __init__(self, cli: CommandFacet, data: DataFacet, control=None, bench=None, view=None):
        self.cli, self.data = cli, data
        self.control = control or ControlFacet()
        self.bench, self.view = bench or BenchFacet(), view or ViewFacet()
        for facet in (self.cli, self.data, self.control, self.bench, self.view):
            facet.robot = self

    def scenes_dir(self) -> Path:
        """scenes/<name>/, shipped inside the package as wpcanode.scenes."""
        return scenes_dir(self.name)

    @abstractmethod
    def load_scene(self, name_or_path: str | None = None, overrides: Sequence[str] = (), **options) -> Any:
        """The scene (scenes/<name>/<default_scene>.toml unless named); ``overrides`` are section.key=value."""

    @abstractmethod
    def make_env(
        self,
        scene,
        num_worlds: int,
        context: Any = None,
        device=None,
        max_steps: int | None = None,
        world_offset: int = 0,
    ) -> Env:
        """E worlds of this robot under ``context`` (None: its default, undisturbed) on ``device``."""

    @abstractmethod
    def make_task(self, scene, name: str, num_worlds: int, device) -> Task:
        """The task ``name`` (one of ``tasks``) for E worlds."""

    @abstractmethod
    def stage_cost(self, layout: Layout) -> StageCost:
        """The state cost for a model of ``layout`` (the robot's own layout for the oracle)."""

    @abstractmethod
    def oracle_dynamics(self, env: Env) -> Any:
        """MPPI's dynamics through the true simulator: ``rollout_costs(planner, x, z, reference)``."""

    @abstractmethod
    def action_bounds(self, scene) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) (nu,) of the env's actions."""

    @abstractmethod
    def nominal_action(self, scene) -> np.ndarray:
        """(nu,) the action MPPI's sequences start from and its magnitude term pulls towards."""


def scenes_dir(robot: str) -> Path:
    """scenes/<robot>/ (shipped inside the package as wpcanode.scenes)."""
    from importlib import resources

    return Path(str(resources.files("wpcanode.scenes"))) / robot


def resolve_file(robot: str, name_or_path: str, subdir: str = "", what: str = "scene") -> Path:
    """A .toml path as given, or scenes/<robot>/<subdir>/<name>.toml; ConfigError listing the known names."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    folder = scenes_dir(robot) / subdir
    candidate = folder / f"{name_or_path}.toml"
    if candidate.exists():
        return candidate
    known = sorted(f.stem for f in folder.glob("*.toml"))
    raise ConfigError(f"{name_or_path!r}: no such {robot} {what}; expected a .toml path or one of {', '.join(known)}")


# -- the registry ------------------------------------------------------------------------------
_ENTRIES: dict[str, str] = {}  # name -> "module:attribute"
_LOADED: dict[str, Robot] = {}


def register(name: str, entry: str) -> None:
    """Register a robot: ``entry`` is "package.module:attribute" of its Robot instance, imported on
    first use. Packages outside wpcanode register through the ``wpcanode.robots`` entry-point group."""
    _ENTRIES[name] = entry


def _discover() -> None:
    if _ENTRIES:
        return
    from .robots import BUILTIN

    for name, entry in BUILTIN.items():
        register(name, entry)
    for ep in metadata.entry_points(group="wpcanode.robots"):
        if ep.name not in _ENTRIES:
            register(ep.name, ep.value)


def robot_names() -> list[str]:
    """Registered robots, the default first."""
    _discover()
    from .robots import DEFAULT

    return sorted(_ENTRIES, key=lambda n: (n != DEFAULT, n))


def get_robot(name: str | None = None) -> Robot:
    """The registered robot ``name`` (default: the first of robot_names()), imported on first use."""
    from .core.warp_init import init_warp

    names = robot_names()
    name = name or names[0]
    if name not in _ENTRIES:
        raise ConfigError(f"--robot {name!r}: unknown robot; expected one of {', '.join(names)}")
    if name not in _LOADED:
        init_warp()
        module, _, attribute = _ENTRIES[name].partition(":")
        _LOADED[name] = getattr(importlib.import_module(module), attribute)
    return _LOADED[name]
