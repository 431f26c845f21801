"""Vector environment of E rolling robots on one Warp device (kernels/sphero/world.py).

``x`` (E, 6) is the observed state [x, y, cos, sin, vx, vy] (camera, 60 fps; velocity by finite
differences), ``privileged`` (E, 1) the relative friction under the robot; ``frame_positions``
(E, frames, 2) the camera's positions of every frame of the last control step (the tasks' metrics
use them). The true pose and velocity stay in ``pose`` and ``velocity``. ``step`` is one launch with
no host sync, so it can be captured (``capture_step``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...core.seeds import world_seeds
from ...kernels import status as sk
from ...kernels.sphero import world as sw
from ...robot import Layout
from .floors import FloorSpec, floor_table, parse_floor
from .scene import SpheroScene

STATE_NAMES = ("x", "y", "heading_cos", "heading_sin", "vx", "vy")
ACTION_NAMES = ("forward", "turn")
ACTION_UNITS = ("m/s", "rad")
PRIVILEGED_NAMES = ("friction",)
LAYOUT = Layout(
    STATE_NAMES, ACTION_NAMES, PRIVILEGED_NAMES, (("position", 0, 2), ("heading", 2, 4), ("velocity", 4, 6))
)


def params(scene: SpheroScene) -> sw.SpheroParams:
    r, f, s = scene.sphero, scene.floor, scene.simulation
    p = sw.SpheroParams()
    p.speed_gain, p.accel_max, p.heading_gain, p.turn_rate_max, p.drag = (
        r.speed_gain,
        r.accel_max,
        r.heading_gain,
        r.turn_rate_max,
        r.drag,
    )
    p.turn_per_grip = r.turn_per_grip
    p.mu, p.gravity = f.mu, 9.81
    p.half_length, p.half_width, p.restitution = f.length / 2 - r.radius, f.width / 2 - r.radius, f.restitution
    p.frame_dt, p.frames, p.substeps = s.frame_dt, s.frames, s.substeps
    p.position_noise, p.heading_noise = s.position_noise, s.heading_noise
    low, high = scene.action_bounds()
    p.action_low, p.action_high = wp.vec2(*low), wp.vec2(*high)
    return p


class SpheroEnv:
    """E rolling robots, each with its own floor (from the context) and RNG seed.

    Args:
        scene: the loaded scene.
        num_worlds: E >= 1.
        floor: one floor spec for every world (wpcanode.robots.sphero.floors) or a sequence of E.
        device: Warp device; None is Warp's default.
        max_steps: episode length in control steps (default: the task duration).
        world_offset: global index of world 0 (seeds follow it when worlds are split across processes).
    """

    def __init__(
        self,
        scene: SpheroScene,
        num_worlds: int,
        floor: str | Sequence[str] = "cloth",
        device=None,
        max_steps: int | None = None,
        world_offset: int = 0,
    ):
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, (int, np.integer)) or num_worlds < 1:
            raise ConfigError(f"num_worlds = {num_worlds!r}: expected an integer >= 1")
        self.scene, self.num_worlds, self.world_offset = scene, int(num_worlds), int(world_offset)
        self.device = wp.get_device(device)
        self.dt = scene.dt
        self.max_steps = int(max_steps if max_steps is not None else scene.episode_steps)
        if self.max_steps < 1:
            raise ConfigError(f"max_steps = {max_steps!r}: expected an integer >= 1")
        e, dev, frames = self.num_worlds, self.device, scene.simulation.frames
        self.params = params(scene)
        self.ranges = sw.InitialStateRanges()
        self.ranges.margin, self.ranges.speed_max = scene.collect.margin, scene.collect.speed_max
        self.x = wp.zeros((e, sw.STATE_WIDTH), dtype=float, device=dev)
        self.privileged = wp.zeros((e, sw.PRIVILEGED_WIDTH), dtype=float, device=dev)
        self.frame_positions = wp.zeros((e, frames, 2), dtype=float, device=dev)
        self.pose = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.velocity = wp.zeros(e, dtype=wp.vec2, device=dev)
        self.camera_last = wp.zeros(e, dtype=wp.vec2, device=dev)
        self.last_command = wp.zeros(e, dtype=wp.vec2, device=dev)
        self.seed = wp.zeros(e, dtype=wp.int32, device=dev)
        self.step_count = wp.zeros(e, dtype=wp.int32, device=dev)
        self.status = wp.full(e, int(sk.STATUS_TERMINATED), dtype=wp.int32, device=dev)
        self.world_floor = wp.zeros(e, dtype=wp.int32, device=dev)
        self._action_host = wp.zeros((e, sw.ACTION_WIDTH), dtype=float, device=dev)
        self._initial_state = wp.zeros((e, sw.STATE_WIDTH), dtype=float, device=dev)
        self._mask = wp.ones(e, dtype=wp.int32, device=dev)
        self._reset_seed = wp.zeros(e, dtype=wp.int32, device=dev)
        self._action_bounds = scene.action_bounds()
        self.set_floor(floor)

    # -- configuration -------------------------------------------------------------------------
    def set_floor(self, floor: str | Sequence[str]) -> None:
        """Every world's floor spec (takes effect at the next reset)."""
        specs = [floor] if isinstance(floor, str) else list(floor)
        parsed = [parse_floor(s, self.scene) for s in specs]
        if len(parsed) == 1:
            parsed = parsed * self.num_worlds
        if len(parsed) != self.num_worlds:
            raise ConfigError(f"floor: expected 1 or {self.num_worlds} specs, got {len(parsed)}")
        self.floor_specs: list[FloorSpec] = parsed
        base, patches, counts, first = floor_table(parsed)
        dev = self.device
        self.floor_base = wp.array(base, dtype=float, device=dev)
        self.floor_patch = wp.array(patches, dtype=float, device=dev)
        self.floor_patches = wp.array(counts, dtype=wp.int32, device=dev)
        self.floor_first = wp.array(np.array([first[s.text] for s in parsed], np.int32), dtype=wp.int32, device=dev)
        self.floor_choices = wp.array(np.array([len(s.floors) for s in parsed], np.int32), dtype=wp.int32, device=dev)

    def floor_inputs(self) -> list:
        return [self.floor_base, self.floor_patch, self.floor_patches]

    # -- episode control -----------------------------------------------------------------------
    def reset(self, seed: int | np.ndarray = 0, mask: np.ndarray | None = None, initial_state=None) -> None:
        """Reset the worlds selected by ``mask`` (E,) (all when None). seed: an int (per-world seeds from
        it and the global world index) or (E,) seeds. initial_state: (E, 6) rows [x, y, cos, sin, vx,
        vy], or None for random states on the table (collect's ranges)."""
        if np.isscalar(seed):
            seeds = world_seeds(int(seed), np.arange(self.num_worlds) + self.world_offset)
        else:
            seeds = np.asarray(seed, np.int32)
            if seeds.shape != (self.num_worlds,):
                raise ConfigError(f"seed: expected an int or {self.num_worlds} seeds, got shape {seeds.shape}")
        self._reset_seed.assign(seeds)
        if mask is None:
            self._mask.fill_(1)
        else:
            m = np.asarray(mask).astype(np.int32)
            if m.shape != (self.num_worlds,):
                raise ConfigError(f"mask: expected {self.num_worlds} values, got shape {m.shape}")
            self._mask.assign(m)
        use_initial = 0
        if initial_state is not None:
            rows = self._as_host_rows(initial_state, sw.STATE_WIDTH, "initial_state")
            if np.any(np.hypot(rows[:, 2], rows[:, 3]) < 1e-6):
                raise ConfigError("initial_state: expected a heading (cos, sin) of non-zero length in every row")
            self._initial_state.assign(rows)
            use_initial = 1
        wp.launch(
            sw.sphero_reset,
            dim=self.num_worlds,
            device=self.device,
            inputs=[
                self.params,
                *self.floor_inputs(),
                self.floor_first,
                self.floor_choices,
                self.ranges,
                use_initial,
                self._mask,
                self._reset_seed,
                self._initial_state,
            ],
            outputs=[
                self.world_floor,
                self.seed,
                self.pose,
                self.velocity,
                self.camera_last,
                self.last_command,
                self.step_count,
                self.status,
                self.x,
                self.privileged,
            ],
        )

    def step(self, actions) -> None:
        """Advance every live world by one control step. actions: (E, 2) [u_forward m/s, u_turn rad];
        device arrays and torch tensors are used as they are (NaN rows hold the last command, values out
        of range are clamped, both flagged in ``status``), host arrays are checked first."""
        if isinstance(actions, wp.array):
            command = actions
        elif type(actions).__module__.startswith("torch"):
            command = wp.from_torch(actions)
        else:
            self._action_host.assign(self._check_host_actions(actions))
            command = self._action_host
        if command.shape != (self.num_worlds, sw.ACTION_WIDTH):
            raise ConfigError(f"actions: expected shape ({self.num_worlds}, 2), got {command.shape}")
        wp.launch(
            sw.sphero_step,
            dim=self.num_worlds,
            device=self.device,
            inputs=[self.params, *self.floor_inputs(), self.world_floor, self.seed, self.max_steps, command],
            outputs=[
                self.pose,
                self.velocity,
                self.camera_last,
                self.last_command,
                self.step_count,
                self.status,
                self.x,
                self.privileged,
                self.frame_positions,
            ],
        )

    def capture_step(self, actions: wp.array):
        """Capture ``step(actions)`` as a graph (replay with wp.capture_launch), after one eager step."""
        self.step(actions)
        with wp.ScopedCapture(device=self.device) as capture:
            self.step(actions)
        return capture.graph

    # -- host-side checks ----------------------------------------------------------------------
    def _as_host_rows(self, values, width: int, name: str) -> np.ndarray:
        if isinstance(values, wp.array):
            values = values.numpy()
        elif type(values).__module__.startswith("torch"):
            values = values.detach().cpu().numpy()
        a = np.asarray(values, dtype=np.float64)
        if a.shape != (self.num_worlds, width):
            raise ConfigError(f"{name}: expected shape ({self.num_worlds}, {width}), got {a.shape}")
        bad = np.argwhere(~np.isfinite(a))
        if len(bad):
            r, c = bad[0]
            raise ConfigError(f"{name}[{r}, {c}] = {a[r, c]}: expected a finite number")
        return a.astype(np.float32)

    def _check_host_actions(self, actions) -> np.ndarray:
        a = self._as_host_rows(actions, sw.ACTION_WIDTH, "actions")
        low, high = self._action_bounds
        bad = np.argwhere((a < low) | (a > high))
        if len(bad):
            r, c = bad[0]
            raise ConfigError(
                f"actions[{r}, {c}] = {a[r, c]:g}: expected {ACTION_NAMES[c]} in [{low[c]:g}, {high[c]:g}] "
                f"{ACTION_UNITS[c]}"
            )
        return a

    # -- views ---------------------------------------------------------------------------------
    def torch_state(self):
        """Zero-copy torch view of x (E, 6)."""
        return wp.to_torch(self.x)

    def torch_privileged(self):
        """Zero-copy torch view of e (E, 1)."""
        return wp.to_torch(self.privileged)

    def done(self) -> np.ndarray:
        """(E,) bool: terminated worlds (host copy; syncs)."""
        return (self.status.numpy() & int(sk.STATUS_TERMINATED)) != 0


def states(positions, headings, velocities=None) -> np.ndarray:
    """(n, 6) observed states from positions (n, 2), headings (n,) rad and velocities (n, 2) (default 0)."""
    p = np.asarray(positions, np.float64).reshape(-1, 2)
    h = np.asarray(headings, np.float64).reshape(-1)
    v = np.zeros_like(p) if velocities is None else np.asarray(velocities, np.float64).reshape(-1, 2)
    return np.concatenate([p, np.cos(h)[:, None], np.sin(h)[:, None], v], axis=1).astype(np.float32)
