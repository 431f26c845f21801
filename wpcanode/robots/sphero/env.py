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
from ...core.worlds import VectorEnv
from ...kernels.sphero import world as sphero_kernels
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


def params(scene: SpheroScene) -> sphero_kernels.SpheroParams:
    r, f, s = scene.sphero, scene.floor, scene.simulation
    p = sphero_kernels.SpheroParams()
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


class SpheroEnv(VectorEnv):
    """E rolling robots, each with its own floor (from the context) and RNG seed.

    Args:
        scene: the loaded scene.
        num_worlds: E >= 1.
        floor: one floor spec for every world (wpcanode.robots.sphero.floors) or a sequence of E.
        device: Warp device; None is Warp's default.
        max_steps: episode length in control steps (default: the task duration).
        world_offset: global index of world 0 (seeds follow it when worlds are split across processes).
    """

    action_names, action_units = ACTION_NAMES, ACTION_UNITS

    def __init__(
        self,
        scene: SpheroScene,
        num_worlds: int,
        floor: str | Sequence[str] = "cloth",
        device=None,
        max_steps: int | None = None,
        world_offset: int = 0,
    ):
        self._setup(
            scene, num_worlds, device, max_steps, world_offset, sphero_kernels.STATE_WIDTH, sphero_kernels.ACTION_WIDTH
        )
        self._set_action_bounds(*scene.action_bounds())
        e, dev, frames = self.num_worlds, self.device, scene.simulation.frames
        self.params = params(scene)
        self.ranges = sphero_kernels.InitialStateRanges()
        self.ranges.margin, self.ranges.speed_max = scene.collect.margin, scene.collect.speed_max
        self.x = wp.zeros((e, sphero_kernels.STATE_WIDTH), dtype=float, device=dev)
        self.privileged = wp.zeros((e, sphero_kernels.PRIVILEGED_WIDTH), dtype=float, device=dev)
        self.frame_positions = wp.zeros((e, frames, 2), dtype=float, device=dev)
        self.pose = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.velocity = wp.zeros(e, dtype=wp.vec2, device=dev)
        self.camera_last = wp.zeros(e, dtype=wp.vec2, device=dev)
        self.last_command = wp.zeros(e, dtype=wp.vec2, device=dev)
        self.world_floor = wp.zeros(e, dtype=wp.int32, device=dev)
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
        use_initial = self._reset_inputs(seed, mask, initial_state, _check_headings)
        wp.launch(
            sphero_kernels.sphero_reset,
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
        command = self._command(actions)
        wp.launch(
            sphero_kernels.sphero_step,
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


def _check_headings(rows: np.ndarray) -> None:
    if np.any(np.hypot(rows[:, 2], rows[:, 3]) < 1e-6):
        raise ConfigError("initial_state: expected a heading (cos, sin) of non-zero length in every row")


def states(positions, headings, velocities=None) -> np.ndarray:
    """(n, 6) observed states from positions (n, 2), headings (n,) rad and velocities (n, 2) (default 0)."""
    p = np.asarray(positions, np.float64).reshape(-1, 2)
    h = np.asarray(headings, np.float64).reshape(-1)
    v = np.zeros_like(p) if velocities is None else np.asarray(velocities, np.float64).reshape(-1, 2)
    return np.concatenate([p, np.cos(h)[:, None], np.sin(h)[:, None], v], axis=1).astype(np.float32)
