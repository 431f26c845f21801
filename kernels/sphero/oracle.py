"""MPPI rollouts through the rolling robot's true dynamics (the "oracle" model): sample n = e K + k
copies world e's true pose and velocity and drives the sampled actions with the world's own control
step (no camera noise), the relative friction under the robot now held over the horizon (what a
Phase 1 model with privileged e_k knows). Costs as for the learned model (kernels/sphero/cost.py
rolling_cost + kernels/costs.py)."""

import warp as wp

from ..costs import action_cost, step_scale
from .cost import rolling_cost
from .world import SpheroParams, control_step

wp.set_module_options({"enable_backward": False})


@wp.kernel
def oracle_rollout(
    # Model:
    prm: SpheroParams,
    floor_base: wp.array(dtype=float),
    floor_patch: wp.array3d(dtype=float),
    floor_patches: wp.array(dtype=wp.int32),
    world_floor: wp.array(dtype=wp.int32),
    # Planner:
    u_low: wp.array(dtype=float),
    u_high: wp.array(dtype=float),
    u_ref: wp.array(dtype=float),
    cost_weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
    samples: int,
    # Data in (the worlds' state):
    pose: wp.array(dtype=wp.vec3),
    velocity: wp.array(dtype=wp.vec2),
    privileged: wp.array2d(dtype=float),
    nominal: wp.array3d(dtype=float),  # (E, H, 2)
    last_action: wp.array2d(dtype=float),  # (E, 2)
    noise: wp.array4d(dtype=float),  # (E, K, H, 2)
    reference: wp.array3d(dtype=float),  # (E, H, REFERENCE_WIDTH)
    # Data out:
    cost_out: wp.array(dtype=float),  # (E K,)
):
    i = wp.tid()
    e = i / samples
    k = i - e * samples
    s = pose[e]
    p = wp.vec2(s[0], s[1])
    heading = s[2]
    v = velocity[e]
    mu = privileged[e, 0]
    u_prev = wp.vec2(last_action[e, 0], last_action[e, 1])
    horizon = nominal.shape[1]
    total = float(0.0)
    for h in range(horizon):
        u = wp.vec2(0.0)
        for j in range(2):
            u[j] = wp.clamp(nominal[e, h, j] + noise[e, k, h, j], u_low[j], u_high[j])
        p, v, heading = control_step(prm, floor_base, floor_patch, floor_patches, world_floor[e], u, p, v, heading, mu)
        c = rolling_cost(p, wp.vec2(wp.cos(heading), wp.sin(heading)), v, reference, e, h, cost_weights, obstacles)
        c += action_cost(u, u_prev, 2, cost_weights, u_ref, u_low, u_high)
        total += step_scale(c, h, horizon, cost_weights)
        u_prev = u
    cost_out[i] = total
