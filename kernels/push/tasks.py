"""The pushing tasks on the device: the goal as the planner's reference, and the paper's metric (the
minimum distance of the box's centre to the goal over the episode) with the final distance and, for
the obstacle task, the closest the box's footprint came to the obstacle (negative: it hit it).

Per world ``task_param`` row (TASK_PARAM_WIDTH floats): [goal x, y, obstacle x, y, radius]."""

import warp as wp

wp.set_module_options({"enable_backward": False})

TASK_PARAM_WIDTH = 5
METRIC_WIDTH = 4  # [min goal distance, last goal distance, min obstacle clearance, last step counted]


@wp.kernel
def write_goal(
    # Model:
    task_param: wp.array2d(dtype=float),
    # Data out:
    reference_out: wp.array3d(dtype=float),  # (E, H, 2): the goal at every step of the horizon
):
    i, h = wp.tid()
    reference_out[i, h, 0] = task_param[i, 0]
    reference_out[i, h, 1] = task_param[i, 1]


@wp.func
def footprint_clearance(pose: wp.vec3, half_length: float, half_width: float, centre: wp.vec2, radius: float):
    """Signed distance from the box's footprint (a rectangle at pose [x, y, yaw]) to a circle."""
    c = wp.cos(pose[2])
    s = wp.sin(pose[2])
    d = centre - wp.vec2(pose[0], pose[1])
    q = wp.vec2(c * d[0] + s * d[1], -s * d[0] + c * d[1])  # the circle's centre in the box frame
    ox = wp.abs(q[0]) - half_length
    oy = wp.abs(q[1]) - half_width
    outside = wp.length(wp.vec2(wp.max(ox, 0.0), wp.max(oy, 0.0)))
    return outside + wp.min(wp.max(ox, oy), 0.0) - radius


@wp.kernel
def accumulate_push_metrics(
    # Model:
    task_param: wp.array2d(dtype=float),
    half_length: float,
    half_width: float,
    # Data in:
    pose: wp.array(dtype=wp.vec3),  # (E,) the true [x, y, yaw] after the last push
    step_count: wp.array(dtype=wp.int32),
    # Data in/out:
    metric: wp.array2d(dtype=float),  # (E, METRIC_WIDTH)
):
    """After every push; a world that stopped stepping (its step count stays put) adds nothing more."""
    i = wp.tid()
    k = float(step_count[i])
    if k <= metric[i, 3]:
        return
    metric[i, 3] = k
    s = pose[i]
    d = wp.length(wp.vec2(task_param[i, 0], task_param[i, 1]) - wp.vec2(s[0], s[1]))
    metric[i, 0] = wp.min(metric[i, 0], d)
    metric[i, 1] = d
    clearance = footprint_clearance(
        s, half_length, half_width, wp.vec2(task_param[i, 2], task_param[i, 3]), task_param[i, 4]
    )
    metric[i, 2] = wp.min(metric[i, 2], clearance)
