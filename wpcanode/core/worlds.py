"""The host-side plumbing every robot's vector env shares (wpcanode.robot.Env): the world count and
episode length checks, the per-world seeds and masks of a reset, the way an action comes in (a device
array or torch tensor as it is; a host array checked with one line), graph capture and zero-copy
views. A robot's env subclasses it and adds its arrays and its two kernels (reset, step)."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels import status as status_kernels
from .config import ConfigError
from .seeds import world_seeds


class VectorEnv:
    """E worlds on one Warp device. Subclasses call ``_setup`` first, then allocate ``x`` (E, nx) and
    ``privileged`` (E, ne) and implement ``reset`` (with ``_reset_inputs``) and ``step`` (with ``_command``)."""

    action_names: tuple[str, ...] = ()
    action_units: tuple[str, ...] = ()

    def _setup(
        self, scene, num_worlds, device, max_steps, world_offset: int, state_width: int, action_width: int
    ) -> None:
        """The common fields; then the subclass sets its action bounds (``_set_action_bounds``)."""
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, (int, np.integer)) or num_worlds < 1:
            raise ConfigError(f"num_worlds = {num_worlds!r}: expected an integer >= 1")
        self.scene, self.num_worlds, self.world_offset = scene, int(num_worlds), int(world_offset)
        self.device = wp.get_device(device)
        self.dt = scene.dt
        self.max_steps = int(max_steps if max_steps is not None else scene.episode_steps)
        if self.max_steps < 1:
            raise ConfigError(f"max_steps = {max_steps!r}: expected an integer >= 1")
        e, dev = self.num_worlds, self.device
        self.seed = wp.zeros(e, dtype=wp.int32, device=dev)
        self.step_count = wp.zeros(e, dtype=wp.int32, device=dev)
        self.status = wp.full(e, int(status_kernels.STATUS_TERMINATED), dtype=wp.int32, device=dev)
        self._action_host = wp.zeros((e, action_width), dtype=float, device=dev)
        self._initial_state = wp.zeros((e, state_width), dtype=float, device=dev)
        self._mask = wp.ones(e, dtype=wp.int32, device=dev)
        self._reset_seed = wp.zeros(e, dtype=wp.int32, device=dev)

    def _set_action_bounds(self, low, high) -> None:
        """The bounds host actions are checked against: (nu,) or per world (E, nu)."""
        shape = self._action_host.shape
        self._action_bounds = tuple(np.broadcast_to(np.asarray(b, np.float64), shape) for b in (low, high))

    def _reset_inputs(self, seed, mask, initial_state, check_rows=None) -> int:
        """Write a reset's per-world seeds (an int: derived from it and the global world index; or (E,)
        seeds), mask (E,) (None: all) and initial state rows (None: the robot's random ones) into the
        reset kernel's inputs; returns use_initial_state (0 or 1). ``check_rows(rows)`` may reject rows."""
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
        if initial_state is None:
            return 0
        rows = self._as_host_rows(initial_state, self._initial_state.shape[1], "initial_state")
        if check_rows is not None:
            check_rows(rows)
        self._initial_state.assign(rows)
        return 1

    def _command(self, actions) -> wp.array:
        """The step's (E, nu) command: a wp.array or torch tensor on the device as it is (no host sync;
        the kernel clamps and flags), a host array or list checked here with a one-line error."""
        if isinstance(actions, wp.array):
            command = actions
        elif type(actions).__module__.startswith("torch"):
            command = wp.from_torch(actions)
        else:
            self._action_host.assign(self._check_host_actions(actions))
            command = self._action_host
        if command.shape != self._action_host.shape:
            raise ConfigError(f"actions: expected shape {self._action_host.shape}, got {command.shape}")
        return command

    def capture_step(self, actions: wp.array):
        """Capture ``step(actions)`` as a graph (replay with wp.capture_launch); the step is launched
        once eagerly first so that the module is loaded."""
        self.step(actions)
        with wp.ScopedCapture(device=self.device) as capture:
            self.step(actions)
        return capture.graph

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
        a = self._as_host_rows(actions, self._action_host.shape[1], "actions")
        low, high = self._action_bounds
        bad = np.argwhere((a < low) | (a > high))
        if len(bad):
            r, c = bad[0]
            raise ConfigError(
                f"actions[{r}, {c}] = {a[r, c]:g}: expected {self.action_names[c]} in [{low[r, c]:g}, "
                f"{high[r, c]:g}] {self.action_units[c]}"
            )
        return a

    def torch_state(self):
        """Zero-copy torch view of x (E, nx)."""
        return wp.to_torch(self.x)

    def torch_privileged(self):
        """Zero-copy torch view of e (E, ne)."""
        return wp.to_torch(self.privileged)

    def done(self) -> np.ndarray:
        """(E,) bool: terminated worlds (host copy; syncs)."""
        return (self.status.numpy() & int(status_kernels.STATUS_TERMINATED)) != 0
