"""MPPI rollouts through a robot's true dynamics (its "oracle" model), one kernel for every robot that steps in a Warp
function: sample n = e K + k starts from world e's state, flies its sampled actions (the nominal plus the noise,
clamped to the bounds, each held for ``stride`` control steps: the planner's step mppi.plan_dt; with mppi.plan_hold =
linear ramping to the next step's over them) with the robot's own step and sums the stage cost at the end of every
planner step as the learned model's kernel does (kernels/node.py: the robot's state cost, the generic action terms,
kernels/costs.py step_scale). A robot gives three wp.funcs over its own structs (kernels/quadrotor/oracle.py,
kernels/sphero/oracle.py):

    start(model: M, worlds: W, e: int) -> S                  the rollout's state from world e
    advance(model: M, worlds: W, s: S, u, e: int, h: int) -> S  one control step with action u (length nu)
    state_cost(s: S, reference, e: int, h: int, weights, obstacles) -> float

M holds the robot's model (parameters, the context's fields), W the worlds' live state (read, never
written), S the state one rollout carries along its horizon."""

import warp as wp

from .costs import action_cost, step_scale


def oracle_rollout_kernel(nu: int, model_type, worlds_type, start, advance, state_cost):
    """The rollout kernel of one robot: launched over the E K samples; cost_out (E K,)."""
    vec_u = wp.types.vector(length=nu, dtype=float)

    @wp.kernel(enable_backward=False, module="unique")
    def oracle_rollout(
        # Model:
        model: model_type,
        # Planner:
        u_low: wp.array(dtype=float),
        u_high: wp.array(dtype=float),
        u_ref: wp.array(dtype=float),
        cost_weights: wp.array(dtype=float),
        obstacles: wp.array2d(dtype=float),
        ramp: float,  # > 0: the action ramps linearly to the next step's over the planner step (MPPI.ramp)
        samples: int,
        stride: int,  # control steps per planner step
        # Data in:
        worlds: worlds_type,  # the worlds' state
        nominal: wp.array3d(dtype=float),  # (E, H, nu)
        last_action: wp.array2d(dtype=float),  # (E, nu)
        noise: wp.array4d(dtype=float),  # (E, K, H, nu)
        reference: wp.array3d(dtype=float),  # (E, H, the cost's reference width)
        # Data out:
        cost_out: wp.array(dtype=float),  # (E K,)
    ):
        i = wp.tid()
        e = i / samples
        k = i - e * samples
        s = start(model, worlds, e)
        u_prev = vec_u()
        for j in range(wp.static(nu)):
            u_prev[j] = last_action[e, j]
        horizon = nominal.shape[1]
        total = float(0.0)
        for h in range(horizon):
            u = vec_u()
            u_next = vec_u()
            for j in range(wp.static(nu)):
                u[j] = wp.clamp(nominal[e, h, j] + noise[e, k, h, j], u_low[j], u_high[j])
                u_next[j] = u[j]
                if ramp > 0.0 and h + 1 < horizon:
                    u_next[j] = wp.clamp(nominal[e, h + 1, j] + noise[e, k, h + 1, j], u_low[j], u_high[j])
            for j in range(stride):  # control step j of the planner step: its share j / stride of the ramp
                s = advance(model, worlds, s, u + (float(j) / float(stride)) * (u_next - u), e, h * stride + j)
            applied = u + ramp * (u_next - u)  # the step's mean action, as the learned model's kernel scores it
            c = state_cost(s, reference, e, h, cost_weights, obstacles)
            c += action_cost(applied, u_prev, wp.static(nu), cost_weights, u_ref, u_low, u_high)
            total += step_scale(c, h, horizon, cost_weights)
            u_prev = applied
        cost_out[i] = total

    return oracle_rollout
