"""MPPI rollouts through the true simulator (the "oracle" model): sample n = e K + k copies the
full physical state of world e (observed state with the body rates, motors, rate-loop integral) and
flies the sampled actions with the world's own control step, the world's current wind held over the
horizon (what a Phase 1 model with privileged e_k knows), or with ``foresight`` each step's true wind at the
rollout's own position and time, the fan's turbulence included (the bound of what a context along the horizon
can give). Costs as for the learned model
(kernels/quadrotor/cost.py pose_cost + kernels/costs.py)."""

import warp as wp

from ..costs import action_cost, step_scale
from .cost import pose_cost
from .winds import wind_force
from .world import QuadrotorParams, control_step, read_state

wp.set_module_options({"enable_backward": False})


@wp.kernel
def oracle_rollout(
    # Model:
    params: wp.array(dtype=QuadrotorParams),
    vehicle: wp.array(dtype=wp.int32),
    dt: float,
    substeps: int,
    wind_kind: wp.array(dtype=wp.int32),
    wind_param: wp.array2d(dtype=float),
    wind_table: wp.array2d(dtype=wp.vec3),
    wind_draw: wp.array(dtype=float),
    seed: wp.array(dtype=wp.int32),
    foresight: int,
    # Planner:
    u_low: wp.array(dtype=float),
    u_high: wp.array(dtype=float),
    u_ref: wp.array(dtype=float),
    cost_weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
    samples: int,
    # Data in (the worlds' state):
    x: wp.array2d(dtype=float),
    motor_speed: wp.array(dtype=wp.vec4),
    rate_integral: wp.array(dtype=wp.vec3),
    privileged: wp.array2d(dtype=float),
    step_count: wp.array(dtype=wp.int32),
    nominal: wp.array3d(dtype=float),  # (E, H, 4)
    last_action: wp.array2d(dtype=float),  # (E, 4)
    noise: wp.array4d(dtype=float),  # (E, K, H, 4)
    reference: wp.array3d(dtype=float),  # (E, H, REFERENCE_WIDTH)
    # Data out:
    cost_out: wp.array(dtype=float),  # (E K,)
):
    i = wp.tid()
    e = i / samples
    k = i - e * samples
    prm = params[vehicle[e]]
    p, v, q, w = read_state(x, e)
    speed = motor_speed[e]
    integral = rate_integral[e]
    wind = wp.vec3(privileged[e, 0], privileged[e, 1], privileged[e, 2])
    u_prev = wp.vec4(last_action[e, 0], last_action[e, 1], last_action[e, 2], last_action[e, 3])
    horizon = nominal.shape[1]
    total = float(0.0)
    for h in range(horizon):
        u = wp.vec4(0.0)
        for j in range(4):
            u[j] = wp.clamp(nominal[e, h, j] + noise[e, k, h, j], u_low[j], u_high[j])
        if foresight != 0 and h > 0:  # (at h = 0 the world's own e: this field at p and step_count)
            wind = wind_force(wind_kind, wind_param, wind_table, wind_draw, e, p, step_count[e] + h, seed[e], dt)
        p, v, q, w, speed, integral = control_step(prm, u, wind, p, v, q, w, speed, integral, substeps, dt)
        c = pose_cost(p, v, q, reference, e, h, cost_weights, obstacles)
        c += action_cost(u, u_prev, 4, cost_weights, u_ref, u_low, u_high)
        total += step_scale(c, h, horizon, cost_weights)
        u_prev = u
    cost_out[i] = total
