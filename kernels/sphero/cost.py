"""The rolling robot's MPPI state cost, the paper's J1 (goal reaching) and J2 (path tracking) in one:
w_p |p - p_ref|^2 + w_theta |h - h_ref|^2 + w_v (|v| - v_ref)^2 (+ the obstacle barrier on the plane).
h is the heading (cos, sin), so |h - h_ref|^2 = 2 (1 - cos(theta - theta_ref)) ~ (theta - theta_ref)^2
without a wrap; in goal reaching h_ref is the pure-pursuit heading towards the goal, theta_pp =
atan2(goal - p), faded out within heading_radius of the goal (where it is undefined; our choice). Weights
from the planner's row at COST_STATE on (kernels/costs.py), in COST_TERMS order. The reference row per
step is [p_ref (2), v_ref, cos, sin (theta_ref), pure pursuit (1) or not (0)]."""

from typing import Any

import warp as wp

from ..costs import COST_STATE, obstacles_cost

COST_TERMS = ("w_position", "w_heading", "w_speed", "heading_radius")
COST_POSITION, COST_HEADING, COST_SPEED, COST_HEADING_RADIUS = (
    COST_STATE,
    COST_STATE + 1,
    COST_STATE + 2,
    COST_STATE + 3,
)
REFERENCE_WIDTH = 6


@wp.func
def rolling_cost(
    p: wp.vec2,
    heading: wp.vec2,
    v: wp.vec2,
    ref: wp.array3d(dtype=float),
    e: int,
    h: int,
    weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
) -> float:
    d = wp.vec2(ref[e, h, 0], ref[e, h, 1]) - p
    dist2 = wp.dot(d, d)
    h_ref = wp.vec2(ref[e, h, 3], ref[e, h, 4])
    fade = float(1.0)
    if ref[e, h, 5] > 0.5:  # pure pursuit: towards the goal, faded out near it
        h_ref = d / wp.sqrt(wp.max(dist2, 1.0e-12))
        r = weights[COST_HEADING_RADIUS]
        fade = dist2 / (dist2 + r * r + 1.0e-12)
    dh = heading - h_ref
    dv = wp.length(v) - ref[e, h, 2]
    c = weights[COST_POSITION] * dist2 + weights[COST_HEADING] * fade * wp.dot(dh, dh) + weights[COST_SPEED] * dv * dv
    return c + obstacles_cost(p, obstacles, weights)


def make_state_cost(position: int, heading: int, velocity: int):
    """The state cost for a model state with its position, heading and velocity blocks starting at these
    indices (wpcanode.robot.StageCost.func)."""

    @wp.func
    def state_cost(
        x: Any,
        ref: wp.array3d(dtype=float),
        e: int,
        h: int,
        weights: wp.array(dtype=float),
        obstacles: wp.array2d(dtype=float),
    ) -> float:
        p = wp.vec2(x[wp.static(position)], x[wp.static(position + 1)])
        hd = wp.vec2(x[wp.static(heading)], x[wp.static(heading + 1)])
        v = wp.vec2(x[wp.static(velocity)], x[wp.static(velocity + 1)])
        return rolling_cost(p, hd, v, ref, e, h, weights, obstacles)

    return state_cost
