"""MPPI cost terms, shared by every rollout kernel (learned model: kernels/node.py; true
simulator: kernels/oracle.py).

Weights are one row of COST_WIDTH floats read at run time, so any combination of terms runs without
a new kernel. The reference row per step is [p (3), v (3), q (4, xyzw)].
"""

from typing import Any

import warp as wp

COST_POSITION, COST_ATTITUDE, COST_VELOCITY, COST_ACTION, COST_ACTION_RATE = 0, 1, 2, 3, 4
COST_OBSTACLE_LAMBDA, COST_OBSTACLE_KAPPA, COST_TERMINAL_SCALE = 5, 6, 7
COST_WIDTH = 8
REFERENCE_WIDTH = 10


@wp.func
def pose_cost(
    p: wp.vec3,
    v: wp.vec3,
    q: wp.quat,
    ref: wp.array3d(dtype=float),
    e: int,
    h: int,
    weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
) -> float:
    """w_p |p - p_ref|^2 + w_q (1 - (q . q_ref)^2) + w_v |v - v_ref|^2 + sum_obstacles lambda exp(-kappa d),
    d the distance to an obstacle's surface (rows [centre xyz, radius])."""
    p_ref = wp.vec3(ref[e, h, 0], ref[e, h, 1], ref[e, h, 2])
    v_ref = wp.vec3(ref[e, h, 3], ref[e, h, 4], ref[e, h, 5])
    q_ref = wp.quat(ref[e, h, 6], ref[e, h, 7], ref[e, h, 8], ref[e, h, 9])
    dq = wp.dot(q, q_ref)
    c = weights[COST_POSITION] * wp.length_sq(p - p_ref) + weights[COST_ATTITUDE] * (1.0 - dq * dq)
    c += weights[COST_VELOCITY] * wp.length_sq(v - v_ref)
    for o in range(obstacles.shape[0]):
        d = wp.length(p - wp.vec3(obstacles[o, 0], obstacles[o, 1], obstacles[o, 2])) - obstacles[o, 3]
        c += weights[COST_OBSTACLE_LAMBDA] * wp.exp(-weights[COST_OBSTACLE_KAPPA] * d)
    return c



@wp.func
def stage_cost(
    p: wp.vec3,
    v: wp.vec3,
    q: wp.quat,
    u: Any,
    u_prev: Any,
    nu: int,
    ref: wp.array3d(dtype=float),
    e: int,
    h: int,
    horizon: int,
    weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
    u_ref: wp.array(dtype=float),
    u_low: wp.array(dtype=float),
    u_high: wp.array(dtype=float),
) -> float:
    """The cost of step h: pose terms, the action magnitude (towards u_ref) and rate terms in units
    of each component's half-range, the last step scaled by 1 + terminal_scale."""
    c = pose_cost(p, v, q, ref, e, h, weights, obstacles)
    du = float(0.0)
    uu = float(0.0)
    for j in range(nu):
        scale = 2.0 / (u_high[j] - u_low[j])
        du += ((u[j] - u_prev[j]) * scale) * ((u[j] - u_prev[j]) * scale)
        uu += ((u[j] - u_ref[j]) * scale) * ((u[j] - u_ref[j]) * scale)
    c += weights[COST_ACTION_RATE] * du + weights[COST_ACTION] * uu
    if h == horizon - 1:
        c *= 1.0 + weights[COST_TERMINAL_SCALE]
    return c
