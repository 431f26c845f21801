"""The quadrotor's MPPI state cost (the paper's J = sum w_p |p - p_ref|^2 + w_q (1 - (q . q_ref)^2),
with a velocity term and the obstacle barrier), read from the planner's weight row at COST_STATE on
(kernels/costs.py) in COST_TERMS order. The reference row per step is [p (3), v (3), q (4, xyzw)]."""

from typing import Any

import warp as wp

from ..costs import COST_STATE, obstacles_cost

COST_TERMS = ("w_position", "w_attitude", "w_velocity")
COST_POSITION, COST_ATTITUDE, COST_VELOCITY = COST_STATE, COST_STATE + 1, COST_STATE + 2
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
    """w_p |p - p_ref|^2 + w_q (1 - (q . q_ref)^2) + w_v |v - v_ref|^2 + the barrier of every obstacle
    sphere (rows [centre xyz, radius])."""
    p_ref = wp.vec3(ref[e, h, 0], ref[e, h, 1], ref[e, h, 2])
    v_ref = wp.vec3(ref[e, h, 3], ref[e, h, 4], ref[e, h, 5])
    q_ref = wp.quat(ref[e, h, 6], ref[e, h, 7], ref[e, h, 8], ref[e, h, 9])
    dq = wp.dot(q, q_ref)
    c = weights[COST_POSITION] * wp.length_sq(p - p_ref) + weights[COST_ATTITUDE] * (1.0 - dq * dq)
    c += weights[COST_VELOCITY] * wp.length_sq(v - v_ref)
    return c + obstacles_cost(p, obstacles, weights)


def make_state_cost(position: int, velocity: int, quaternion: int):
    """The state cost for a model state with its position, velocity and quaternion blocks starting at
    these indices (wpcanode.robot.StageCost.func)."""

    @wp.func
    def state_cost(
        x: Any,
        ref: wp.array3d(dtype=float),
        e: int,
        h: int,
        weights: wp.array(dtype=float),
        obstacles: wp.array2d(dtype=float),
    ) -> float:
        p = wp.vec3(x[wp.static(position)], x[wp.static(position + 1)], x[wp.static(position + 2)])
        v = wp.vec3(x[wp.static(velocity)], x[wp.static(velocity + 1)], x[wp.static(velocity + 2)])
        q = wp.quat(
            x[wp.static(quaternion)],
            x[wp.static(quaternion + 1)],
            x[wp.static(quaternion + 2)],
            x[wp.static(quaternion + 3)],
        )
        return pose_cost(p, v, q, ref, e, h, weights, obstacles)

    return state_cost
