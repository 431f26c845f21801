"""Vector environment of E pushing worlds on mujoco-warp (kernels/push/world.py around mujoco_warp.step).

``x`` (E, 4) is the observed box pose [x, y, cos, sin] after each push, ``privileged`` (E, 1) the
weight's position (m) the next push applies, ``pose`` (E,) the true [x, y, yaw]. One ``step`` is one
push: push_steps + settle_steps physics steps of every world, launches only. Outside a capture it
replays the push as one graph captured on first use (CUDA and, with Warp's CPU graphs, the CPU: a
push is ~300 launches per physics step eagerly); inside a capture (``capture_step``, ``eval --graph``)
it records the launches themselves.

The worlds' centres of mass are per-world Model fields (body_ipos, body_inertia, body_iquat,
body_invweight0 with a leading world dimension, mujoco_warp.put_model's batch_sizes) written by the
kernels, so a weight that moves mid-episode (time varying) needs no host call; body_invweight0, what
the contact regularisation reads, follows the weight exactly (the test checks it against
mujoco_warp.set_const).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import warp as wp

from ...core.config import ConfigError
from ...core.worlds import VectorEnv
from ...kernels.push import world as push_kernels
from ...robot import Layout
from .conditions import Condition, parse_condition
from .scene import PushScene

STATE_NAMES = ("x", "y", "heading_cos", "heading_sin")
ACTION_NAMES = ("u_len", "u_angle", "u_loc")
ACTION_UNITS = ("m", "rad", "m")
PRIVILEGED_NAMES = ("com_offset",)
LAYOUT = Layout(STATE_NAMES, ACTION_NAMES, PRIVILEGED_NAMES, (("position", 0, 2), ("heading", 2, 4)))
BATCHED_FIELDS = ("body_ipos", "body_inertia", "body_iquat", "body_invweight0")
NCONMAX, NJMAX = 16, 64  # per world: box-table (up to 8 corners) and pusher-box contacts, 3 rows each (elliptic)


def params(scene: PushScene) -> push_kernels.PushParams:
    m, p, c, lim = scene.model, scene.primitive, scene.camera, scene.limits
    prm = push_kernels.PushParams()
    prm.box_body = m.box_body
    prm.half_length, prm.half_width = m.half_size[0], m.half_size[1]
    prm.pusher_radius, prm.pusher_height, prm.park_height = m.pusher_radius, m.pusher_height, p.park_height
    prm.gap = p.gap
    prm.push_steps, prm.settle_steps, prm.kick_steps = scene.push_steps, scene.settle_steps, scene.kick_steps
    prm.kick_force = wp.vec3(*scene.disturbance.force)
    prm.mass_shell, prm.mass_weight = m.mass_shell, m.mass_weight
    prm.inertia0 = wp.vec3(*m.inertia0)
    low, high = scene.action_bounds()
    prm.action_low, prm.action_high = wp.vec3(*low), wp.vec3(*high)
    prm.position_noise, prm.heading_noise = c.position_noise, c.heading_noise
    prm.table_half, prm.tip_cos = lim.table_half, float(np.cos(np.radians(lim.tip_deg)))
    prm.start_range = scene.collect.start_range
    return prm


def load_mjmodel(scene: PushScene):
    import mujoco

    return mujoco.MjModel.from_xml_path(scene.model.xml)


class PushEnv(VectorEnv):
    """E pushing worlds, each with its own centre-of-mass condition and RNG seed.

    Args:
        scene: the loaded scene.
        num_worlds: E >= 1.
        condition: one --com spec for every world (wpcanode.robots.push.conditions) or a sequence of E.
        device: Warp device; None is Warp's default.
        max_steps: episode length in pushes (default: the task's).
        world_offset: global index of world 0 (seeds follow it when worlds are split across processes).
    """

    action_names, action_units = ACTION_NAMES, ACTION_UNITS

    def __init__(
        self,
        scene: PushScene,
        num_worlds: int,
        condition: str | Sequence[str] = "centred",
        device=None,
        max_steps: int | None = None,
        world_offset: int = 0,
    ):
        import mujoco_warp as mjw

        self._setup(
            scene, num_worlds, device, max_steps, world_offset, push_kernels.STATE_WIDTH, push_kernels.ACTION_WIDTH
        )
        self._set_action_bounds(*scene.action_bounds())
        e, dev = self.num_worlds, self.device
        self.params = params(scene)
        self.mjmodel = load_mjmodel(scene)
        with wp.ScopedDevice(dev):
            self.model = mjw.put_model(self.mjmodel, batch_sizes={f: e for f in BATCHED_FIELDS})
            self.data = mjw.make_data(self.mjmodel, nworld=e, nconmax=NCONMAX, njmax=NJMAX)
        self.x = wp.zeros((e, push_kernels.STATE_WIDTH), dtype=float, device=dev)
        self.privileged = wp.zeros((e, push_kernels.PRIVILEGED_WIDTH), dtype=float, device=dev)
        self.pose = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.last_command = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.weight_start = wp.zeros(e, dtype=float, device=dev)
        self.weight_after = wp.zeros(e, dtype=float, device=dev)
        self.weight_now = wp.zeros(e, dtype=float, device=dev)
        self.weight_across = wp.zeros(e, dtype=float, device=dev)  # m: the episode's, from its condition at reset
        self.plan = wp.zeros((e, push_kernels.PLAN_WIDTH), dtype=float, device=dev)
        self.kick = wp.zeros((e, self.mjmodel.nbody), dtype=wp.spatial_vector, device=dev)
        self.action = wp.zeros((e, push_kernels.ACTION_WIDTH), dtype=float, device=dev)
        self._reset_mask = wp.zeros(e, dtype=bool, device=dev)
        self._graph = None
        self.set_condition(condition)

    # -- configuration -------------------------------------------------------------------------
    def set_condition(self, condition: str | Sequence[str]) -> None:
        """Every world's condition (takes effect at the next reset)."""
        specs = [condition] if isinstance(condition, str) else list(condition)
        parsed = [parse_condition(s, self.scene) for s in specs]
        if len(parsed) == 1:
            parsed = parsed * self.num_worlds
        if len(parsed) != self.num_worlds:
            raise ConfigError(f"--com: expected 1 or {self.num_worlds} conditions, got {len(parsed)}")
        self.conditions: list[Condition] = parsed
        rows = [c.row() for c in parsed]
        dev = self.device
        self.choices = wp.array(np.stack([r[0] for r in rows]), dtype=float, device=dev)
        self.choice_count = wp.array(np.array([r[1] for r in rows], np.int32), dtype=wp.int32, device=dev)
        self.after_range = wp.array(np.stack([r[2] for r in rows]), dtype=float, device=dev)
        self.switch_step = wp.array(np.array([r[3] for r in rows], np.int32), dtype=wp.int32, device=dev)
        self.kicks = wp.array(np.stack([r[4] for r in rows]), dtype=wp.int32, device=dev)
        self.across = wp.array(np.array([r[5] for r in rows], np.float32), dtype=float, device=dev)
        self._graph = None  # the captured push reads these arrays

    # -- episode control -----------------------------------------------------------------------
    def reset(self, seed: int | np.ndarray = 0, mask: np.ndarray | None = None, initial_state=None) -> None:
        """Reset the worlds selected by ``mask`` (E,) (all when None). seed: an int (per-world seeds from
        it and the global world index) or (E,) seeds. initial_state: (E, 4) rows [x, y, cos, sin] (the
        box at rest there), or None for random poses (collect.start_range, any heading)."""
        import mujoco_warp as mjw

        use_initial = self._reset_inputs(seed, mask, initial_state, _check_headings)
        dev = self.device
        wp.launch(_mask_to_bool, dim=self.num_worlds, inputs=[self._mask], outputs=[self._reset_mask], device=dev)
        with wp.ScopedDevice(dev):
            mjw.reset_data(self.model, self.data, reset=self._reset_mask)
        m, d = self.model, self.data
        wp.launch(
            push_kernels.push_reset,
            dim=self.num_worlds,
            device=dev,
            inputs=[
                self.params,
                use_initial,
                self.scene.model.box_height,
                self._mask,
                self._reset_seed,
                self._initial_state,
                self.choices,
                self.choice_count,
                self.after_range,
                self.across,
            ],
            outputs=[
                self.seed,
                d.qpos,
                d.qvel,
                d.mocap_pos,
                self.weight_start,
                self.weight_after,
                self.weight_now,
                self.weight_across,
                self.last_command,
                self.step_count,
                self.status,
                self.pose,
                self.x,
                self.privileged,
                m.body_ipos,
                m.body_inertia,
                m.body_invweight0,
                m.body_iquat,
            ],
        )

    def step(self, actions) -> None:
        """One push of every live world. actions: (E, 3) [u_len m, u_angle rad, u_loc m]; device arrays
        and torch tensors are used as they are (NaN rows repeat the last push, values out of range are
        clamped, both flagged in ``status``), host arrays are checked first."""
        command = self._command(actions)
        if command.ptr != self.action.ptr:
            wp.copy(self.action, command)
        if self.device.is_capturing:
            self._push()
            return
        if self._graph is None:
            self._push()  # this push, eagerly (it loads every module); the capture only records
            with wp.ScopedCapture(device=self.device) as capture:
                self._push()
            self._graph = capture.graph
            return
        wp.capture_launch(self._graph)

    def _push(self) -> None:
        """The launches of one push: plan, travel, withdraw (and the disturbance), settle, observe."""
        with wp.ScopedDevice(self.device):  # mujoco_warp launches on the current device
            self._push_launches()

    def _push_launches(self) -> None:
        import mujoco_warp as mjw

        m, d, prm, dev = self.model, self.data, self.params, self.device
        wp.launch(
            push_kernels.push_begin,
            dim=self.num_worlds,
            device=dev,
            inputs=[
                prm,
                self.action,
                d.qpos,
                self.step_count,
                self.weight_start,
                self.weight_after,
                self.weight_across,
                self.switch_step,
            ],
            outputs=[
                self.last_command,
                self.status,
                self.weight_now,
                m.body_ipos,
                m.body_inertia,
                m.body_iquat,
                m.body_invweight0,
                self.plan,
                d.mocap_pos,
            ],
        )
        for k in range(1, prm.push_steps + 1):
            wp.launch(
                push_kernels.pusher_move,
                dim=self.num_worlds,
                device=dev,
                inputs=[self.plan, k, prm.push_steps],
                outputs=[d.mocap_pos],
            )
            mjw.step(m, d)
        wp.launch(
            push_kernels.pusher_park,
            dim=self.num_worlds,
            device=dev,
            inputs=[prm, self.step_count, self.kicks, self.status],
            outputs=[d.mocap_pos, self.kick],
        )
        shape = self.kick.shape
        for k in range(prm.settle_steps):
            if k in (0, prm.kick_steps):
                wp.launch(
                    push_kernels.apply_force,
                    dim=shape,
                    device=dev,
                    inputs=[self.kick, 1.0 if k == 0 else 0.0],
                    outputs=[d.xfrc_applied],
                )
            mjw.step(m, d)
        wp.launch(
            push_kernels.push_end,
            dim=self.num_worlds,
            device=dev,
            inputs=[
                prm,
                self.seed,
                self.max_steps,
                self.weight_start,
                self.weight_after,
                self.switch_step,
                d.qpos,
                d.qvel,
            ],
            outputs=[self.step_count, self.status, self.x, self.privileged, self.pose],
        )


@wp.kernel
def _mask_to_bool(mask: wp.array(dtype=wp.int32), out: wp.array(dtype=bool)):
    i = wp.tid()
    out[i] = mask[i] != 0


def _check_headings(rows: np.ndarray) -> None:
    if np.any(np.hypot(rows[:, 2], rows[:, 3]) < 1e-6):
        raise ConfigError("initial_state: expected a heading (cos, sin) of non-zero length in every row")


def states(positions, headings) -> np.ndarray:
    """(n, 4) observed states from positions (n, 2) and headings (n,) rad."""
    p = np.asarray(positions, np.float64).reshape(-1, 2)
    h = np.asarray(headings, np.float64).reshape(-1)
    return np.concatenate([p, np.cos(h)[:, None], np.sin(h)[:, None]], axis=1).astype(np.float32)
