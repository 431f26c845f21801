"""Reference controller: cascaded position -> velocity -> attitude -> body-rate command, one thread
per world (the structure of PX4's multicopter position controller, with reference feed-forward).

Position P gives a velocity setpoint v_sp = v_ref + Kp e_p (speed-limited); velocity PI gives the
acceleration a_sp = a_ref + Kv (v_sp - v) + Ki int (v_sp - v); the desired force f = m (a_sp + g e3)
is tilt-limited; the collective thrust is f projected on the body z axis; the desired attitude has
body z along f and the reference yaw; the rate command is -K_R e_R with the geometric attitude
error e_R = vee(R_d^T R - R^T R_d) / 2, plus the body-rate feed-forward of the reference jerk.
Emits the same [T (N), wx, wy, wz (rad/s)] command that the world and the planner use.
"""

import warp as wp

from .world import QuadrotorParams, read_state

wp.set_module_options({"enable_backward": False})


@wp.struct
class CascadedPIDGains:
    position_kp: wp.vec3  # 1/s
    velocity_kp: wp.vec3  # 1/s
    velocity_ki: wp.vec3  # 1/s^2
    velocity_integral_limit: wp.vec3  # m/s
    speed_max: float  # m/s, limit on the position loop's correction
    attitude_kp: wp.vec3  # 1/s
    tilt_max: float  # rad, limit on the desired tilt
    yaw: float  # rad, reference heading
    mass_scale: float  # the mass the controller assumes / the vehicle's (1: exact; PX4's MPC_THR_HOVER sets it)


@wp.func
def vee(m: wp.mat33) -> wp.vec3:
    return wp.vec3(m[2, 1], m[0, 2], m[1, 0])


@wp.func
def clamp_vec3(a: wp.vec3, lim: wp.vec3) -> wp.vec3:
    return wp.vec3(wp.clamp(a[0], -lim[0], lim[0]), wp.clamp(a[1], -lim[1], lim[1]), wp.clamp(a[2], -lim[2], lim[2]))


@wp.kernel
def cascaded_pid_command(
    # Model:
    params: wp.array(dtype=QuadrotorParams),
    vehicle: wp.array(dtype=wp.int32),
    gains: CascadedPIDGains,
    dt: float,
    # Data in:
    x: wp.array2d(dtype=float),
    reference: wp.array2d(dtype=float),
    status: wp.array(dtype=wp.int32),
    # Data in/out:
    velocity_integral: wp.array(dtype=wp.vec3),
    # Data out:
    command_out: wp.array2d(dtype=float),
):
    """command_out (E, 4) from the state x (E, 10) and reference (E, 12) = [p, v, a, jerk]."""
    i = wp.tid()
    prm = params[vehicle[i]]
    p, v, q, _w = read_state(x, i)
    p_ref = wp.vec3(reference[i, 0], reference[i, 1], reference[i, 2])
    v_ref = wp.vec3(reference[i, 3], reference[i, 4], reference[i, 5])
    a_ref = wp.vec3(reference[i, 6], reference[i, 7], reference[i, 8])
    j_ref = wp.vec3(reference[i, 9], reference[i, 10], reference[i, 11])

    correction = wp.cw_mul(gains.position_kp, p_ref - p)
    speed = wp.length(correction)
    if speed > gains.speed_max:
        correction = correction * (gains.speed_max / speed)
    e_v = v_ref + correction - v
    integral = velocity_integral[i]
    acc = (
        a_ref
        + wp.cw_mul(gains.velocity_kp, e_v)
        + wp.cw_mul(gains.velocity_ki, integral)
        + wp.vec3(0.0, 0.0, prm.gravity)
    )

    # Keep the desired tilt within tilt_max: scale the horizontal part, never the vertical one.
    acc_z = wp.max(acc[2], 0.1 * prm.gravity)
    horizontal = wp.vec2(acc[0], acc[1])
    h_max = acc_z * wp.tan(gains.tilt_max)
    h_norm = wp.length(horizontal)
    saturated = acc[2] < 0.1 * prm.gravity
    if h_norm > h_max:
        horizontal = horizontal * (h_max / h_norm)
        saturated = True
    mass = prm.mass * gains.mass_scale
    f = mass * wp.vec3(horizontal[0], horizontal[1], acc_z)
    # Anti-windup: the integral only moves while the setpoint is reachable.
    if status[i] == 0 and not saturated:
        velocity_integral[i] = clamp_vec3(integral + e_v * dt, gains.velocity_integral_limit)

    r = wp.quat_to_matrix(q)
    b3 = wp.vec3(r[0, 2], r[1, 2], r[2, 2])
    thrust = wp.dot(f, b3)

    b3_d = wp.normalize(f)
    b1_c = wp.vec3(wp.cos(gains.yaw), wp.sin(gains.yaw), 0.0)
    b2_d = wp.normalize(wp.cross(b3_d, b1_c))
    b1_d = wp.cross(b2_d, b3_d)
    r_d = wp.matrix_from_cols(b1_d, b2_d, b3_d)
    e_r = 0.5 * vee(wp.transpose(r_d) * r - wp.transpose(r) * r_d)

    # Rate feed-forward: the turn rate of the desired thrust direction under the reference jerk.
    h_w = (mass / wp.length(f)) * (j_ref - wp.dot(b3_d, j_ref) * b3_d)
    rate = -wp.cw_mul(gains.attitude_kp, e_r) + wp.vec3(-wp.dot(h_w, b2_d), wp.dot(h_w, b1_d), 0.0)

    cmd = wp.vec4(thrust, rate[0], rate[1], rate[2])
    for k in range(4):
        command_out[i, k] = wp.clamp(cmd[k], prm.action_low[k], prm.action_high[k])
