"""Task references and tracking metrics, generated and accumulated on the device.

Per world ``task_param`` row (TASK_PARAM_WIDTH floats): [centre xyz, radius m, period s, phase rad].
Goal reaching holds the centre; circle tracking runs p_ref(t) = centre + r (cos(w t + phase),
sin(w t + phase), 0), w = 2 pi / period, in the horizontal plane through the centre.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

TASK_PARAM_WIDTH = 6
REFERENCE_WIDTH = 12
TASK_GOAL = wp.constant(0)
TASK_CIRCLE = wp.constant(1)


@wp.func
def task_reference(kind: int, task_param: wp.array2d(dtype=float), world: int, t: float):
    """Reference (p, v, a, jerk) at time t (s)."""
    centre = wp.vec3(task_param[world, 0], task_param[world, 1], task_param[world, 2])
    if kind == TASK_CIRCLE:
        r = task_param[world, 3]
        omega = 2.0 * wp.pi / task_param[world, 4]
        phi = omega * t + task_param[world, 5]
        c = wp.cos(phi)
        s = wp.sin(phi)
        p = centre + wp.vec3(r * c, r * s, 0.0)
        v = wp.vec3(-r * omega * s, r * omega * c, 0.0)
        a = wp.vec3(-r * omega * omega * c, -r * omega * omega * s, 0.0)
        return p, v, a, -omega * omega * v
    return centre, wp.vec3(0.0), wp.vec3(0.0), wp.vec3(0.0)


@wp.kernel
def write_reference(
    # Model:
    kind: int,
    task_param: wp.array2d(dtype=float),
    dt: float,
    # Data in:
    step_count: wp.array(dtype=wp.int32),
    # Data out:
    reference_out: wp.array2d(dtype=float),
):
    """reference_out (E, 12) = [p, v, a, jerk] of the reference at each world's current time."""
    i = wp.tid()
    p, v, a, j = task_reference(kind, task_param, i, float(step_count[i]) * dt)
    for c in range(3):
        reference_out[i, c] = p[c]
        reference_out[i, 3 + c] = v[c]
        reference_out[i, 6 + c] = a[c]
        reference_out[i, 9 + c] = j[c]


@wp.kernel
def accumulate_tracking_error(
    # Model:
    kind: int,
    task_param: wp.array2d(dtype=float),
    dt: float,
    final_window_start: int,
    # Data in:
    x: wp.array2d(dtype=float),
    step_count: wp.array(dtype=wp.int32),
    # Data in/out:
    error_sums: wp.array2d(dtype=float),
):
    """error_sums (E, 4) += [|p - p_ref|^2, 1, |p - p_ref|^2 (final window), 1 (final window)],
    with the reference taken at each world's current time. Call once after every step; a world
    that stopped stepping (terminated early) adds nothing more, since its step count stays put."""
    i = wp.tid()
    k = step_count[i]
    if float(k) <= error_sums[i, 1]:
        return
    p_ref, _v, _a, _j = task_reference(kind, task_param, i, float(k) * dt)
    d = wp.vec3(x[i, 0], x[i, 1], x[i, 2]) - p_ref
    e2 = wp.dot(d, d)
    error_sums[i, 0] += e2
    error_sums[i, 1] += 1.0
    if k > final_window_start:
        error_sums[i, 2] += e2
        error_sums[i, 3] += 1.0


@wp.kernel
def accumulate_clearance(
    # Model:
    obstacles: wp.array2d(dtype=float),  # (O, 4) spheres [x, y, z, radius]
    vehicle_radius: float,
    # Data in:
    x: wp.array2d(dtype=float),
    # Data in/out:
    clearance: wp.array(dtype=float),  # (E,) the smallest so far; reset to a large value
):
    """clearance = min(clearance, min over obstacles of |p - c| - radius - vehicle_radius): below 0
    the vehicle touched a sphere."""
    i = wp.tid()
    p = wp.vec3(x[i, 0], x[i, 1], x[i, 2])
    c = clearance[i]
    for o in range(obstacles.shape[0]):
        d = wp.length(p - wp.vec3(obstacles[o, 0], obstacles[o, 1], obstacles[o, 2]))
        c = wp.min(c, d - obstacles[o, 3] - vehicle_radius)
    clearance[i] = c


@wp.kernel
def write_horizon_reference(
    # Model:
    kind: int,
    task_param: wp.array2d(dtype=float),
    dt: float,
    stride: float,  # control steps per planner step (mppi.plan_dt / dt)
    # Data in:
    step_count: wp.array(dtype=wp.int32),
    # Data out:
    reference_out: wp.array3d(dtype=float),  # (E, H, 10): [p, v, q xyzw] after 1 .. H planner steps
):
    """The planner's reference over its horizon: the task's p and v at the times of the predicted
    states (k + stride, k + 2 stride, .., k + H stride), level attitude (q = identity)."""
    i, h = wp.tid()
    p, v, _a, _j = task_reference(kind, task_param, i, (float(step_count[i]) + float(h + 1) * stride) * dt)
    for c in range(3):
        reference_out[i, h, c] = p[c]
        reference_out[i, h, 3 + c] = v[c]
    for c in range(3):
        reference_out[i, h, 6 + c] = 0.0
    reference_out[i, h, 9] = 1.0
