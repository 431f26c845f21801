"""The generic parts of every MPPI stage cost; a robot's state cost (``StageCost.func``, e.g.
kernels/quadrotor/cost.py) comes on top, and both rollout kernels (the learned model's,
kernels/node.py, and each robot's oracle) add them the same way.

The weights are one row read at run time, so any combination of terms runs without a new kernel:
the generic terms first, then the robot's state-cost terms from COST_STATE on, in its order.
"""

from typing import Any

import warp as wp

COST_ACTION, COST_ACTION_RATE, COST_TERMINAL_SCALE, COST_OBSTACLE_LAMBDA, COST_OBSTACLE_KAPPA = 0, 1, 2, 3, 4
COST_DISCOUNT = 5  # per planner step
COST_STEP_TIME = 6  # the planner step in control steps (mppi.plan_dt / dt): every step's cost weighs its duration
COST_STATE = 7  # the robot's first state-cost weight


@wp.func
def action_cost(
    u: Any,
    u_prev: Any,
    nu: int,
    weights: wp.array(dtype=float),
    u_ref: wp.array(dtype=float),
    u_low: wp.array(dtype=float),
    u_high: wp.array(dtype=float),
) -> float:
    """The action's magnitude (towards u_ref) and rate terms, in units of each component's half-range."""
    du = float(0.0)
    uu = float(0.0)
    for j in range(nu):
        scale = 2.0 / (u_high[j] - u_low[j])
        du += ((u[j] - u_prev[j]) * scale) * ((u[j] - u_prev[j]) * scale)
        uu += ((u[j] - u_ref[j]) * scale) * ((u[j] - u_ref[j]) * scale)
    return weights[COST_ACTION_RATE] * du + weights[COST_ACTION] * uu


@wp.func
def obstacle_barrier(distance: float, weights: wp.array(dtype=float)) -> float:
    """The paper's barrier lambda exp(-kappa d), d the distance to an obstacle's surface."""
    return weights[COST_OBSTACLE_LAMBDA] * wp.exp(-weights[COST_OBSTACLE_KAPPA] * distance)


@wp.func
def obstacles_cost(p: wp.vec2, obstacles: wp.array2d(dtype=float), weights: wp.array(dtype=float)) -> float:
    """The barrier of every obstacle row [x, y, z, radius] for a point on the plane (z unused)."""
    c = float(0.0)
    for o in range(obstacles.shape[0]):
        c += obstacle_barrier(wp.length(p - wp.vec2(obstacles[o, 0], obstacles[o, 1])) - obstacles[o, 3], weights)
    return c


@wp.func
def obstacles_cost(p: wp.vec3, obstacles: wp.array2d(dtype=float), weights: wp.array(dtype=float)) -> float:  # noqa: F811 (overload)
    """The barrier of every obstacle row [x, y, z, radius] for a point in space."""
    c = float(0.0)
    for o in range(obstacles.shape[0]):
        o_p = wp.vec3(obstacles[o, 0], obstacles[o, 1], obstacles[o, 2])
        c += obstacle_barrier(wp.length(p - o_p) - obstacles[o, 3], weights)
    return c


@wp.func
def step_scale(cost: float, h: int, horizon: int, weights: wp.array(dtype=float)) -> float:
    """Step h's cost (h = 0 the first) times the step's duration in control steps, discounted by discount^h (both
    per planner step, MPPIConfig.weight_row), the last step's scaled by 1 + terminal_scale."""
    scaled = cost * weights[COST_STEP_TIME] * wp.pow(weights[COST_DISCOUNT], float(h))
    if h == horizon - 1:
        return scaled * (1.0 + weights[COST_TERMINAL_SCALE])
    return scaled
