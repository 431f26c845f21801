"""The quadrotor's motor forces as a Newton body wrench: each motor's thrust and drag torque
rotated into the world frame and summed about the centre of mass (Newton's body_f convention).

Built from the motor geometry directly, not from the actuation matrix, so that the Newton
reference (wpcanode/newton_reference.py) is an independent account of the same vehicle.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def motor_body_wrench(
    # Model:
    motor_position: wp.array2d(dtype=wp.vec3),
    motor_drag: wp.array2d(dtype=float),
    thrust_coefficient: wp.array(dtype=float),
    vehicle: wp.array(dtype=wp.int32),
    # Data in:
    motor_speed: wp.array(dtype=wp.vec4),
    wind_force: wp.array2d(dtype=float),
    body_q: wp.array(dtype=wp.transform),
    # Data out:
    body_f: wp.array(dtype=wp.spatial_vector),
):
    """motor_position (V, 4) body-frame motor positions (m); motor_drag (V, 4) signed drag torque
    per N of thrust (m); body_f (E,) = (force, torque) in the world frame about the COM."""
    i = wp.tid()
    v = vehicle[i]
    rot = wp.transform_get_rotation(body_q[i])
    force = wp.vec3(wind_force[i, 0], wind_force[i, 1], wind_force[i, 2])
    torque = wp.vec3(0.0)
    for m in range(4):
        w = motor_speed[i][m]
        thrust = thrust_coefficient[v] * w * w
        f_world = wp.quat_rotate(rot, wp.vec3(0.0, 0.0, thrust))
        r_world = wp.quat_rotate(rot, motor_position[v, m])
        force += f_world
        torque += wp.cross(r_world, f_world) + wp.quat_rotate(rot, wp.vec3(0.0, 0.0, motor_drag[v, m] * thrust))
    body_f[i] = wp.spatial_vector(force, torque)
