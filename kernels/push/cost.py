"""The pushing robot's MPPI state cost, the paper's: w_p |p - goal| (the L2 distance of the box's
centre to the goal) plus, at test time, the obstacle barrier lambda exp(-kappa d) with d the distance
from the box's centre to an obstacle row's circle (the task inflates the obstacle by the box's extent).
Weights from the planner's row at COST_STATE on (kernels/costs.py), in COST_TERMS order; the reference
row per step is the goal [x, y]."""

from typing import Any

import warp as wp

from ..costs import COST_STATE, obstacles_cost

COST_TERMS = ("w_position",)
COST_POSITION = COST_STATE
REFERENCE_WIDTH = 2


@wp.func
def goal_cost(
    p: wp.vec2,
    ref: wp.array3d(dtype=float),
    e: int,
    h: int,
    weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
) -> float:
    c = weights[COST_POSITION] * wp.length(wp.vec2(ref[e, h, 0], ref[e, h, 1]) - p)
    return c + obstacles_cost(p, obstacles, weights)


def make_state_cost(position: int):
    """The state cost for a model state whose position block starts at this index
    (wpcanode.robot.StageCost.func)."""

    @wp.func
    def state_cost(
        x: Any,
        ref: wp.array3d(dtype=float),
        e: int,
        h: int,
        weights: wp.array(dtype=float),
        obstacles: wp.array2d(dtype=float),
    ) -> float:
        return goal_cost(wp.vec2(x[wp.static(position)], x[wp.static(position + 1)]), ref, e, h, weights, obstacles)

    return state_cost
