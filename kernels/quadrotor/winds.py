"""Wind disturbance fields: one device function per field, parameters per world.

Every field returns the disturbance force (N, world frame ENU) acting on the vehicle's centre of
mass during one control step; the force is held over the step's physics substeps. Per world:
``wind_kind[w]`` (one of the WIND_* constants) and ``wind_param[w, :]`` (WIND_PARAM_WIDTH floats, each
field's layout named below: the index of its first value, a vec3 taking three), and the episode's draw
of the training range ``wind_draw[w]`` (N, written at every reset); a wind given as data (a time series,
a schedule, a function of time, or forces the caller writes every step) is a row of ``wind_table``
(R, T) of forces per control step. The host side (wpcanode/robots/quadrotor/winds.py) builds these from specs.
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

# The parameter layouts (index of the first value in the world's wind_param row).
CONSTANT_FORCE = wp.constant(0)  # vec3, N
UNIFORM_LOW = wp.constant(0)  # N: the training range [low, high] ...
UNIFORM_HIGH = wp.constant(1)
UNIFORM_DIRECTION = wp.constant(2)  # ... along this unit vec3
UNIFORM_HOLD = wp.constant(5)  # control steps between draws (steps, ramps)
SINUSOID_MEAN = wp.constant(0)  # N
SINUSOID_AMPLITUDE = wp.constant(1)  # N
SINUSOID_PERIOD = wp.constant(2)  # s
SINUSOID_HOLD = wp.constant(3)  # control steps between updates
SINUSOID_PHASE = wp.constant(4)  # rad
SINUSOID_DIRECTION = wp.constant(5)  # unit vec3
TABLE_ROW = wp.constant(0)  # the wind_table row
TABLE_LENGTH = wp.constant(1)  # its samples
FAN_ORIGIN = wp.constant(0)  # vec3, m
FAN_DIRECTION = wp.constant(3)  # unit vec3
FAN_V_MAX = wp.constant(6)  # m/s
FAN_K_PERP = wp.constant(7)  # 1/m
FAN_K_PARA = wp.constant(8)  # 1/m
FAN_RADIUS = wp.constant(9)  # m
FAN_SPREAD = wp.constant(10)  # tan(spread angle)
FAN_FORCE_PER_SPEED = wp.constant(11)  # N s/m
FAN_NOISE = wp.constant(12)  # N at v_max

# Offsets of the per-step noise stream and of the re-drawn training wind in the counter-based RNG
# (the reset draws use other offsets).
WIND_RNG_STREAM = wp.constant(1 << 24)
WIND_HOLD_STREAM = wp.constant(1 << 25)


@wp.func
def param_vec3(wind_param: wp.array2d(dtype=float), world: int, first: int) -> wp.vec3:
    """The vec3 of a world's wind parameters from index ``first`` on."""
    return wp.vec3(wind_param[world, first], wind_param[world, first + 1], wind_param[world, first + 2])


@wp.func
def constant_wind_force(wind_param: wp.array2d(dtype=float), world: int) -> wp.vec3:
    """CONSTANT_FORCE."""
    return param_vec3(wind_param, world, CONSTANT_FORCE)


@wp.func
def uniform_constant_wind_force(
    wind_param: wp.array2d(dtype=float), wind_draw: wp.array(dtype=float), world: int
) -> wp.vec3:
    """The episode's draw (wind_draw, set at every reset) along UNIFORM_DIRECTION."""
    return param_vec3(wind_param, world, UNIFORM_DIRECTION) * wind_draw[world]


@wp.func
def uniform_steps_wind_force(
    wind_param: wp.array2d(dtype=float), world: int, step: int, seed: int, ramp: bool
) -> wp.vec3:
    """The training range's (UNIFORM_LOW, UNIFORM_HIGH) uniform draw, re-drawn every UNIFORM_HOLD control
    steps from the world's episode seed: piecewise constant in time, or with
    ``ramp`` each draw joined linearly to the next (continuous: in-range winds that change smoothly)."""
    hold = wp.max(int(wind_param[world, UNIFORM_HOLD]), 1)
    block = step / hold
    draw = wp.randf(wp.rand_init(seed, WIND_HOLD_STREAM + block))
    if ramp:
        frac = float(step - block * hold) / float(hold)
        draw = wp.lerp(draw, wp.randf(wp.rand_init(seed, WIND_HOLD_STREAM + block + 1)), frac)
    low = wind_param[world, UNIFORM_LOW]
    return param_vec3(wind_param, world, UNIFORM_DIRECTION) * (low + (wind_param[world, UNIFORM_HIGH] - low) * draw)


@wp.func
def sinusoid_wind_force(wind_param: wp.array2d(dtype=float), world: int, step: int, dt: float) -> wp.vec3:
    """mean + amplitude sin(2 pi t / period + phase) along SINUSOID_DIRECTION, refreshed every SINUSOID_HOLD
    control steps (the paper's "updated every 10 steps")."""
    hold = wp.max(int(wind_param[world, SINUSOID_HOLD]), 1)
    t_held = float((step / hold) * hold) * dt
    magnitude = wind_param[world, SINUSOID_MEAN] + wind_param[world, SINUSOID_AMPLITUDE] * wp.sin(
        2.0 * wp.pi * t_held / wind_param[world, SINUSOID_PERIOD] + wind_param[world, SINUSOID_PHASE]
    )
    return param_vec3(wind_param, world, SINUSOID_DIRECTION) * magnitude


@wp.func
def table_wind_force(
    wind_param: wp.array2d(dtype=float), wind_table: wp.array2d(dtype=wp.vec3), world: int, step: int
) -> wp.vec3:
    """The force of control step ``step`` from the TABLE_ROW row of the wind table (TABLE_LENGTH samples),
    its last sample held after the end."""
    row = int(wind_param[world, TABLE_ROW])
    return wind_table[row, wp.clamp(step, 0, int(wind_param[world, TABLE_LENGTH]) - 1)]


@wp.func
def fan_wind_force(wind_param: wp.array2d(dtype=float), world: int, p: wp.vec3, rng: wp.uint32) -> wp.vec3:
    """DATT's fan field (the FAN_* parameters).

    v = v_max exp(-k_perp r_perp) exp(-k_para r_para), zero behind the fan (r_para < 0), with
    r_perp = max(0, |d x dir| - (radius + tan(spread) r_para)); force = c_f v dir + c_n (v / v_max) N(0, I3).
    """
    direction = param_vec3(wind_param, world, FAN_DIRECTION)
    v_max = wind_param[world, FAN_V_MAX]
    d = p - param_vec3(wind_param, world, FAN_ORIGIN)
    r_para = wp.dot(d, direction)
    if r_para < 0.0:
        return wp.vec3(0.0)
    cone = wind_param[world, FAN_RADIUS] + wind_param[world, FAN_SPREAD] * r_para
    r_perp = wp.max(0.0, wp.length(wp.cross(d, direction)) - cone)
    speed = v_max * wp.exp(-wind_param[world, FAN_K_PERP] * r_perp) * wp.exp(-wind_param[world, FAN_K_PARA] * r_para)
    noise = wp.vec3(wp.randn(rng), wp.randn(rng), wp.randn(rng))
    return direction * (wind_param[world, FAN_FORCE_PER_SPEED] * speed) + noise * (
        wind_param[world, FAN_NOISE] * speed / v_max
    )


@wp.func
def wind_force(
    wind_kind: wp.array(dtype=wp.int32),
    wind_param: wp.array2d(dtype=float),
    wind_table: wp.array2d(dtype=wp.vec3),
    wind_draw: wp.array(dtype=float),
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
        return uniform_constant_wind_force(wind_param, wind_draw, world)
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
