"""Batched rolling robot (a Sphero BOLT stand-in): E worlds, one thread each, on a pool table whose
floor has high-friction cloth and low-friction paper patches.

Frames and units: the table's plane, x along its length, y across, origin at its centre, SI units.
The observed state row is x = [x, y, cos(heading), sin(heading), vx, vy], as an overhead camera
sees it at 60 frames per second (position and heading with camera noise, velocity as the finite
difference of the last two frames); one control step (15 Hz) is ``frames`` camera frames with the
command held. The action is [u_forward (m/s), u_turn (rad)]: the speed to drive at and the heading
change to make, relative to the heading when the command arrives.

The robot's own low-level controller, which the model never sees, runs every physics substep, and the
floor's grip g = mu g (mu = the cloth's mu times the relative friction under the robot) bounds what
it achieves:
  heading loop  w = clamp(k_heading wrap(heading_target - heading), +-min(turn_rate_max, turn_per_grip g)):
                the shell turns by friction, so it turns slower on paper
  speed loop    a_cmd = k_speed (u_forward [cos, sin](heading) - v); the ground transmits
                a = a_max tanh(|a_cmd| / a_max) a_cmd / |a_cmd|, a_max = min(accel_max, g) (the
                motors, and the grip): on paper the robot responds less, slides wide and overshoots
  rolling drag  a -= drag v;  the table's rails reflect the velocity across them (restitution)
The privileged e is the relative friction coefficient under the robot; it changes when the robot
crosses a patch boundary.
"""

import warp as wp

from ..status import (
    STATUS_ACTION_CLAMPED,
    STATUS_NONFINITE_ACTION,
    STATUS_NONFINITE_STATE,
    STATUS_TERMINATED,
    STATUS_TIME_LIMIT,
)

wp.set_module_options({"enable_backward": False})

STATE_WIDTH = 6
ACTION_WIDTH = 2
PRIVILEGED_WIDTH = 1
PATCH_WIDTH = 5  # [x_min, y_min, x_max, y_max, relative friction]

RESET_RNG_STREAM = wp.constant(1 << 20)
CAMERA_RNG_STREAM = wp.constant(1 << 24)  # + the frame index


@wp.struct
class SpheroParams:
    speed_gain: float  # 1/s, the hidden speed loop
    accel_max: float  # m/s^2, the motors' limit
    heading_gain: float  # 1/s, the hidden heading loop
    turn_rate_max: float  # rad/s
    turn_per_grip: float  # rad/s of turn rate per m/s^2 of grip
    drag: float  # 1/s, rolling resistance as a linear drag
    mu: float  # the cloth's friction coefficient (relative friction 1)
    gravity: float  # m/s^2
    half_length: float  # m, the table's half length minus the robot's radius (where the rails stop its centre)
    half_width: float  # m
    restitution: float  # of the rails
    frame_dt: float  # s between camera frames
    frames: int  # camera frames per control step
    substeps: int  # physics substeps per frame
    position_noise: float  # m, camera noise per frame (std)
    heading_noise: float  # rad, camera noise per frame (std)
    action_low: wp.vec2  # [u_forward m/s, u_turn rad]
    action_high: wp.vec2


@wp.struct
class InitialStateRanges:
    """The random initial state of data collection: anywhere on the table at least ``margin`` from the
    rails, any heading, a speed along it uniform in [0, speed_max]."""

    margin: float
    speed_max: float


@wp.func
def friction_at(
    floor_base: wp.array(dtype=float),
    floor_patch: wp.array3d(dtype=float),
    floor_patches: wp.array(dtype=wp.int32),
    f: int,
    p: wp.vec2,
) -> float:
    """The relative friction of floor f at p: the last patch that contains p, else the floor's base."""
    mu = floor_base[f]
    for k in range(floor_patches[f]):
        if (
            p[0] >= floor_patch[f, k, 0]
            and p[0] <= floor_patch[f, k, 2]
            and p[1] >= floor_patch[f, k, 1]
            and p[1] <= floor_patch[f, k, 3]
        ):
            mu = floor_patch[f, k, 4]
    return mu


@wp.func
def wrap_angle(a: float) -> float:
    """a in (-pi, pi]."""
    return wp.atan2(wp.sin(a), wp.cos(a))


@wp.func
def physics_substep(
    prm: SpheroParams, mu_rel: float, p: wp.vec2, v: wp.vec2, heading: float, target: float, speed_cmd: float, h: float
):
    """One substep of the hidden controller and the rolling body. Returns (p, v, heading)."""
    grip = mu_rel * prm.mu * prm.gravity
    turn_max = wp.min(prm.turn_rate_max, prm.turn_per_grip * grip)
    w = wp.clamp(prm.heading_gain * wrap_angle(target - heading), -turn_max, turn_max)
    heading = heading + w * h
    a = prm.speed_gain * (speed_cmd * wp.vec2(wp.cos(heading), wp.sin(heading)) - v)
    limit = wp.min(prm.accel_max, grip)  # the motors, and the traction the floor gives
    n = wp.length(a)
    if n > 1.0e-9:
        a = a * (limit * wp.tanh(n / limit) / n)
    a = a - prm.drag * v
    v = v + a * h
    p = p + v * h
    # the rails: the centre stops at half_length / half_width, the velocity across is reflected
    if p[0] > prm.half_length or p[0] < -prm.half_length:
        p = wp.vec2(wp.clamp(p[0], -prm.half_length, prm.half_length), p[1])
        v = wp.vec2(-prm.restitution * v[0], v[1])
    if p[1] > prm.half_width or p[1] < -prm.half_width:
        p = wp.vec2(p[0], wp.clamp(p[1], -prm.half_width, prm.half_width))
        v = wp.vec2(v[0], -prm.restitution * v[1])
    return p, v, wrap_angle(heading)


@wp.func
def control_step(
    prm: SpheroParams,
    floor_base: wp.array(dtype=float),
    floor_patch: wp.array3d(dtype=float),
    floor_patches: wp.array(dtype=wp.int32),
    f: int,
    cmd: wp.vec2,
    p: wp.vec2,
    v: wp.vec2,
    heading: float,
    mu_held: float,
):
    """One control step without the camera (the oracle's rollouts): ``frames`` x ``substeps`` physics
    substeps; mu_held >= 0 holds that relative friction, else the floor's under the robot. Returns
    (p, v, heading)."""
    target = heading + cmd[1]
    h = prm.frame_dt / float(prm.substeps)
    for _s in range(prm.frames * prm.substeps):
        mu = mu_held
        if mu < 0.0:
            mu = friction_at(floor_base, floor_patch, floor_patches, f, p)
        p, v, heading = physics_substep(prm, mu, p, v, heading, target, cmd[0], h)
    return p, v, heading


@wp.kernel
def sphero_step(
    # Model:
    prm: SpheroParams,
    floor_base: wp.array(dtype=float),
    floor_patch: wp.array3d(dtype=float),
    floor_patches: wp.array(dtype=wp.int32),
    world_floor: wp.array(dtype=wp.int32),
    seed: wp.array(dtype=wp.int32),
    max_steps: int,
    # Data in:
    command: wp.array2d(dtype=float),  # (E, 2)
    # Data in/out:
    pose: wp.array(dtype=wp.vec3),  # true [x, y, heading]
    velocity: wp.array(dtype=wp.vec2),  # true
    camera_last: wp.array(dtype=wp.vec2),  # the last frame's observed position
    last_command: wp.array(dtype=wp.vec2),
    step_count: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    # Data out:
    x: wp.array2d(dtype=float),  # (E, 6) observed
    privileged: wp.array2d(dtype=float),  # (E, 1) relative friction under the robot
    frame_positions: wp.array3d(dtype=float),  # (E, frames, 2) the observed position of every frame of this step
):
    i = wp.tid()
    flags = status[i]
    if flags & STATUS_TERMINATED:
        return
    raw = wp.vec2(command[i, 0], command[i, 1])
    cmd = last_command[i]
    if wp.isfinite(raw[0]) and wp.isfinite(raw[1]):
        cmd = wp.vec2(
            wp.clamp(raw[0], prm.action_low[0], prm.action_high[0]),
            wp.clamp(raw[1], prm.action_low[1], prm.action_high[1]),
        )
        if cmd[0] != raw[0] or cmd[1] != raw[1]:
            flags = flags | STATUS_ACTION_CLAMPED
        last_command[i] = cmd
    else:
        flags = flags | STATUS_NONFINITE_ACTION
    f = world_floor[i]
    s = pose[i]
    p = wp.vec2(s[0], s[1])
    heading = s[2]
    v = velocity[i]
    target = heading + cmd[1]
    h = prm.frame_dt / float(prm.substeps)
    step_k = step_count[i] + 1
    rng = wp.rand_init(seed[i], CAMERA_RNG_STREAM + step_k)
    seen = camera_last[i]
    seen_v = wp.vec2(0.0)
    for frame in range(prm.frames):
        for _s in range(prm.substeps):
            mu = friction_at(floor_base, floor_patch, floor_patches, f, p)
            p, v, heading = physics_substep(prm, mu, p, v, heading, target, cmd[0], h)
        now = p + prm.position_noise * wp.vec2(wp.randn(rng), wp.randn(rng))
        seen_v = (now - seen) / prm.frame_dt
        seen = now
        frame_positions[i, frame, 0] = now[0]
        frame_positions[i, frame, 1] = now[1]
    seen_heading = heading + prm.heading_noise * wp.randn(rng)
    step_count[i] = step_k
    if not (wp.isfinite(wp.dot(p, p) + wp.dot(v, v) + heading)):
        status[i] = flags | STATUS_NONFINITE_STATE | STATUS_TERMINATED
        return
    pose[i] = wp.vec3(p[0], p[1], heading)
    velocity[i] = v
    camera_last[i] = seen
    x[i, 0] = seen[0]
    x[i, 1] = seen[1]
    x[i, 2] = wp.cos(seen_heading)
    x[i, 3] = wp.sin(seen_heading)
    x[i, 4] = seen_v[0]
    x[i, 5] = seen_v[1]
    privileged[i, 0] = friction_at(floor_base, floor_patch, floor_patches, f, p)
    if step_k >= max_steps:
        flags = flags | STATUS_TIME_LIMIT | STATUS_TERMINATED
    status[i] = flags


@wp.kernel
def sphero_reset(
    # Model:
    prm: SpheroParams,
    floor_base: wp.array(dtype=float),
    floor_patch: wp.array3d(dtype=float),
    floor_patches: wp.array(dtype=wp.int32),
    floor_first: wp.array(dtype=wp.int32),  # (E,) the first of the world's candidate floors
    floor_choices: wp.array(dtype=wp.int32),  # (E,) how many consecutive floors it draws from (1: fixed)
    ranges: InitialStateRanges,
    use_initial_state: int,
    # Data in:
    mask: wp.array(dtype=wp.int32),
    reset_seed: wp.array(dtype=wp.int32),
    initial_state: wp.array2d(dtype=float),  # (E, 6) [x, y, cos, sin, vx, vy]
    # Data out:
    world_floor: wp.array(dtype=wp.int32),
    seed: wp.array(dtype=wp.int32),
    pose: wp.array(dtype=wp.vec3),
    velocity: wp.array(dtype=wp.vec2),
    camera_last: wp.array(dtype=wp.vec2),
    last_command: wp.array(dtype=wp.vec2),
    step_count: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    x: wp.array2d(dtype=float),
    privileged: wp.array2d(dtype=float),
):
    """Reset the worlds whose mask is 1: the given state (use_initial_state = 1) or a random one; the
    episode's floor draw; the camera's last frame consistent with the initial velocity; e_0."""
    i = wp.tid()
    if mask[i] == 0:
        return
    s = reset_seed[i]
    seed[i] = s
    rng = wp.rand_init(s, RESET_RNG_STREAM)
    f = floor_first[i] + wp.min(int(wp.randf(rng) * float(floor_choices[i])), floor_choices[i] - 1)
    world_floor[i] = f
    p = wp.vec2(initial_state[i, 0], initial_state[i, 1])
    heading = wp.atan2(initial_state[i, 3], initial_state[i, 2])
    v = wp.vec2(initial_state[i, 4], initial_state[i, 5])
    if use_initial_state == 0:
        lx = prm.half_length - ranges.margin
        ly = prm.half_width - ranges.margin
        p = wp.vec2(wp.randf(rng, -lx, lx), wp.randf(rng, -ly, ly))
        heading = wp.randf(rng, -wp.pi, wp.pi)
        v = wp.randf(rng) * ranges.speed_max * wp.vec2(wp.cos(heading), wp.sin(heading))
    pose[i] = wp.vec3(p[0], p[1], heading)
    velocity[i] = v
    camera_last[i] = p
    last_command[i] = wp.vec2(0.0)
    step_count[i] = 0
    status[i] = 0
    x[i, 0] = p[0]
    x[i, 1] = p[1]
    x[i, 2] = wp.cos(heading)
    x[i, 3] = wp.sin(heading)
    x[i, 4] = v[0]
    x[i, 5] = v[1]
    privileged[i, 0] = friction_at(floor_base, floor_patch, floor_patches, f, p)
