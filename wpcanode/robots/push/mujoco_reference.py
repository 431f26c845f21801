"""The same pushes in MuJoCo's own C stepping: the independent reference of the tests (a single-world
model per centre of mass, compiled by MuJoCo from the MJCF with the weight geom moved, so MuJoCo, not
our kernels, computes the composite inertia) and bench sim's baseline (mujoco.rollout's thread pool
over E worlds). The pusher follows the path the env's kernels drive (kernels/push/world.py
pusher_paths, run on Warp's default device)."""

from __future__ import annotations

import os

import numpy as np
import warp as wp

from ...kernels.push import world as push_kernels
from ...robot import SimBaseline


def mujoco_model(scene, offset: float, tolerance: float | None = 1e-10, across: float = 0.0):
    """The scene's MjModel with the weight ``offset`` m along the box's long axis (and ``across`` m across it).
    ``tolerance``: the
    solver's, None for the MJCF's (its default 1e-8 stops MuJoCo C's float64 Newton early on a pusher
    sliding along the face, ~0.8 mm from the converged push, where mujoco-warp's float32 Newton, which
    stops on its own floor, lands on the converged one: the reference converges)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(scene.model.xml)
    for g in spec.geoms:
        if g.name == "weight":
            g.pos = [offset, across, 0.0]
    m = spec.compile()
    if tolerance is not None:
        m.opt.tolerance = tolerance
    return m


def pusher_paths(scene, poses: np.ndarray, actions: np.ndarray, device=None) -> np.ndarray:
    """(n, push_steps + 1, 3) the pusher's centre at every physics step of pushes ``actions`` (n, 3)
    from box poses (n, 3) [x, y, yaw], by the env's own kernel on ``device`` (default: Warp's; a GPU
    machine's Warp may have no CPU compiler)."""
    from .env import params

    n, device = len(poses), wp.get_device(device)
    path = wp.zeros((n, scene.push_steps + 1, 3), dtype=float, device=device)
    wp.launch(
        push_kernels.pusher_paths,
        dim=n,
        inputs=[
            params(scene),
            wp.array(np.asarray(poses, np.float32), dtype=wp.vec3, device=device),
            wp.array(np.asarray(actions, np.float32), dtype=float, device=device),
            wp.zeros((n, push_kernels.PLAN_WIDTH), dtype=float, device=device),
        ],
        outputs=[path],
        device=device,
    )
    return path.numpy().astype(np.float64)


def mocap_controls(scene, path: np.ndarray) -> np.ndarray:
    """(n, push_steps + settle_steps, 3) the mocap position of every physics step of one push: the
    path's steps 1..N, then parked above its end while the box settles."""
    park = path[:, -1:, :].copy()
    park[..., 2] = scene.primitive.park_height
    return np.concatenate([path[:, 1:], np.repeat(park, scene.settle_steps, axis=1)], axis=1)


def box_pose(data) -> np.ndarray:
    q = data.qpos
    return np.array([q[0], q[1], np.arctan2(2 * (q[3] * q[6] + q[4] * q[5]), 1 - 2 * (q[5] ** 2 + q[6] ** 2))])


def push_sequence(scene, offsets, start: np.ndarray, actions: np.ndarray, kicks=(), across: float = 0.0) -> np.ndarray:
    """One world in MuJoCo C: the box at rest at ``start`` [x, y, yaw], pushed by ``actions`` (P, 3)
    one after the other with the weight at ``offsets`` m (one value, or one per push: a weight that
    moves between pushes) along the long axis and ``across`` m across it, and the disturbance after the pushes in
    ``kicks``; returns the poses (P + 1, 3) before the first and after every push."""
    import mujoco

    actions = np.asarray(actions, np.float64)
    offsets = np.broadcast_to(np.asarray(offsets, np.float64), (len(actions),))
    models = {d: mujoco_model(scene, float(d), across=across) for d in np.unique(offsets)}
    m = models[offsets[0]]
    d = mujoco.MjData(m)
    box = scene.model.box_body
    d.qpos[:3] = [start[0], start[1], scene.model.box_height]
    d.qpos[3:7] = [np.cos(start[2] / 2), 0.0, 0.0, np.sin(start[2] / 2)]
    d.mocap_pos[0] = [start[0], start[1], scene.primitive.park_height]
    mujoco.mj_forward(m, d)
    poses = [box_pose(d)]
    for j, u in enumerate(actions):
        if models[offsets[j]] is not m:  # the weight moved: the same state in the other model
            spec = mujoco.mjtState.mjSTATE_INTEGRATION
            state = np.zeros(mujoco.mj_stateSize(m, spec))
            mujoco.mj_getState(m, d, state, spec)
            m = models[offsets[j]]
            d = mujoco.MjData(m)
            mujoco.mj_setState(m, d, state, spec)
        controls = mocap_controls(scene, pusher_paths(scene, poses[-1][None], u[None]))[0]
        for k, target in enumerate(controls):
            settle = k - scene.push_steps
            d.xfrc_applied[box] = 0.0
            if j in kicks and 0 <= settle < scene.kick_steps:
                d.xfrc_applied[box, :3] = scene.disturbance.force
            d.mocap_pos[0] = target
            mujoco.mj_step(m, d)
        poses.append(box_pose(d))
    return np.array(poses)


def mujoco_c_baseline(robot, scene, num_worlds: int) -> SimBaseline:
    """E worlds of one push each (bench sim's push from its bench state) through mujoco.rollout with
    one thread per CPU core, the weight centred, the MJCF's solver settings."""
    import mujoco
    from mujoco import rollout

    m = mujoco_model(scene, 0.0, tolerance=None)  # the scene's own solver settings
    threads = os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(threads)]
    d = datas[0]
    x0 = robot.bench.bench_state(scene, 1)[0]
    yaw = float(np.arctan2(x0[3], x0[2]))
    d.qpos[:3] = [x0[0], x0[1], scene.model.box_height]
    d.qpos[3:7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    d.mocap_pos[0] = [x0[0], x0[1], scene.primitive.park_height]
    mujoco.mj_forward(m, d)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, state, spec)
    initial = np.tile(state, (num_worlds, 1))
    action = np.asarray(robot.bench.bench_action(scene), np.float64)[None]
    controls = mocap_controls(scene, pusher_paths(scene, np.array([[x0[0], x0[1], yaw]]), action))
    out = np.zeros((num_worlds, controls.shape[1], len(state)))

    def step():
        rollout.rollout(
            m,
            datas,
            initial,
            controls,
            control_spec=int(mujoco.mjtState.mjSTATE_MOCAP_POS),
            state=out,
            persistent_pool=True,
        )

    return SimBaseline(
        "mujoco_c",
        f"MuJoCo {mujoco.__version__} C (mujoco.rollout, {threads} threads) of the same scene and push, CPU",
        step,
    )
