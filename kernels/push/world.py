"""Planar pushing on mujoco-warp (scenes/push/push.xml): E worlds of a box with an internal weight on a
table, pushed by a position-controlled pusher, one quasi-static push per control step.

Frames and units: the table's plane, x and y on it, z up, origin at its centre, SI units. The box's
frame has x along its long axis; its pushed face is the long face at y = -half_width, so a push at
angle 0 moves the box along its +y. The observed state row is x = [x, y, cos(theta), sin(theta)], as
the overhead camera sees the box's marker after the push (position and yaw with camera noise).

One push (an action [u_len m, u_angle rad, u_loc m]): the pusher appears ``gap`` in front of the face
at contact location u_loc (0 = the face's centre), its path tilted u_angle from the face normal, then
travels gap / cos(u_angle) + u_len along that direction in ``push_steps`` physics steps with a cosine
speed profile (it starts and stops at rest: quasi-static), withdraws (parked above the table) and the
box settles for ``settle_steps`` (the Disturbance condition's force acts in their first
``kick_steps``). The push is planned in the box's frame at its pose when the push starts.

The hidden centre of mass: the weight's position d along the box's long axis (the privileged e) and a across it
(toward the box's +y; a context outside e, constant per episode, 0 in the paper's conditions). The box body's
inertial fields are the composite of the shell (its centred inertia) and the weight at r = (d, a): centre of mass
c = m_w r / M, about it the inertia I0 + sum over shell and weight of m (|s|^2 1 - s s^T) with s their centres
relative to c (in the box's plane: no xz, yz products), diagonalised by a turn phi about z (tan 2 phi = 2 I_xy /
(I_xx - I_yy), |phi| <= pi / 4: body_inertia the principal moments, body_iquat the turn; a = 0 gives the box's axes,
the moments I0 + [0, 1, 1] (m_s c^2 + m_w (d - c)^2)), and the contact regularisation's body_invweight0 = (1 / M,
mean(1 / I)) (what mujoco_warp.set_const computes for a free body; tests/robots/push check them against MuJoCo
compiling the moved weight). Each world's weight follows its schedule: d_0 from its condition at reset, then (time
varying) d_after from the push ``switch_step`` on.
"""

import warp as wp

from ..status import (
    STATUS_ACTION_CLAMPED,
    STATUS_NONFINITE_ACTION,
    STATUS_NONFINITE_STATE,
    STATUS_OUT_OF_BOUNDS,
    STATUS_TERMINATED,
    STATUS_TIME_LIMIT,
)

wp.set_module_options({"enable_backward": False})

STATE_WIDTH = 4
ACTION_WIDTH = 3
PRIVILEGED_WIDTH = 1
PLAN_WIDTH = 6  # [start x, y, z, direction x, y, travel]
MAX_CHOICES = 4  # values a condition draws d_0 from
MAX_KICKS = 4  # pushes of a world that end with the disturbance force

RESET_RNG_STREAM = wp.constant(1 << 20)
CAMERA_RNG_STREAM = wp.constant(1 << 24)  # + the push index


@wp.struct
class PushParams:
    box_body: int  # the box's body index in the MuJoCo model
    half_length: float  # m, the box's half extents
    half_width: float
    pusher_radius: float  # m
    pusher_height: float  # m, the pusher's centre above the table
    park_height: float  # m, where the withdrawn pusher waits
    gap: float  # m, the pusher's start in front of the face
    push_steps: int  # physics steps of the pusher's travel
    settle_steps: int  # physics steps after it withdraws
    kick_steps: int  # of those, steps with the disturbance force
    kick_force: wp.vec3  # N, the disturbance (world frame)
    mass_shell: float  # kg
    mass_weight: float  # kg
    inertia0: wp.vec3  # kg m^2, shell and weight about their own centres (box axes)
    action_low: wp.vec3  # [u_len m, u_angle rad, u_loc m]
    action_high: wp.vec3
    position_noise: float  # m, the camera's noise (std)
    heading_noise: float  # rad
    table_half: float  # m: a box centre farther out than this left the table
    tip_cos: float  # cos of the tilt at which the box counts as tipped over
    start_range: float  # m, random initial positions in [-start_range, start_range]^2


@wp.func
def yaw_of(q0: float, q1: float, q2: float, q3: float) -> float:
    """Yaw of a MuJoCo quaternion (w, x, y, z)."""
    return wp.atan2(2.0 * (q0 * q3 + q1 * q2), 1.0 - 2.0 * (q2 * q2 + q3 * q3))


@wp.func
def composite_com(prm: PushParams, d: float, a: float) -> wp.vec2:
    """The box's centre of mass in its plane (box axes) with the weight at (d, a)."""
    mass = prm.mass_shell + prm.mass_weight
    return wp.vec2(prm.mass_weight * d / mass, prm.mass_weight * a / mass)


@wp.func
def composite_inertia(prm: PushParams, d: float, a: float) -> wp.vec4:
    """The box's principal moments of inertia about its centre of mass with the weight at (d, a), and the turn phi
    about z of their axes from the box's: [I_1, I_2, I_3, phi] (the module docstring)."""
    c = composite_com(prm, d, a)
    ex = d - c[0]
    ey = a - c[1]
    sx = prm.mass_shell * c[0] * c[0] + prm.mass_weight * ex * ex  # sum m s_x^2
    sy = prm.mass_shell * c[1] * c[1] + prm.mass_weight * ey * ey
    ixx = prm.inertia0[0] + sy
    iyy = prm.inertia0[1] + sx
    izz = prm.inertia0[2] + (sx + sy)
    ixy = -(prm.mass_shell * c[0] * c[1] + prm.mass_weight * ex * ey)
    phi = float(0.0)
    if ixy != 0.0:
        if ixx != iyy:
            phi = 0.5 * wp.atan(2.0 * ixy / (ixx - iyy))
        else:
            phi = wp.sign(ixy) * 0.25 * wp.pi
    cs = wp.cos(phi)
    sn = wp.sin(phi)
    i1 = cs * cs * ixx + sn * sn * iyy + 2.0 * sn * cs * ixy
    i2 = sn * sn * ixx + cs * cs * iyy - 2.0 * sn * cs * ixy
    return wp.vec4(i1, i2, izz, phi)


@wp.func
def write_weight(
    prm: PushParams,
    i: int,
    d: float,
    a: float,
    body_ipos: wp.array2d(dtype=wp.vec3),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    body_invweight0: wp.array2d(dtype=wp.vec2),
):
    """World i's box with the weight at (d, a): its centre of mass, principal inertia and axes, regularisation."""
    b = prm.box_body
    moments = composite_inertia(prm, d, a)
    c = composite_com(prm, d, a)
    body_ipos[i, b] = wp.vec3(c[0], c[1], 0.0)
    inertia = wp.vec3(moments[0], moments[1], moments[2])
    body_inertia[i, b] = inertia
    body_iquat[i, b] = wp.quat(wp.cos(0.5 * moments[3]), 0.0, 0.0, wp.sin(0.5 * moments[3]))  # (w, x, y, z)
    rot = (1.0 / inertia[0] + 1.0 / inertia[1] + 1.0 / inertia[2]) / 3.0
    body_invweight0[i, b] = wp.vec2(1.0 / (prm.mass_shell + prm.mass_weight), rot)


@wp.func
def weight_at(step: int, d_start: float, d_after: float, switch_step: int) -> float:
    """The weight's position during push ``step`` (0-based) of the episode."""
    if switch_step >= 0 and step >= switch_step:
        return d_after
    return d_start


@wp.func
def pusher_position(plan: wp.array2d(dtype=float), i: int, k: int, steps: int) -> wp.vec3:
    """The pusher's centre after physics step k of ``steps`` of the push (k = 0: its start)."""
    s = plan[i, 5] * 0.5 * (1.0 - wp.cos(wp.pi * float(k) / float(steps)))
    return wp.vec3(plan[i, 0] + s * plan[i, 3], plan[i, 1] + s * plan[i, 4], plan[i, 2])


@wp.func
def plan_push(prm: PushParams, px: float, py: float, yaw: float, u: wp.vec3) -> wp.spatial_vector:
    """[start x, y, z (unused), direction x, y, travel] of a push from the box's pose: the pusher
    travels gap / cos(u_angle) + u_len along the direction u_angle from the face normal, its centre
    gap + radius in front of the face at the start and touching the face at u_loc along it after
    gap / cos(u_angle)."""
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    dir_b = wp.vec2(wp.sin(u[1]), wp.cos(u[1]))  # box frame: the face normal is +y
    start_b = wp.vec2(u[2], -prm.half_width - prm.pusher_radius) - (prm.gap / dir_b[1]) * dir_b
    start = wp.vec2(px + c * start_b[0] - s * start_b[1], py + s * start_b[0] + c * start_b[1])
    direction = wp.vec2(c * dir_b[0] - s * dir_b[1], s * dir_b[0] + c * dir_b[1])
    travel = prm.gap / dir_b[1] + u[0]
    return wp.spatial_vector(start[0], start[1], 0.0, direction[0], direction[1], travel)


@wp.kernel
def push_begin(
    # Model:
    prm: PushParams,
    # Data in:
    command: wp.array2d(dtype=float),  # (E, 3)
    qpos: wp.array2d(dtype=float),
    step_count: wp.array(dtype=wp.int32),
    weight_start: wp.array(dtype=float),
    weight_after: wp.array(dtype=float),
    weight_across: wp.array(dtype=float),
    switch_step: wp.array(dtype=wp.int32),
    # Data in/out:
    last_command: wp.array(dtype=wp.vec3),
    status: wp.array(dtype=wp.int32),
    weight_now: wp.array(dtype=float),
    # Model out (batched per world):
    body_ipos: wp.array2d(dtype=wp.vec3),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    body_invweight0: wp.array2d(dtype=wp.vec2),
    # Data out:
    plan: wp.array2d(dtype=float),  # (E, PLAN_WIDTH)
    mocap_pos: wp.array2d(dtype=wp.vec3),
):
    """Check the command, move the weight if its schedule says so, plan the push and put the pusher at
    its start. A terminated world plans no travel (its pusher stays parked)."""
    i = wp.tid()
    flags = status[i]
    if flags & STATUS_TERMINATED:
        plan[i, 5] = 0.0
        return
    raw = wp.vec3(command[i, 0], command[i, 1], command[i, 2])
    u = last_command[i]
    if wp.isfinite(raw[0]) and wp.isfinite(raw[1]) and wp.isfinite(raw[2]):
        for j in range(3):
            u[j] = wp.clamp(raw[j], prm.action_low[j], prm.action_high[j])
        if u[0] != raw[0] or u[1] != raw[1] or u[2] != raw[2]:
            flags = flags | STATUS_ACTION_CLAMPED
        last_command[i] = u
    else:
        flags = flags | STATUS_NONFINITE_ACTION
    status[i] = flags
    d = weight_at(step_count[i], weight_start[i], weight_after[i], switch_step[i])
    if d != weight_now[i]:
        weight_now[i] = d
        write_weight(prm, i, d, weight_across[i], body_ipos, body_inertia, body_iquat, body_invweight0)
    yaw = yaw_of(qpos[i, 3], qpos[i, 4], qpos[i, 5], qpos[i, 6])
    p = plan_push(prm, qpos[i, 0], qpos[i, 1], yaw, u)
    for j in range(PLAN_WIDTH):
        plan[i, j] = p[j]
    plan[i, 2] = prm.pusher_height
    mocap_pos[i, 0] = pusher_position(plan, i, 0, prm.push_steps)


@wp.kernel
def pusher_move(
    # Data in:
    plan: wp.array2d(dtype=float),
    k: int,
    steps: int,
    # Data out:
    mocap_pos: wp.array2d(dtype=wp.vec3),
):
    i = wp.tid()
    if plan[i, 5] > 0.0:
        mocap_pos[i, 0] = pusher_position(plan, i, k, steps)


@wp.kernel
def pusher_park(
    # Model:
    prm: PushParams,
    # Data in:
    step_count: wp.array(dtype=wp.int32),
    kicks: wp.array2d(dtype=wp.int32),  # (E, MAX_KICKS) push indices with the disturbance, -1: none
    status: wp.array(dtype=wp.int32),
    # Data in/out:
    mocap_pos: wp.array2d(dtype=wp.vec3),
    # Data out:
    kick: wp.array2d(dtype=wp.spatial_vector),  # (E, nbody): the disturbance the settle steps apply
):
    """Withdraw the pusher (straight up to the park height) and set this push's disturbance force."""
    i = wp.tid()
    p = mocap_pos[i, 0]
    mocap_pos[i, 0] = wp.vec3(p[0], p[1], prm.park_height)
    f = wp.vec3(0.0)
    if not (status[i] & STATUS_TERMINATED):
        for j in range(MAX_KICKS):
            if kicks[i, j] == step_count[i]:
                f = prm.kick_force
    kick[i, prm.box_body] = wp.spatial_vector(f[0], f[1], f[2], 0.0, 0.0, 0.0)


@wp.kernel
def apply_force(
    # Data in:
    kick: wp.array2d(dtype=wp.spatial_vector),
    scale: float,
    # Data out:
    xfrc_applied: wp.array2d(dtype=wp.spatial_vector),
):
    i, b = wp.tid()
    xfrc_applied[i, b] = scale * kick[i, b]


@wp.kernel
def push_end(
    # Model:
    prm: PushParams,
    seed: wp.array(dtype=wp.int32),
    max_steps: int,
    weight_start: wp.array(dtype=float),
    weight_after: wp.array(dtype=float),
    switch_step: wp.array(dtype=wp.int32),
    # Data in:
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    # Data in/out:
    step_count: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    # Data out:
    x: wp.array2d(dtype=float),  # (E, 4) observed
    privileged: wp.array2d(dtype=float),  # (E, 1) the weight's position for the next push
    pose: wp.array(dtype=wp.vec3),  # (E,) true [x, y, yaw]
):
    """The camera's view after the push, the episode's bookkeeping and e for the next push."""
    i = wp.tid()
    flags = status[i]
    if flags & STATUS_TERMINATED:
        return
    step_k = step_count[i] + 1
    step_count[i] = step_k
    q0 = qpos[i, 3]
    q1 = qpos[i, 4]
    q2 = qpos[i, 5]
    q3 = qpos[i, 6]
    total = float(0.0)
    for j in range(7):
        total += qpos[i, j]
    for j in range(6):
        total += qvel[i, j]
    if not wp.isfinite(total):
        status[i] = flags | STATUS_NONFINITE_STATE | STATUS_TERMINATED
        return
    yaw = yaw_of(q0, q1, q2, q3)
    px = qpos[i, 0]
    py = qpos[i, 1]
    pose[i] = wp.vec3(px, py, yaw)
    rng = wp.rand_init(seed[i], CAMERA_RNG_STREAM + step_k)
    seen = yaw + prm.heading_noise * wp.randn(rng)
    x[i, 0] = px + prm.position_noise * wp.randn(rng)
    x[i, 1] = py + prm.position_noise * wp.randn(rng)
    x[i, 2] = wp.cos(seen)
    x[i, 3] = wp.sin(seen)
    privileged[i, 0] = weight_at(step_k, weight_start[i], weight_after[i], switch_step[i])
    up_z = 1.0 - 2.0 * (q1 * q1 + q2 * q2)  # the box's z axis, world z component
    if up_z < prm.tip_cos or wp.max(wp.abs(px), wp.abs(py)) > prm.table_half:
        flags = flags | STATUS_OUT_OF_BOUNDS | STATUS_TERMINATED
    if step_k >= max_steps:
        flags = flags | STATUS_TIME_LIMIT | STATUS_TERMINATED
    status[i] = flags


@wp.kernel
def push_reset(
    # Model:
    prm: PushParams,
    use_initial_state: int,
    box_height: float,  # m, the box centre's height at rest
    # Data in:
    mask: wp.array(dtype=wp.int32),
    reset_seed: wp.array(dtype=wp.int32),
    initial_state: wp.array2d(dtype=float),  # (E, 4) [x, y, cos, sin]
    choices: wp.array2d(dtype=float),  # (E, MAX_CHOICES) values d_0 is drawn from
    choice_count: wp.array(dtype=wp.int32),  # (E,) how many (0: uniform in [choices[0], choices[1]])
    after_range: wp.array2d(dtype=float),  # (E, 2) d_after uniform in it
    across: wp.array(dtype=float),  # (E,) the weight's offset across the long axis
    # Data out:
    seed: wp.array(dtype=wp.int32),
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    mocap_pos: wp.array2d(dtype=wp.vec3),
    weight_start: wp.array(dtype=float),
    weight_after: wp.array(dtype=float),
    weight_now: wp.array(dtype=float),
    weight_across: wp.array(dtype=float),
    last_command: wp.array(dtype=wp.vec3),
    step_count: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    pose: wp.array(dtype=wp.vec3),
    x: wp.array2d(dtype=float),
    privileged: wp.array2d(dtype=float),
    body_ipos: wp.array2d(dtype=wp.vec3),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_invweight0: wp.array2d(dtype=wp.vec2),
    body_iquat: wp.array2d(dtype=wp.quat),
):
    """Reset the worlds whose mask is 1 (after mujoco_warp.reset_data): the box at rest at the given
    pose (use_initial_state = 1) or a random one, the weight's draws, the pusher parked, e_0."""
    i = wp.tid()
    if mask[i] == 0:
        return
    s = reset_seed[i]
    seed[i] = s
    rng = wp.rand_init(s, RESET_RNG_STREAM)
    n = choice_count[i]
    d = float(0.0)
    if n > 0:
        d = choices[i, wp.min(int(wp.randf(rng) * float(n)), n - 1)]
    else:
        d = wp.randf(rng, choices[i, 0], choices[i, 1])
    after = wp.randf(rng, after_range[i, 0], after_range[i, 1])
    px = initial_state[i, 0]
    py = initial_state[i, 1]
    yaw = wp.atan2(initial_state[i, 3], initial_state[i, 2])
    if use_initial_state == 0:
        px = wp.randf(rng, -prm.start_range, prm.start_range)
        py = wp.randf(rng, -prm.start_range, prm.start_range)
        yaw = wp.randf(rng, -wp.pi, wp.pi)
    qpos[i, 0] = px
    qpos[i, 1] = py
    qpos[i, 2] = box_height
    qpos[i, 3] = wp.cos(0.5 * yaw)
    qpos[i, 4] = 0.0
    qpos[i, 5] = 0.0
    qpos[i, 6] = wp.sin(0.5 * yaw)
    for j in range(6):
        qvel[i, j] = 0.0
    mocap_pos[i, 0] = wp.vec3(px, py, prm.park_height)
    weight_start[i] = d
    weight_after[i] = after
    weight_now[i] = d
    weight_across[i] = across[i]
    write_weight(prm, i, d, across[i], body_ipos, body_inertia, body_iquat, body_invweight0)
    last_command[i] = wp.vec3(0.0)
    step_count[i] = 0
    status[i] = 0
    pose[i] = wp.vec3(px, py, yaw)
    x[i, 0] = px
    x[i, 1] = py
    x[i, 2] = wp.cos(yaw)
    x[i, 3] = wp.sin(yaw)
    privileged[i, 0] = d


@wp.kernel
def pusher_paths(
    # Model:
    prm: PushParams,
    # Data in:
    poses: wp.array(dtype=wp.vec3),  # (E,) [x, y, yaw] of the box at the push's start
    actions: wp.array2d(dtype=float),  # (E, 3), inside the bounds
    # Data out:
    plan: wp.array2d(dtype=float),  # (E, PLAN_WIDTH) scratch
    path: wp.array3d(dtype=float),  # (E, push_steps + 1, 3): the pusher's centre at every step
):
    """The pushes' pusher paths, as push_begin and pusher_move drive them (for MuJoCo C references)."""
    i = wp.tid()
    s = poses[i]
    p = plan_push(prm, s[0], s[1], s[2], wp.vec3(actions[i, 0], actions[i, 1], actions[i, 2]))
    for j in range(PLAN_WIDTH):
        plan[i, j] = p[j]
    plan[i, 2] = prm.pusher_height
    for k in range(prm.push_steps + 1):
        q = pusher_position(plan, i, k, prm.push_steps)
        for j in range(3):
            path[i, k, j] = q[j]
