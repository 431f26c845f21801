"""Vector environment of E quadrotor worlds on one Warp device.

State lives in device arrays (structure of arrays, batched over worlds); ``x`` (E, 13) is the
observed state [p, v, q (x, y, z, w), w (body rates)] and ``privileged`` (E, 3) the wind force e_k
that the next step applies; both have zero-copy torch views. ``step`` is one kernel launch with no
host sync, so it can be captured in a graph (``capture_step``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...core.worlds import VectorEnv
from ...kernels.quadrotor import winds as wind_kernels
from ...kernels.quadrotor import world as quadrotor_kernels
from ...robot import Layout
from .scene import QuadrotorScene, VehicleConfig
from .winds import MAX_TABLE_FORCE, WindSpec, parse_wind

STATE_NAMES = ("px", "py", "pz", "vx", "vy", "vz", "qx", "qy", "qz", "qw", "rate_x", "rate_y", "rate_z")
ACTION_NAMES = ("thrust", "wx", "wy", "wz")
PRIVILEGED_NAMES = ("wind_fx", "wind_fy", "wind_fz")
ACTION_UNITS = ("N", "rad/s", "rad/s", "rad/s")
LAYOUT = Layout(
    STATE_NAMES,
    ACTION_NAMES,
    PRIVILEGED_NAMES,
    (("position", 0, 3), ("velocity", 3, 6), ("quaternion", 6, 10), ("body_rate", 10, 13)),
)


def vehicle_params(v: VehicleConfig) -> quadrotor_kernels.QuadrotorParams:
    """Device struct of one vehicle (actuation matrix and its inverse, the mixer, from the layout)."""
    a = v.actuation_matrix()
    p = quadrotor_kernels.QuadrotorParams()
    p.mass = v.mass
    p.inertia = wp.vec3(*v.inertia)
    p.gravity = v.gravity
    p.actuation = wp.mat44(*a.flatten())
    p.mixer = wp.mat44(*np.linalg.inv(a).flatten())
    p.thrust_coefficient = v.thrust_coefficient
    p.motor_speed_min = v.motor_speed_min
    p.motor_speed_max = v.motor_speed_max
    p.motor_time_constant = v.motor_time_constant
    p.rate_kp = wp.vec3(*v.rate_kp)
    p.rate_ki = wp.vec3(*v.rate_ki)
    p.rate_integral_limit = wp.vec3(*v.rate_integral_limit)
    p.action_low = wp.vec4(*v.action_low)
    p.action_high = wp.vec4(*v.action_high)
    return p


class QuadrotorEnv(VectorEnv):
    """E quadrotor worlds, each with its own vehicle row, wind field and RNG seed.

    Args:
        scene: the loaded scene (simulation rates, winds, collection ranges, default vehicle).
        num_worlds: E >= 1.
        wind: one spec for every world (see wpcanode.winds) or a sequence of E specs.
        device: Warp device ("cpu", "cuda:0", ...); None is Warp's default.
        max_steps: episode length in control steps (default: the task duration).
        vehicles: distinct vehicles (default: the scene's), with ``vehicle_index`` (E,) picking each
            world's row.
        world_offset: global index of world 0 (for seeds when worlds are split across processes).
    """

    action_names, action_units = ACTION_NAMES, ACTION_UNITS

    def __init__(
        self,
        scene: QuadrotorScene,
        num_worlds: int,
        wind: str | WindSpec | Sequence[str | WindSpec] = "none",
        device: str | None = None,
        max_steps: int | None = None,
        vehicles: Sequence[VehicleConfig] | None = None,
        vehicle_index: Sequence[int] | np.ndarray | None = None,
        world_offset: int = 0,
    ):
        self._setup(
            scene,
            num_worlds,
            device,
            max_steps,
            world_offset,
            quadrotor_kernels.STATE_WIDTH,
            quadrotor_kernels.ACTION_WIDTH,
        )
        self.vehicles = list(vehicles) if vehicles else [scene.vehicle]
        index = np.zeros(self.num_worlds, np.int32) if vehicle_index is None else np.asarray(vehicle_index, np.int32)
        if index.shape != (self.num_worlds,) or index.min() < 0 or index.max() >= len(self.vehicles):
            raise ConfigError(f"vehicle_index: expected {self.num_worlds} integers in [0, {len(self.vehicles) - 1}]")
        self._vehicle_index = index
        self._set_action_bounds(
            np.array([v.action_low for v in self.vehicles])[index],
            np.array([v.action_high for v in self.vehicles])[index],
        )
        self.substeps = scene.simulation.substeps
        self.ground = -math.inf  # z (ENU, m) of a ground plane the bodies rest on (none: the paper's tasks fly
        # about z = 0); the simulated vehicle puts its pad there
        e, dev = self.num_worlds, self.device
        self.params = wp.array(
            [vehicle_params(v) for v in self.vehicles], dtype=quadrotor_kernels.QuadrotorParams, device=dev
        )
        self.vehicle = wp.array(index, dtype=wp.int32, device=dev)
        self.wind_kind = wp.zeros(e, dtype=wp.int32, device=dev)
        self.wind_param = wp.zeros((e, wind_kernels.WIND_PARAM_WIDTH), dtype=float, device=dev)
        self.wind_draw = wp.zeros(e, dtype=float, device=dev)  # the episode's draw of the training range (N)
        self.set_wind(wind)
        self.x = wp.zeros((e, quadrotor_kernels.STATE_WIDTH), dtype=float, device=dev)
        self.motor_speed = wp.zeros(e, dtype=wp.vec4, device=dev)
        self.rate_integral = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.last_command = wp.zeros(e, dtype=wp.vec4, device=dev)
        self.privileged = wp.zeros((e, quadrotor_kernels.PRIVILEGED_WIDTH), dtype=float, device=dev)
        c = scene.collect
        self.initial_ranges = quadrotor_kernels.InitialStateRanges()
        self.initial_ranges.position_low = wp.vec3(*c.position_low)
        self.initial_ranges.position_high = wp.vec3(*c.position_high)
        self.initial_ranges.speed_max = c.speed_max
        self.initial_ranges.tilt_max = float(np.deg2rad(c.tilt_max_deg))
        self.initial_ranges.body_rate_max = c.body_rate_max

    # -- configuration -------------------------------------------------------------------------
    def set_wind(self, wind: str | WindSpec | Sequence[str | WindSpec]) -> None:
        """Set every world's wind field (takes effect at the next reset)."""
        specs = [wind] if isinstance(wind, (str, WindSpec)) else list(wind)
        specs = [parse_wind(s, self.scene.winds, self.dt) if isinstance(s, str) else s for s in specs]
        if len(specs) == 1:
            specs = specs * self.num_worlds
        if len(specs) != self.num_worlds:
            raise ConfigError(f"wind: expected 1 or {self.num_worlds} specs, got {len(specs)}")
        self.wind_specs = specs
        kinds = np.array([s.kind for s in specs], np.int32)
        rows = np.array([s.param for s in specs], np.float32)
        # winds as data: one table row per distinct series, one per world for ``external``
        tables, index = [], {}
        for w, spec in enumerate(specs):
            if spec.kind != int(wind_kernels.WIND_TABLE):
                continue
            key = ("external", w) if spec.external else id(spec.table)
            if key not in index:
                index[key] = len(tables)
                tables.append(np.zeros((1, 3), np.float32) if spec.external else spec.table)
            rows[w, wind_kernels.TABLE_ROW], rows[w, wind_kernels.TABLE_LENGTH] = index[key], len(tables[index[key]])
        longest = max((len(t) for t in tables), default=1)
        table = np.zeros((max(len(tables), 1), longest, 3), np.float32)
        for r, t in enumerate(tables):
            table[r, : len(t)], table[r, len(t) :] = t, t[-1]
        self.wind_table = wp.array(table, dtype=wp.vec3, device=self.device)
        self._external = np.array([s.external for s in specs])
        self.wind_kind.assign(kinds)
        self.wind_param.assign(rows)

    def set_wind_forces(self, forces) -> None:
        """The wind of the coming control step for every world of an ``external`` wind: (E, 3) N,
        ENU (also what the privileged information e reports for it)."""
        if not self._external.all():
            raise ConfigError("set_wind_forces: expected every world's wind to be 'external'")
        f = np.asarray(forces, np.float32)
        if f.shape != (self.num_worlds, 3) or not np.all(np.isfinite(f)) or np.abs(f).max() > MAX_TABLE_FORCE:
            raise ConfigError(
                f"set_wind_forces: expected ({self.num_worlds}, 3) finite forces of at most {MAX_TABLE_FORCE:g} N"
            )
        self.wind_table.assign(f.reshape(self.num_worlds, 1, 3))
        self.privileged.assign(f)  # e is the wind force (PRIVILEGED_WIDTH = 3)

    # -- episode control -----------------------------------------------------------------------
    def reset(self, seed: int | np.ndarray = 0, mask: np.ndarray | None = None, initial_state=None) -> None:
        """Reset the worlds selected by ``mask`` (E,) (all when None).

        seed: an int (per-world seeds derived from it and the global world index) or (E,) seeds.
        initial_state: (E, 13) rows [p, v, q xyzw, body rates] (array, tensor or wp.array), or None
            for the scene's random initial-state ranges.
        """
        use_initial = self._reset_inputs(seed, mask, initial_state)
        wp.launch(
            quadrotor_kernels.quadrotor_reset,
            dim=self.num_worlds,
            inputs=[
                self.params,
                self.vehicle,
                self.wind_kind,
                self.wind_param,
                self.wind_table,
                self.dt,
                self.initial_ranges,
                use_initial,
                self._mask,
                self._reset_seed,
                self._initial_state,
            ],
            outputs=[
                self.wind_draw,
                self.seed,
                self.x,
                self.motor_speed,
                self.rate_integral,
                self.last_command,
                self.privileged,
                self.step_count,
                self.status,
            ],
            device=self.device,
        )

    def step(self, actions) -> None:
        """Advance every live world by one control step.

        actions: (E, 4) [T N, wx, wy, wz rad/s]. A wp.array or torch tensor on the device is used
        as is, with no host sync (NaN rows hold the last valid command, out-of-range values are
        clamped, both flagged in ``status``); a numpy array or list is checked on the host first
        and rejected with a one-line error.
        """
        command = self._command(actions)
        wp.launch(
            quadrotor_kernels.quadrotor_step,
            dim=self.num_worlds,
            inputs=[
                self.params,
                self.vehicle,
                self.wind_kind,
                self.wind_param,
                self.wind_table,
                self.seed,
                self.dt,
                self.substeps,
                self.max_steps,
                self.scene.simulation.position_limit,
                self.ground,
                self.wind_draw,
                command,
            ],
            outputs=[
                self.x,
                self.motor_speed,
                self.rate_integral,
                self.last_command,
                self.privileged,
                self.step_count,
                self.status,
            ],
            device=self.device,
        )

    # -- views ---------------------------------------------------------------------------------
    def hover_command(self) -> np.ndarray:
        """(E, 4) hover commands [m g, 0, 0, 0]."""
        thrust = np.array([v.hover_thrust for v in self.vehicles])[self._vehicle_index]
        return np.stack([thrust, np.zeros_like(thrust), np.zeros_like(thrust), np.zeros_like(thrust)], axis=1).astype(
            np.float32
        )


def rest_states(n: int, positions=None) -> np.ndarray:
    """(n, 13) states at rest, level, at ``positions`` (n, 3) (default the origin)."""
    x = np.zeros((n, quadrotor_kernels.STATE_WIDTH), np.float32)
    if positions is not None:
        x[:, :3] = positions
    x[:, 9] = 1.0
    return x
