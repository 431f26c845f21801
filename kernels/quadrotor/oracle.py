"""The quadrotor's part of the oracle rollouts (kernels/oracle.py): a rollout copies the full physical
state of world e (observed state with the body rates, motors, rate-loop integral) and flies the sampled
actions with the world's own control step, the world's current wind held over the horizon (what a
Phase 1 model with privileged e_k knows), or with ``foresight`` each step's true wind at the rollout's
own position and time, the fan's turbulence included (the bound of what a context along the horizon
can give). The cost is the learned model's (kernels/quadrotor/cost.py pose_cost)."""

import warp as wp

from ..oracle import oracle_rollout_kernel
from .cost import pose_cost
from .winds import wind_force
from .world import QuadrotorParams, control_step, read_state

wp.set_module_options({"enable_backward": False})


@wp.struct
class OracleModel:
    params: wp.array(dtype=QuadrotorParams)
    vehicle: wp.array(dtype=wp.int32)
    dt: float
    substeps: int
    wind_kind: wp.array(dtype=wp.int32)
    wind_param: wp.array2d(dtype=float)
    wind_table: wp.array2d(dtype=wp.vec3)
    wind_draw: wp.array(dtype=float)
    seed: wp.array(dtype=wp.int32)
    foresight: int


@wp.struct
class OracleWorlds:
    x: wp.array2d(dtype=float)
    motor_speed: wp.array(dtype=wp.vec4)
    rate_integral: wp.array(dtype=wp.vec3)
    privileged: wp.array2d(dtype=float)
    step_count: wp.array(dtype=wp.int32)


@wp.struct
class RolloutState:
    p: wp.vec3
    v: wp.vec3
    q: wp.quat
    w: wp.vec3
    speed: wp.vec4
    integral: wp.vec3
    wind: wp.vec3


@wp.func
def start(model: OracleModel, worlds: OracleWorlds, e: int) -> RolloutState:
    s = RolloutState()
    p, v, q, w = read_state(worlds.x, e)
    s.p = p
    s.v = v
    s.q = q
    s.w = w
    s.speed = worlds.motor_speed[e]
    s.integral = worlds.rate_integral[e]
    s.wind = wp.vec3(worlds.privileged[e, 0], worlds.privileged[e, 1], worlds.privileged[e, 2])
    return s


@wp.func
def advance(model: OracleModel, worlds: OracleWorlds, s: RolloutState, u: wp.vec4, e: int, h: int) -> RolloutState:
    m = model
    wind = s.wind
    if m.foresight != 0 and h > 0:  # (at h = 0 the world's own e: this field at p and step_count)
        step = worlds.step_count[e] + h
        wind = wind_force(m.wind_kind, m.wind_param, m.wind_table, m.wind_draw, e, s.p, step, m.seed[e], m.dt)
    prm = m.params[m.vehicle[e]]
    p, v, q, w, speed, integral = control_step(prm, u, wind, s.p, s.v, s.q, s.w, s.speed, s.integral, m.substeps, m.dt)
    out = RolloutState()
    out.p = p
    out.v = v
    out.q = q
    out.w = w
    out.speed = speed
    out.integral = integral
    out.wind = wind
    return out


@wp.func
def state_cost(
    s: RolloutState,
    reference: wp.array3d(dtype=float),
    e: int,
    h: int,
    weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
) -> float:
    return pose_cost(s.p, s.v, s.q, reference, e, h, weights, obstacles)


oracle_rollout = oracle_rollout_kernel(4, OracleModel, OracleWorlds, start, advance, state_cost)
