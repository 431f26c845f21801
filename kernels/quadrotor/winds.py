"""Wind disturbance fields: one device function per field, parameters per world.

Every field returns the disturbance force (N, world frame ENU) acting on the vehicle's centre of
mass during one control step; the force is held over the step's physics substeps. Per world:
``wind_kind[w]`` (one of the WIND_* constants) and ``wind_param[w, :]`` (WIND_PARAM_WIDTH floats,
layout documented at each field); a wind given as data (a time series, a schedule, a function of
time, or forces the caller writes every step) is a row of ``wind_table`` (R, T) of forces per
control step. The host side (wpcanode/robots/quadrotor/winds.py) builds these from specs.
"""

import warp as wp

wp.set_module_options({"enable_backward": False})

WIND_PARAM_WIDTH = 16

WIND_CONSTANT = wp.constant(0)
WIND_SINUSOID = wp.constant(1)
WIND_FAN = wp.constant(2)
WIND_UNIFORM_CONSTANT = wp.constant(3)
WIND_UNIFORM_STEPS = wp.constant(4)
WIND_UNIFORM_RAMP = wp.constant(5)
WIND_TABLE = wp.constant(6)

# Offsets of the per-step noise stream and of the re-drawn training wind in the counter-based RNG
# (the reset draws use other offsets).
WIND_RNG_STREAM = wp.constant(1 << 24)
WIND_HOLD_STREAM = wp.constant(1 << 25)


@wp.func
def constant_wind_force(wind_param: wp.array2d(dtype=float), world: int) -> wp.vec3:
    """Layout: [Fx, Fy, Fz]."""
    return wp.vec3(wind_param[world, 0], wind_param[world, 1], wind_param[world, 2])


@wp.func
def uniform_constant_wind_force(wind_param: wp.array2d(dtype=float), world: int) -> wp.vec3:
    """Layout: [low, high, dir_x, dir_y, dir_z, -, drawn]; ``drawn`` is set at every reset."""
    direction = wp.vec3(wind_param[world, 2], wind_param[world, 3], wind_param[world, 4])
    return direction * wind_param[world, 6]


@wp.func
def uniform_steps_wind_force(
    wind_param: wp.array2d(dtype=float), world: int, step: int, seed: int, ramp: bool
) -> wp.vec3:
    """Layout: [low, high, dir_x, dir_y, dir_z, hold steps]: the training range's uniform draw, re-drawn
    every ``hold`` control steps from the world's episode seed: piecewise constant in time, or with
    ``ramp`` each draw joined linearly to the next (continuous: in-range winds that change smoothly)."""
    hold = wp.max(int(wind_param[world, 5]), 1)
    block = step / hold
    draw = wp.randf(wp.rand_init(seed, WIND_HOLD_STREAM + block))
    if ramp:
        frac = float(step - block * hold) / float(hold)
        draw = wp.lerp(draw, wp.randf(wp.rand_init(seed, WIND_HOLD_STREAM + block + 1)), frac)
    magnitude = wind_param[world, 0] + (wind_param[world, 1] - wind_param[world, 0]) * draw
    direction = wp.vec3(wind_param[world, 2], wind_param[world, 3], wind_param[world, 4])
    return direction * magnitude


@wp.func
def sinusoid_wind_force(wind_param: wp.array2d(dtype=float), world: int, step: int, dt: float) -> wp.vec3:
    """Layout: [mean N, amplitude N, period s, hold steps, phase rad, dir_x, dir_y, dir_z].

    The value is refreshed every ``hold`` control steps (the paper's "updated every 10 steps").
    """
    hold = wp.max(int(wind_param[world, 3]), 1)
    t_held = float((step / hold) * hold) * dt
    magnitude = wind_param[world, 0] + wind_param[world, 1] * wp.sin(
        2.0 * wp.pi * t_held / wind_param[world, 2] + wind_param[world, 4]
    )
    direction = wp.vec3(wind_param[world, 5], wind_param[world, 6], wind_param[world, 7])
    return direction * magnitude


@wp.func
def table_wind_force(
    wind_param: wp.array2d(dtype=float), wind_table: wp.array2d(dtype=wp.vec3), world: int, step: int
) -> wp.vec3:
    """Layout: [table row, samples]: the force of control step ``step`` from that row of the wind
    table, its last sample held after the end."""
    return wind_table[int(wind_param[world, 0]), wp.clamp(step, 0, int(wind_param[world, 1]) - 1)]


@wp.func
def fan_wind_force(wind_param: wp.array2d(dtype=float), world: int, p: wp.vec3, rng: wp.uint32) -> wp.vec3:
    """DATT's fan field. Layout: [origin xyz, dir xyz, v_max, k_perp, k_para, radius, tan(spread),
    force per speed, noise per speed ratio].

    v = v_max exp(-k_perp r_perp) exp(-k_para r_para), zero behind the fan (r_para < 0), with
    r_perp = max(0, |d x dir| - (radius + tan(spread) r_para)); force = c_f v dir + c_n (v / v_max) N(0, I3).
    """
    origin = wp.vec3(wind_param[world, 0], wind_param[world, 1], wind_param[world, 2])
    direction = wp.vec3(wind_param[world, 3], wind_param[world, 4], wind_param[world, 5])
    v_max = wind_param[world, 6]
    d = p - origin
    r_para = wp.dot(d, direction)
    if r_para < 0.0:
        return wp.vec3(0.0)
    r_perp = wp.max(0.0, wp.length(wp.cross(d, direction)) - (wind_param[world, 9] + wind_param[world, 10] * r_para))
    speed = v_max * wp.exp(-wind_param[world, 7] * r_perp) * wp.exp(-wind_param[world, 8] * r_para)
    noise = wp.vec3(wp.randn(rng), wp.randn(rng), wp.randn(rng))
    return direction * (wind_param[world, 11] * speed) + noise * (wind_param[world, 12] * speed / v_max)


@wp.func
def wind_force(
    wind_kind: wp.array(dtype=wp.int32),
    wind_param: wp.array2d(dtype=float),
    wind_table: wp.array2d(dtype=wp.vec3),
    world: int,
    p: wp.vec3,
    step: int,
    seed: int,
    dt: float,
) -> wp.vec3:
    """Dispatch to the world's field for control step ``step`` at position ``p``."""
    kind = wind_kind[world]
    if kind == WIND_TABLE:
        return table_wind_force(wind_param, wind_table, world, step)
    if kind == WIND_SINUSOID:
        return sinusoid_wind_force(wind_param, world, step, dt)
    if kind == WIND_FAN:
        return fan_wind_force(wind_param, world, p, wp.rand_init(seed, WIND_RNG_STREAM + step))
    if kind == WIND_UNIFORM_CONSTANT:
        return uniform_constant_wind_force(wind_param, world)
    if kind == WIND_UNIFORM_STEPS or kind == WIND_UNIFORM_RAMP:
        return uniform_steps_wind_force(wind_param, world, step, seed, kind == WIND_UNIFORM_RAMP)
    return constant_wind_force(wind_param, world)


@wp.kernel
def fan_wind_samples(
    # Model:
    wind_param: wp.array2d(dtype=float),
    # Data in:
    positions: wp.array(dtype=wp.vec3),
    seed: int,
    # Data out:
    force_out: wp.array2d(dtype=wp.vec3),
):
    """Draw force samples of the fan field (row 0 of wind_param) at each position: (P, S)."""
    i, s = wp.tid()
    rng = wp.rand_init(seed, i * force_out.shape[1] + s)
    force_out[i, s] = fan_wind_force(wind_param, 0, positions[i], rng)
