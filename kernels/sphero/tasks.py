"""The rolling robot's tasks on the device: references and the paper's metrics.

Per world ``task_param`` row (TASK_PARAM_WIDTH floats): [centre x, y, radius m, speed m/s, phase rad].
Goal reaching holds the centre (the table's centre in the paper). Circle tracking runs the reference
round the circle of that radius at that speed, counter-clockwise from the angle ``phase``; triangle
tracking round the equilateral triangle inscribed in that circle, its first vertex at ``phase``,
vertex to vertex counter-clockwise (sharp corners: the paper's more aggressive reference).
Metrics per world over the camera frames: the minimum distance to the goal (goal reaching) and the
mean distance to the nearest point of the path (tracking).
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

TASK_PARAM_WIDTH = 5
REFERENCE_WIDTH = 6  # [p_ref (2), v_ref, cos, sin (heading along the path), pure pursuit flag]
METRIC_WIDTH = 4  # [min distance, sum of distances, frames counted, last step counted]
TASK_GOAL = wp.constant(0)
TASK_CIRCLE = wp.constant(1)
TASK_TRIANGLE = wp.constant(2)


@wp.func
def triangle_vertex(c: wp.vec2, r: float, phase: float, i: int) -> wp.vec2:
    a = phase + 2.0 * wp.pi * float(i % 3) / 3.0
    return c + r * wp.vec2(wp.cos(a), wp.sin(a))


@wp.func
def path_point(kind: int, param: wp.array2d(dtype=float), w: int, t: float):
    """The reference at time t (s): (position, unit tangent, speed)."""
    c = wp.vec2(param[w, 0], param[w, 1])
    r = param[w, 2]
    speed = param[w, 3]
    phase = param[w, 4]
    if kind == TASK_CIRCLE:
        a = phase + speed / r * t
        return c + r * wp.vec2(wp.cos(a), wp.sin(a)), wp.vec2(-wp.sin(a), wp.cos(a)), speed
    if kind == TASK_TRIANGLE:
        side = r * wp.sqrt(3.0)
        s = wp.mod(speed * t, 3.0 * side)
        edge = wp.min(int(s / side), 2)
        v0 = triangle_vertex(c, r, phase, edge)
        v1 = triangle_vertex(c, r, phase, edge + 1)
        return v0 + (s - float(edge) * side) / side * (v1 - v0), wp.normalize(v1 - v0), speed
    return c, wp.vec2(1.0, 0.0), 0.0


@wp.func
def segment_distance(p: wp.vec2, a: wp.vec2, b: wp.vec2) -> float:
    ab = b - a
    u = wp.clamp(wp.dot(p - a, ab) / wp.dot(ab, ab), 0.0, 1.0)
    return wp.length(p - (a + u * ab))


@wp.func
def path_distance(kind: int, param: wp.array2d(dtype=float), w: int, p: wp.vec2) -> float:
    """Distance from p to the goal (goal reaching) or to the nearest point of the path."""
    c = wp.vec2(param[w, 0], param[w, 1])
    r = param[w, 2]
    if kind == TASK_CIRCLE:
        return wp.abs(wp.length(p - c) - r)
    if kind == TASK_TRIANGLE:
        phase = param[w, 4]
        d = float(1.0e30)
        for i in range(3):
            d = wp.min(d, segment_distance(p, triangle_vertex(c, r, phase, i), triangle_vertex(c, r, phase, i + 1)))
        return d
    return wp.length(p - c)


@wp.func
def write_row(kind: int, param: wp.array2d(dtype=float), w: int, t: float, out: wp.array3d(dtype=float), k: int):
    p, tangent, speed = path_point(kind, param, w, t)
    out[w, k, 0] = p[0]
    out[w, k, 1] = p[1]
    out[w, k, 2] = speed
    out[w, k, 3] = tangent[0]
    out[w, k, 4] = tangent[1]
    out[w, k, 5] = wp.where(kind == TASK_GOAL, 1.0, 0.0)


@wp.kernel
def write_reference(
    # Model:
    kind: int,
    task_param: wp.array2d(dtype=float),
    dt: float,
    # Data in:
    step_count: wp.array(dtype=wp.int32),
    # Data out:
    reference_out: wp.array3d(dtype=float),  # (E, 1, REFERENCE_WIDTH): the reference now
):
    i = wp.tid()
    write_row(kind, task_param, i, float(step_count[i]) * dt, reference_out, 0)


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
    reference_out: wp.array3d(dtype=float),  # (E, H, REFERENCE_WIDTH) at the predicted states' times
):
    i, h = wp.tid()
    write_row(kind, task_param, i, (float(step_count[i]) + float(h + 1) * stride) * dt, reference_out, h)


@wp.kernel
def accumulate_path_error(
    # Model:
    kind: int,
    task_param: wp.array2d(dtype=float),
    # Data in:
    frame_positions: wp.array3d(dtype=float),  # (E, frames, 2): the camera's positions of the last control step
    step_count: wp.array(dtype=wp.int32),
    # Data in/out:
    metric: wp.array2d(dtype=float),  # (E, METRIC_WIDTH)
):
    """After every control step, the distances of its camera frames; a world that stopped stepping
    (its step count stays put) adds nothing more."""
    i = wp.tid()
    k = float(step_count[i])
    if k <= metric[i, 3]:
        return
    metric[i, 3] = k
    for f in range(frame_positions.shape[1]):
        d = path_distance(kind, task_param, i, wp.vec2(frame_positions[i, f, 0], frame_positions[i, f, 1]))
        metric[i, 0] = wp.min(metric[i, 0], d)
        metric[i, 1] += d
        metric[i, 2] += 1.0
