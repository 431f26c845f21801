"""Vector environment of E quadrotor worlds on one Warp device.

State lives in device arrays (structure of arrays, batched over worlds); ``x`` (E, 13) is the
observed state [p, v, q (x, y, z, w), w (body rates)] and ``privileged`` (E, 3) the wind force e_k
that the next step applies; both have zero-copy torch views. ``step`` is one kernel launch with no
host sync, so it can be captured in a graph (``capture_step``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...core.seeds import world_seeds
from ...kernels import status as sk
from ...kernels.quadrotor import winds as wk
from ...kernels.quadrotor import world as qk
from ...robot import Layout
from .scene import QuadrotorScene, VehicleConfig
from .winds import WindSpec, parse_wind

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


def vehicle_params(v: VehicleConfig) -> qk.QuadrotorParams:
    """Device struct of one vehicle (actuation matrix and its inverse, the mixer, from the layout)."""
    a = v.actuation_matrix()
    p = qk.QuadrotorParams()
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


class QuadrotorEnv:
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
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, (int, np.integer)) or num_worlds < 1:
            raise ConfigError(f"num_worlds = {num_worlds!r}: expected an integer >= 1")
        self.scene = scene
        self.num_worlds = int(num_worlds)
        self.world_offset = int(world_offset)
        self.device = wp.get_device(device)
        self.dt = scene.simulation.dt
        self.substeps = scene.simulation.substeps
        self.max_steps = int(max_steps if max_steps is not None else scene.episode_steps)
        if self.max_steps < 1:
            raise ConfigError(f"max_steps = {max_steps!r}: expected an integer >= 1")
        self.vehicles = list(vehicles) if vehicles else [scene.vehicle]
        index = np.zeros(self.num_worlds, np.int32) if vehicle_index is None else np.asarray(vehicle_index, np.int32)
        if index.shape != (self.num_worlds,) or index.min() < 0 or index.max() >= len(self.vehicles):
            raise ConfigError(f"vehicle_index: expected {self.num_worlds} integers in [0, {len(self.vehicles) - 1}]")
        self._vehicle_index = index
        e, dev = self.num_worlds, self.device
        self.params = wp.array([vehicle_params(v) for v in self.vehicles], dtype=qk.QuadrotorParams, device=dev)
        self.vehicle = wp.array(index, dtype=wp.int32, device=dev)
        self.wind_kind = wp.zeros(e, dtype=wp.int32, device=dev)
        self.wind_param = wp.zeros((e, wk.WIND_PARAM_WIDTH), dtype=float, device=dev)
        self.set_wind(wind)
        self.seed = wp.zeros(e, dtype=wp.int32, device=dev)
        self.x = wp.zeros((e, qk.STATE_WIDTH), dtype=float, device=dev)
        self.motor_speed = wp.zeros(e, dtype=wp.vec4, device=dev)
        self.rate_integral = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.last_command = wp.zeros(e, dtype=wp.vec4, device=dev)
        self.privileged = wp.zeros((e, qk.PRIVILEGED_WIDTH), dtype=float, device=dev)
        self.step_count = wp.zeros(e, dtype=wp.int32, device=dev)
        self.status = wp.full(e, int(sk.STATUS_TERMINATED), dtype=wp.int32, device=dev)
        self._action_host = wp.zeros((e, qk.ACTION_WIDTH), dtype=float, device=dev)
        self._initial_state = wp.zeros((e, qk.STATE_WIDTH), dtype=float, device=dev)
        self._mask = wp.ones(e, dtype=wp.int32, device=dev)
        self._reset_seed = wp.zeros(e, dtype=wp.int32, device=dev)
        c = scene.collect
        self.initial_ranges = qk.InitialStateRanges()
        self.initial_ranges.position_low = wp.vec3(*c.position_low)
        self.initial_ranges.position_high = wp.vec3(*c.position_high)
        self.initial_ranges.speed_max = c.speed_max
        self.initial_ranges.tilt_max = float(np.deg2rad(c.tilt_max_deg))
        self.initial_ranges.body_rate_max = c.body_rate_max
        low = np.array([v.action_low for v in self.vehicles])[index]
        high = np.array([v.action_high for v in self.vehicles])[index]
        self._action_bounds = (low, high)

    # -- configuration -------------------------------------------------------------------------
    def set_wind(self, wind: str | WindSpec | Sequence[str | WindSpec]) -> None:
        """Set every world's wind field (takes effect at the next reset)."""
        specs = [wind] if isinstance(wind, (str, WindSpec)) else list(wind)
        specs = [parse_wind(s, self.scene.winds) if isinstance(s, str) else s for s in specs]
        if len(specs) == 1:
            specs = specs * self.num_worlds
        if len(specs) != self.num_worlds:
            raise ConfigError(f"wind: expected 1 or {self.num_worlds} specs, got {len(specs)}")
        self.wind_specs = specs
        kinds = np.array([s.kind for s in specs], np.int32)
        rows = np.array([s.param for s in specs], np.float32)
        self.wind_kind.assign(kinds)
        self.wind_param.assign(rows)

    # -- episode control -----------------------------------------------------------------------
    def reset(self, seed: int | np.ndarray = 0, mask: np.ndarray | None = None, initial_state=None) -> None:
        """Reset the worlds selected by ``mask`` (E,) (all when None).

        seed: an int (per-world seeds derived from it and the global world index) or (E,) seeds.
        initial_state: (E, 13) rows [p, v, q xyzw, body rates] (array, tensor or wp.array), or None
            for the scene's random initial-state ranges.
        """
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
            self._initial_state.assign(self._as_host_rows(initial_state, qk.STATE_WIDTH, "initial_state"))
            use_initial = 1
        wp.launch(
            qk.quadrotor_reset,
            dim=self.num_worlds,
            inputs=[
                self.params,
                self.vehicle,
                self.wind_kind,
                self.dt,
                self.initial_ranges,
                use_initial,
                self._mask,
                self._reset_seed,
                self._initial_state,
            ],
            outputs=[
                self.wind_param,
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
        if isinstance(actions, wp.array):
            command = actions
        elif type(actions).__module__.startswith("torch"):
            command = wp.from_torch(actions)
        else:
            self._action_host.assign(self._check_host_actions(actions))
            command = self._action_host
        if command.shape != (self.num_worlds, qk.ACTION_WIDTH):
            raise ConfigError(f"actions: expected shape ({self.num_worlds}, 4), got {command.shape}")
        wp.launch(
            qk.quadrotor_step,
            dim=self.num_worlds,
            inputs=[
                self.params,
                self.vehicle,
                self.wind_kind,
                self.wind_param,
                self.seed,
                self.dt,
                self.substeps,
                self.max_steps,
                self.scene.simulation.position_limit,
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

    def capture_step(self, actions: wp.array):
        """Capture ``step(actions)`` as a graph (replay with wp.capture_launch); the step is
        launched once eagerly first so that the module is loaded."""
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
        a = self._as_host_rows(actions, qk.ACTION_WIDTH, "actions")
        low, high = self._action_bounds
        bad = np.argwhere((a < low) | (a > high))
        if len(bad):
            r, c = bad[0]
            raise ConfigError(
                f"actions[{r}, {c}] = {a[r, c]:g}: expected {ACTION_NAMES[c]} in [{low[r, c]:g}, {high[r, c]:g}] "
                f"{ACTION_UNITS[c]}"
            )
        return a

    # -- views ---------------------------------------------------------------------------------
    def torch_state(self):
        """Zero-copy torch view of x (E, 13)."""
        return wp.to_torch(self.x)

    def torch_privileged(self):
        """Zero-copy torch view of e (E, 3)."""
        return wp.to_torch(self.privileged)

    def hover_command(self) -> np.ndarray:
        """(E, 4) hover commands [m g, 0, 0, 0]."""
        thrust = np.array([v.hover_thrust for v in self.vehicles])[self._vehicle_index]
        return np.stack([thrust, np.zeros_like(thrust), np.zeros_like(thrust), np.zeros_like(thrust)], axis=1).astype(
            np.float32
        )

    def done(self) -> np.ndarray:
        """(E,) bool: terminated worlds (host copy; syncs)."""
        return (self.status.numpy() & int(sk.STATUS_TERMINATED)) != 0


def rest_states(n: int, positions=None) -> np.ndarray:
    """(n, 13) states at rest, level, at ``positions`` (n, 3) (default the origin)."""
    x = np.zeros((n, qk.STATE_WIDTH), np.float32)
    if positions is not None:
        x[:, :3] = positions
    x[:, 9] = 1.0
    return x
