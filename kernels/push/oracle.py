"""MPPI rollouts through the true simulator (the pushing robot's "oracle" model): sample n = e K + k
is a mujoco-warp world that copies world e's box pose and weight, pushes the sampled actions one by
one (the env's own push, kernels/push/world.py) and adds the costs of the pose after each push, as
for the learned model (kernels/push/cost.py goal_cost + kernels/costs.py). The weight is held over the
horizon at the one the next push applies (what a Phase 1 model with privileged e_k knows)."""

import warp as wp

from ..costs import action_cost, step_scale
from .cost import goal_cost
from .world import PushParams, write_weight

wp.set_module_options({"enable_backward": False})


@wp.kernel
def clone_worlds(
    # Model:
    prm: PushParams,
    samples: int,
    # Data in (the worlds' state):
    src_qpos: wp.array2d(dtype=float),  # (E, 7)
    privileged: wp.array2d(dtype=float),  # (E, 1) the weight of the next push
    src_across: wp.array(dtype=float),  # (E,) its offset across the long axis
    # Data out (the E K rollout worlds):
    qpos: wp.array2d(dtype=float),
    qvel: wp.array2d(dtype=float),
    weight_start: wp.array(dtype=float),
    weight_now: wp.array(dtype=float),
    weight_across: wp.array(dtype=float),
    step_count: wp.array(dtype=wp.int32),
    status: wp.array(dtype=wp.int32),
    cost: wp.array(dtype=float),  # (E K,)
    body_ipos: wp.array2d(dtype=wp.vec3),
    body_inertia: wp.array2d(dtype=wp.vec3),
    body_iquat: wp.array2d(dtype=wp.quat),
    body_invweight0: wp.array2d(dtype=wp.vec2),
):
    n = wp.tid()
    e = n / samples
    for j in range(7):
        qpos[n, j] = src_qpos[e, j]
    for j in range(6):
        qvel[n, j] = 0.0
    d = privileged[e, 0]
    weight_start[n] = d
    weight_now[n] = d
    weight_across[n] = src_across[e]
    write_weight(prm, n, d, src_across[e], body_ipos, body_inertia, body_iquat, body_invweight0)
    step_count[n] = 0
    status[n] = 0
    cost[n] = 0.0


@wp.kernel
def sample_actions(
    # Model:
    samples: int,
    h: int,
    # Planner:
    u_low: wp.array(dtype=float),
    u_high: wp.array(dtype=float),
    # Data in:
    nominal: wp.array3d(dtype=float),  # (E, H, 3)
    noise: wp.array4d(dtype=float),  # (E, K, H, 3)
    # Data out:
    actions: wp.array2d(dtype=float),  # (E K, 3)
):
    n = wp.tid()
    e = n / samples
    k = n - e * samples
    for j in range(3):
        actions[n, j] = wp.clamp(nominal[e, h, j] + noise[e, k, h, j], u_low[j], u_high[j])


@wp.kernel
def add_costs(
    # Model:
    samples: int,
    h: int,
    horizon: int,
    # Planner:
    u_low: wp.array(dtype=float),
    u_high: wp.array(dtype=float),
    u_ref: wp.array(dtype=float),
    cost_weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
    # Data in:
    pose: wp.array(dtype=wp.vec3),  # (E K,) after push h
    actions: wp.array2d(dtype=float),  # (E K, 3) push h
    nominal: wp.array3d(dtype=float),
    noise: wp.array4d(dtype=float),
    last_action: wp.array2d(dtype=float),  # (E, 3)
    reference: wp.array3d(dtype=float),  # (E, H, 2)
    # Data in/out:
    cost: wp.array(dtype=float),  # (E K,)
):
    n = wp.tid()
    e = n / samples
    k = n - e * samples
    u = wp.vec3(actions[n, 0], actions[n, 1], actions[n, 2])
    u_prev = wp.vec3(last_action[e, 0], last_action[e, 1], last_action[e, 2])
    if h > 0:
        for j in range(3):
            u_prev[j] = wp.clamp(nominal[e, h - 1, j] + noise[e, k, h - 1, j], u_low[j], u_high[j])
    s = pose[n]
    c = goal_cost(wp.vec2(s[0], s[1]), reference, e, h, cost_weights, obstacles)
    c += action_cost(u, u_prev, 3, cost_weights, u_ref, u_low, u_high)
    cost[n] += step_scale(c, h, horizon, cost_weights)
