"""Batched quadrotor world: E vehicles, one thread each, each world with its own parameters
(``params[vehicle[w]]``: a table of distinct vehicles and every world's row in it).

Frames and units: world ENU (z up), body FLU, SI units. Quaternions are Warp's (x, y, z, w),
body -> world. The observed state row is x = [p (3), v (3), q (4), w (3)] (w the body rates, what
an IMU measures; the paper's model state is [p, v, q]); the motor speeds and the rate controller's
integral are the rest of the physical state.

One control step (dt, command held) runs ``substeps`` physics substeps, each:
  PI body-rate controller -> mixer (inverse actuation matrix) -> motors (first-order lag,
  saturation) -> actuation matrix -> rigid body (gyroscopic term, wind force at the centre of mass).
The wind of the next step is evaluated at the end of the step, so ``privileged[w]`` always holds the
force the next step will apply (the paper's e_k for the state x_k).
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
from .winds import UNIFORM_HIGH, UNIFORM_LOW, WIND_UNIFORM_CONSTANT, wind_force

wp.set_module_options({"enable_backward": False})

STATE_WIDTH = 13
ACTION_WIDTH = 4
PRIVILEGED_WIDTH = 3

# RNG streams (offsets for wp.rand_init) of the reset draws.
RESET_RNG_STREAM = wp.constant(1 << 20)


@wp.struct
class QuadrotorParams:
    mass: float  # kg
    inertia: wp.vec3  # principal moments, kg m^2, body FLU
    gravity: float  # m/s^2, along -z
    actuation: wp.mat44  # motor thrusts (N) -> [T (N), tau_x, tau_y, tau_z (N m)]
    mixer: wp.mat44  # inverse of actuation
    thrust_coefficient: float  # N / (rad/s)^2
    motor_speed_min: float  # rad/s
    motor_speed_max: float  # rad/s
    motor_time_constant: float  # s
    rate_kp: wp.vec3  # 1/s
    rate_ki: wp.vec3  # 1/s^2
    rate_integral_limit: wp.vec3  # rad
    action_low: wp.vec4  # [T (N), wx, wy, wz (rad/s)]
    action_high: wp.vec4


@wp.struct
class InitialStateRanges:
    """Uniform ranges of the random initial state (data collection)."""

    position_low: wp.vec3
    position_high: wp.vec3
    speed_max: float  # per velocity component, m/s
    tilt_max: float  # roll and pitch, rad
    body_rate_max: float  # per component, rad/s


@wp.func
def rate_controller_step(
    params: QuadrotorParams,
    rate_cmd: wp.vec3,
    rate: wp.vec3,
    integral: wp.vec3,
    saturated: bool,
    dt: float,
):
    """PI body-rate controller with gyroscopic feed-forward; conditional integration and a clamp
    on the integral are the anti-windup. Returns (torque N m, integral rad)."""
    err = rate_cmd - rate
    new_integral = integral
    if not saturated:
        new_integral = integral + err * dt
        lim = params.rate_integral_limit
        new_integral = wp.vec3(
            wp.clamp(new_integral[0], -lim[0], lim[0]),
            wp.clamp(new_integral[1], -lim[1], lim[1]),
            wp.clamp(new_integral[2], -lim[2], lim[2]),
        )
    angular_acc = wp.cw_mul(params.rate_kp, err) + wp.cw_mul(params.rate_ki, new_integral)
    torque = wp.cw_mul(params.inertia, angular_acc) + wp.cross(rate, wp.cw_mul(params.inertia, rate))
    return torque, new_integral


@wp.func
def mixer_motor_speeds(params: QuadrotorParams, thrust: float, torque: wp.vec3):
    """Mixer: collective thrust + body torques -> per-motor speed commands (rad/s), saturated.
    Returns (speeds, saturated)."""
    f = params.mixer * wp.vec4(thrust, torque[0], torque[1], torque[2])
    k = params.thrust_coefficient
    f_min = k * params.motor_speed_min * params.motor_speed_min
    f_max = k * params.motor_speed_max * params.motor_speed_max
    saturated = bool(False)
    speeds = wp.vec4(0.0)
    for i in range(4):
        fi = f[i]
        if fi < f_min or fi > f_max:
            saturated = True
        speeds[i] = wp.sqrt(wp.clamp(fi, f_min, f_max) / k)
    return speeds, saturated


@wp.func
def motor_step(speed: wp.vec4, speed_cmd: wp.vec4, time_constant: float, dt: float) -> wp.vec4:
    """First-order motor lag, discretised exactly for a command held over dt."""
    decay = wp.exp(-dt / time_constant)
    return speed_cmd + (speed - speed_cmd) * decay


@wp.func
def motor_wrench(params: QuadrotorParams, speed: wp.vec4) -> wp.vec4:
    """Motor speeds -> [T, tau_x, tau_y, tau_z] in the body frame through the actuation matrix."""
    k = params.thrust_coefficient
    thrusts = wp.vec4(
        k * speed[0] * speed[0], k * speed[1] * speed[1], k * speed[2] * speed[2], k * speed[3] * speed[3]
    )
    return params.actuation * thrusts


@wp.func
def rigid_body_step(
    params: QuadrotorParams,
    p: wp.vec3,
    v: wp.vec3,
    q: wp.quat,
    w: wp.vec3,
    force_body: wp.vec3,
    force_world: wp.vec3,
    torque_body: wp.vec3,
    dt: float,
):
    """6-DOF step with body-frame force and torque (motors) and a world-frame force (wind) held
    over dt. The Euler equation J dw/dt = tau - w x (J w) is integrated explicitly, the attitude
    with the exponential map of the mean body rate; the body force acts along the mean of its start
    and end directions (second order in the rotation over the step), and translation is then exact
    for that constant acceleration. Returns (p, v, q, w)."""
    w_dot = wp.cw_div(torque_body - wp.cross(w, wp.cw_mul(params.inertia, w)), params.inertia)
    w1 = w + w_dot * dt
    w_mean = 0.5 * (w + w1)
    angle = wp.length(w_mean) * dt
    dq = wp.quat_identity()
    if angle > 1.0e-12:
        dq = wp.quat_from_axis_angle(w_mean / wp.length(w_mean), angle)
    q1 = wp.normalize(q * dq)
    force = 0.5 * (wp.quat_rotate(q, force_body) + wp.quat_rotate(q1, force_body)) + force_world
    a = force / params.mass - wp.vec3(0.0, 0.0, params.gravity)
    p1 = p + v * dt + a * (0.5 * dt * dt)
    v1 = v + a * dt
    return p1, v1, q1, w1


@wp.func
def control_step(
    params: QuadrotorParams,
    cmd: wp.vec4,
    wind: wp.vec3,
    p: wp.vec3,
    v: wp.vec3,
    q: wp.quat,
    w: wp.vec3,
    speed: wp.vec4,
    integral: wp.vec3,
    substeps: int,
    dt: float,
):
    """One control step of ``substeps`` physics substeps. Returns (p, v, q, w, speed, integral)."""
    h = dt / float(substeps)
    rate_cmd = wp.vec3(cmd[1], cmd[2], cmd[3])
    saturated = bool(False)
    for _s in range(substeps):
        torque_cmd, integral = rate_controller_step(params, rate_cmd, w, integral, saturated, h)
        speed_cmd, saturated = mixer_motor_speeds(params, cmd[0], torque_cmd)
        speed = motor_step(speed, speed_cmd, params.motor_time_constant, h)
        wrench = motor_wrench(params, speed)
        torque = wp.vec3(wrench[1], wrench[2], wrench[3])
        p, v, q, w = rigid_body_step(params, p, v, q, w, wp.vec3(0.0, 0.0, wrench[0]), wind, torque, h)
    return p, v, q, w, speed, integral


@wp.func
def is_finite_vec4(a: wp.vec4) -> bool:
    return wp.isfinite(a[0]) and wp.isfinite(a[1]) and wp.isfinite(a[2]) and wp.isfinite(a[3])


@wp.func
def read_state(x: wp.array2d(dtype=float), i: int):
    p = wp.vec3(x[i, 0], x[i, 1], x[i, 2])
    v = wp.vec3(x[i, 3], x[i, 4], x[i, 5])
    q = wp.quat(x[i, 6], x[i, 7], x[i, 8], x[i, 9])
    w = wp.vec3(x[i, 10], x[i, 11], x[i, 12])
    return p, v, q, w


@wp.func
def write_state(x: wp.array2d(dtype=float), i: int, p: wp.vec3, v: wp.vec3, q: wp.quat, w: wp.vec3):
    for k in range(3):
        x[i, k] = p[k]
        x[i, 3 + k] = v[k]
        x[i, 10 + k] = w[k]
    for k in range(4):
        x[i, 6 + k] = q[k]


@wp.func
def hover_motor_speeds(params: QuadrotorParams) -> wp.vec4:
    speeds, _sat = mixer_motor_speeds(params, params.mass * params.gravity, wp.vec3(0.0))
    return speeds


@wp.kernel
def quadrotor_step(
    # Model:
    params: wp.array(dtype=QuadrotorParams),
    vehicle: wp.array(dtype=wp.int32),
    wind_kind: wp.array(dtype=wp.int32),
    wind_param: wp.array2d(dtype=float),
    wind_table: wp.array2d(dtype=wp.vec3),
    seed: wp.array(dtype=wp.int32),
    dt: float,
    substeps: int,
    max_steps: int,
    position_limit: float,
    ground: float,
    # Data in:
    wind_draw: wp.array(dtype=float),
    command: wp.array2d(dtype=float),
    # Data in/out:
    x: wp.array2d(dtype=float),
    motor_speed: wp.array(dtype=wp.vec4),
    rate_integral: wp.array(dtype=wp.vec3),
    last_command: wp.array(dtype=wp.vec4),
    privileged: wp.array2d(dtype=float),
    step_count: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
):
    """Advance every live world by one control step under its command (E, 4)."""
    i = wp.tid()
    flags = status[i]
    if flags & STATUS_TERMINATED:
        return
    prm = params[vehicle[i]]

    raw = wp.vec4(command[i, 0], command[i, 1], command[i, 2], command[i, 3])
    cmd = last_command[i]
    if is_finite_vec4(raw):
        cmd = wp.vec4(0.0)
        for k in range(4):
            cmd[k] = wp.clamp(raw[k], prm.action_low[k], prm.action_high[k])
            if cmd[k] != raw[k]:
                flags = flags | STATUS_ACTION_CLAMPED
        last_command[i] = cmd
    else:
        flags = flags | STATUS_NONFINITE_ACTION

    p, v, q, w = read_state(x, i)
    wind = wp.vec3(privileged[i, 0], privileged[i, 1], privileged[i, 2])
    p1, v1, q1, w1, speed1, integral1 = control_step(
        prm, cmd, wind, p, v, q, w, motor_speed[i], rate_integral[i], substeps, dt
    )
    if p1[2] < ground:  # resting on the ground plane (inelastic, no sliding, no turning): a pad to take off from
        p1 = wp.vec3(p1[0], p1[1], ground)
        v1 = wp.vec3(0.0)
        w1 = wp.vec3(0.0)
    step_k = step_count[i] + 1
    step_count[i] = step_k

    finite = wp.isfinite(
        wp.dot(p1, p1) + wp.dot(v1, v1) + wp.dot(w1, w1) + wp.dot(speed1, speed1) + q1[0] + q1[1] + q1[2] + q1[3]
    )
    if not finite:
        status[i] = flags | STATUS_NONFINITE_STATE | STATUS_TERMINATED
        return
    write_state(x, i, p1, v1, q1, w1)
    motor_speed[i] = speed1
    rate_integral[i] = integral1
    if wp.length(p1) > position_limit:
        flags = flags | STATUS_OUT_OF_BOUNDS | STATUS_TERMINATED
    if step_k >= max_steps:
        flags = flags | STATUS_TIME_LIMIT | STATUS_TERMINATED
    status[i] = flags

    e = wind_force(wind_kind, wind_param, wind_table, wind_draw, i, p1, step_k, seed[i], dt)
    for c in range(3):
        privileged[i, c] = e[c]


@wp.kernel
def quadrotor_reset(
    # Model:
    params: wp.array(dtype=QuadrotorParams),
    vehicle: wp.array(dtype=wp.int32),
    wind_kind: wp.array(dtype=wp.int32),
    wind_param: wp.array2d(dtype=float),
    wind_table: wp.array2d(dtype=wp.vec3),
    dt: float,
    ranges: InitialStateRanges,
    use_initial_state: int,
    # Data in:
    mask: wp.array(dtype=wp.int32),
    reset_seed: wp.array(dtype=wp.int32),
    initial_state: wp.array2d(dtype=float),
    # Data out:
    wind_draw: wp.array(dtype=float),
    seed: wp.array(dtype=wp.int32),
    x: wp.array2d(dtype=float),
    motor_speed: wp.array(dtype=wp.vec4),
    rate_integral: wp.array(dtype=wp.vec3),
    last_command: wp.array(dtype=wp.vec4),
    privileged: wp.array2d(dtype=float),
    step_count: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
):
    """Reset the worlds whose mask is 1: the given initial state rows (use_initial_state = 1) or a
    random one drawn from ``ranges``; motors at hover speed; the episode's wind draw; e_0."""
    i = wp.tid()
    if mask[i] == 0:
        return
    prm = params[vehicle[i]]
    s = reset_seed[i]
    seed[i] = s
    rng = wp.rand_init(s, RESET_RNG_STREAM)
    p, v, q, w = read_state(initial_state, i)
    q = wp.normalize(q)
    if use_initial_state == 0:
        lo = ranges.position_low
        hi = ranges.position_high
        p = wp.vec3(
            lo[0] + (hi[0] - lo[0]) * wp.randf(rng),
            lo[1] + (hi[1] - lo[1]) * wp.randf(rng),
            lo[2] + (hi[2] - lo[2]) * wp.randf(rng),
        )
        v = wp.vec3(wp.randf(rng, -1.0, 1.0), wp.randf(rng, -1.0, 1.0), wp.randf(rng, -1.0, 1.0)) * ranges.speed_max
        roll = wp.randf(rng, -1.0, 1.0) * ranges.tilt_max
        pitch = wp.randf(rng, -1.0, 1.0) * ranges.tilt_max
        yaw = wp.randf(rng, -wp.pi, wp.pi)
        q = (
            wp.quat_from_axis_angle(wp.vec3(0.0, 0.0, 1.0), yaw)
            * wp.quat_from_axis_angle(wp.vec3(0.0, 1.0, 0.0), pitch)
            * wp.quat_from_axis_angle(wp.vec3(1.0, 0.0, 0.0), roll)
        )
        w = wp.vec3(wp.randf(rng, -1.0, 1.0), wp.randf(rng, -1.0, 1.0), wp.randf(rng, -1.0, 1.0)) * ranges.body_rate_max
    write_state(x, i, p, v, q, w)
    motor_speed[i] = hover_motor_speeds(prm)
    rate_integral[i] = wp.vec3(0.0)
    last_command[i] = wp.vec4(prm.mass * prm.gravity, 0.0, 0.0, 0.0)
    step_count[i] = 0
    status[i] = 0
    if wind_kind[i] == WIND_UNIFORM_CONSTANT:
        low = wind_param[i, UNIFORM_LOW]
        wind_draw[i] = low + (wind_param[i, UNIFORM_HIGH] - low) * wp.randf(rng)
    e = wind_force(wind_kind, wind_param, wind_table, wind_draw, i, p, 0, s, dt)
    for c in range(3):
        privileged[i, c] = e[c]


@wp.kernel
def rigid_body_step_kernel(
    # Model:
    params: wp.array(dtype=QuadrotorParams),
    vehicle: wp.array(dtype=wp.int32),
    dt: float,
    steps: int,
    # Data in:
    force_body: wp.array(dtype=wp.vec3),
    force_world: wp.array(dtype=wp.vec3),
    torque_body: wp.array(dtype=wp.vec3),
    # Data in/out:
    x: wp.array2d(dtype=float),
):
    """``steps`` rigid-body steps under a held wrench, motors and controller bypassed: the analytic
    reference checks (free fall, constant force, pure torque, torque-free precession) use this."""
    i = wp.tid()
    p, v, q, w = read_state(x, i)
    for _k in range(steps):
        p, v, q, w = rigid_body_step(params[vehicle[i]], p, v, q, w, force_body[i], force_world[i], torque_body[i], dt)
    write_state(x, i, p, v, q, w)
