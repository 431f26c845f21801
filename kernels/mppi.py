"""MPPI (Williams et al. 2017) around the fused rollouts of kernels/node.py: noise from a device RNG
counter that advances on every call (so graph replays draw fresh noise), softmax weights over the
samples' costs, the weighted update of the nominal sequence, the applied action, shift and warm start."""

import functools

import warp as wp

wp.set_module_options({"enable_backward": False})

# Per-environment planner flags (MPPI.flags): a flagged environment holds its last action and its
# nominal sequence for that call; the others plan as usual.
PLANNER_NONFINITE_INPUT = wp.constant(1)  # x or z had NaN/inf
PLANNER_NONFINITE_COST = wp.constant(2)  # no sample had a finite cost


@wp.kernel
def check_inputs(
    # Data in:
    x: wp.array2d(dtype=float),  # (E, nx)
    z: wp.array2d(dtype=float),  # (E, nz)
    # Data out:
    flags: wp.array(dtype=wp.int32),  # (E,)
):
    e = wp.tid()
    bad = bool(False)
    for j in range(x.shape[1]):
        if not wp.isfinite(x[e, j]):
            bad = True
    for j in range(z.shape[1]):
        if not wp.isfinite(z[e, j]):
            bad = True
    flags[e] = 0
    if bad:
        flags[e] = PLANNER_NONFINITE_INPUT


@wp.func
def noise_stream(seed: int, call: int, env_offset: int, e: int, samples: int, k: int):
    """The random stream of sample k of environment e in call ``call``: a fresh stream per call, hashed from (seed,
    call index), then one per global sample (its stream does not depend on how environments are split)."""
    calls = wp.rand_init(seed, call)
    return wp.rand_init(wp.randi(calls), (env_offset + e) * samples + k)


@wp.func
def noise_step(previous: float, sigma: float, correlation: float, draw: float, first: bool):
    """The AR(1) noise along the horizon, stationary with std sigma: eps_0 = sigma n_0, eps_h = rho eps_{h-1} +
    sqrt(1 - rho^2) sigma n_h, from the draw n_h ~ N(0, 1)."""
    if first:
        return sigma * draw
    return correlation * previous + wp.sqrt(1.0 - correlation * correlation) * sigma * draw


@wp.func
def rollout_noise(
    noise: wp.array4d(dtype=float),
    e: int,
    k: int,
    t: int,
    j: int,
    previous: float,
    sigma: float,
    correlation: float,
    draw: int,
    n: float,
    writer: bool,
):
    """Sample k's noise at step t, component j, in the fused rollout: with ``draw`` noise_step from ``previous`` and
    the draw n (written by the ``writer`` lane for the update), otherwise read."""
    if draw != 0:
        value = noise_step(previous, sigma, correlation, n, t == 0)
        if writer:
            noise[e, k, t, j] = value
        return value
    return noise[e, k, t, j]


@wp.kernel
def sample_noise(
    # Model:
    sigma: wp.array(dtype=float),  # (nu,)
    correlation: float,  # AR(1) coefficient along the horizon: 0 = white noise per step
    seed: int,
    env_offset: int,  # global index of environment 0 (its stream does not depend on how envs are split)
    # Data in:
    counter: wp.array(dtype=wp.int32),  # (1,): draws so far; advanced by advance_counter
    # Data out:
    noise: wp.array4d(dtype=float),  # (E, K, H, nu)
):
    """The noise of every sample (noise_step along the horizon, on noise_stream's draws); the fused rollout kernel
    (kernels/node.py, ``draw``) draws the same noise as it rolls out."""
    e, k = wp.tid()
    samples, horizon, nu = noise.shape[1], noise.shape[2], noise.shape[3]
    rng = noise_stream(seed, counter[0], env_offset, e, samples, k)
    for h in range(horizon):
        for j in range(nu):
            previous = float(0.0)
            if h > 0:
                previous = noise[e, k, h - 1, j]
            noise[e, k, h, j] = noise_step(previous, sigma[j], correlation, wp.randn(rng), h == 0)


@wp.kernel
def advance_counter(
    # Data in/out:
    counter: wp.array(dtype=wp.int32),
):
    counter[0] = counter[0] + 1


# The temperature's search (MPPIConfig.ess_scale): bisection of log(lambda / mean(J - J_min)) over
# [TEMPERATURE_LOG_LOW, TEMPERATURE_LOG_HIGH] (1e-6 .. 1e4 times the mean cost gap) in TEMPERATURE_ITERATIONS halvings
# (a relative precision of lambda of 2e-5).
TEMPERATURE_LOG_LOW = wp.constant(-13.815511)
TEMPERATURE_LOG_HIGH = wp.constant(9.2103404)
TEMPERATURE_ITERATIONS = 20


@wp.func
def block_sum(value: float):
    """The sum of ``value`` over the threads of the block (every thread gets it)."""
    return wp.tile_extract(wp.tile_sum(wp.tile(value)), 0)


@wp.func
def block_sum2(value: wp.vec2):
    """block_sum of two values at once (one reduction's synchronisations)."""
    return wp.tile_extract(wp.tile_sum(wp.tile(value, preserve_type=True)), 0)


@functools.cache
def sample_weights(threads: int):
    """The weights kernel for blocks of ``threads`` threads (one block per environment; 1 on the CPU
    device, where Warp runs a block as one thread), launched with wp.launch_tiled(dim=E, block_dim=threads).

    w_k = exp(-(J_k - J_min) / lambda) / sum, 0 for non-finite costs. lambda: ``lambda_`` where
    ``ess_scale`` is 0; otherwise the lambda whose effective sample size (sum w)^2 / sum w^2 is
    ess_scale x n^ess_exponent of the n finite samples (within [1, n]): a target set by K alone, the
    same at every H and cost scale (docs/mppi.md). The ESS is monotone in lambda, so a bisection finds
    it; every pass over the K costs is split over the block's threads."""

    @wp.kernel(module="unique", module_options={"block_dim": threads, "enable_backward": False})
    def weights(
        # Model:
        lambda_: float,  # the fixed temperature (ess_scale = 0)
        ess_scale: float,  # the effective sample size to reach: ess_scale x n^ess_exponent; 0: the fixed lambda_
        ess_exponent: float,
        # Data in:
        cost: wp.array2d(dtype=float),  # (E, K)
        # Data in/out:
        flags: wp.array(dtype=wp.int32),  # (E,): PLANNER_NONFINITE_COST added where no cost is finite
        ess_sum: wp.array(dtype=float),  # (E,): the effective sample sizes of the calls since the reset
        calls: wp.array(dtype=wp.int32),  # (E,): the calls since the reset
        # Data out:
        weight: wp.array2d(dtype=float),  # (E, K)
        temperature: wp.array(dtype=float),  # (E,): this call's lambda
        ess: wp.array(dtype=float),  # (E,): this call's effective sample size
    ):
        e, lane = wp.tid()
        samples = cost.shape[1]
        j_min = float(wp.inf)
        count = float(0.0)
        for k in range(lane, samples, wp.static(threads)):
            if wp.isfinite(cost[e, k]):
                j_min = wp.min(j_min, cost[e, k])
                count += 1.0
        j_min = wp.tile_extract(wp.tile_min(wp.tile(j_min)), 0)
        count = block_sum(count)
        gap = float(0.0)  # sum of J - J_min over the finite samples
        for k in range(lane, samples, wp.static(threads)):
            if wp.isfinite(cost[e, k]):
                gap += cost[e, k] - j_min
        gap = block_sum(gap)
        lam = lambda_
        if ess_scale > 0.0 and count > 0.0:
            if gap > 0.0:
                target = wp.clamp(ess_scale * wp.pow(count, ess_exponent), 1.0, count)
                scale = gap / count
                lo = float(TEMPERATURE_LOG_LOW)
                hi = float(TEMPERATURE_LOG_HIGH)
                for _it in range(TEMPERATURE_ITERATIONS):
                    mid = 0.5 * (lo + hi)
                    inv = 1.0 / (scale * wp.exp(mid))
                    s = wp.vec2(0.0, 0.0)  # sum w, sum w^2
                    for k in range(lane, samples, wp.static(threads)):
                        if wp.isfinite(cost[e, k]):
                            w = wp.exp(-(cost[e, k] - j_min) * inv)
                            s = s + wp.vec2(w, w * w)
                    s = block_sum2(s)
                    if s[0] * s[0] < target * s[1]:
                        lo = mid
                    else:
                        hi = mid
                lam = scale * wp.exp(hi)  # the upper end: an ESS of at least the target
            else:
                lam = float(wp.inf)  # every finite cost equal: uniform weights at any lambda
        total = float(0.0)
        for k in range(lane, samples, wp.static(threads)):
            w = float(0.0)
            if wp.isfinite(cost[e, k]) and count > 0.0:
                w = wp.exp(-(cost[e, k] - j_min) / lam)
            weight[e, k] = w
            total += w
        total = block_sum(total)
        squares = float(0.0)
        if total > 0.0:
            for k in range(lane, samples, wp.static(threads)):
                w = weight[e, k] / total
                weight[e, k] = w
                squares += w * w
        squares = block_sum(squares)
        if lane == 0:
            temperature[e] = lam
            calls[e] = calls[e] + 1
            if total > 0.0:
                ess[e] = 1.0 / squares
                ess_sum[e] = ess_sum[e] + 1.0 / squares
            else:
                ess[e] = 0.0
                flags[e] = flags[e] | PLANNER_NONFINITE_COST

    return weights


@functools.cache
def weighted_update(threads: int):
    """The nominal update's kernel for blocks of ``threads`` threads (one block per environment and
    horizon step, the K samples split over its threads; 1 on the CPU device), launched with
    wp.launch_tiled(dim=(E, H), block_dim=threads).

    updated = nominal + sum_k w_k (clamp(nominal + eps_k) - nominal): the perturbation each sample
    actually applied. (One thread per (e, h, j) looping over K was 0.65 ms of a 1.4 ms iteration at
    E = 1, K = 4096, H = 40 on an H100: docs/benchmarks.md.)"""

    @wp.kernel(module="unique", module_options={"block_dim": threads, "enable_backward": False})
    def update(
        # Model:
        u_low: wp.array(dtype=float),
        u_high: wp.array(dtype=float),
        # Data in:
        weight: wp.array2d(dtype=float),  # (E, K)
        nominal: wp.array3d(dtype=float),  # (E, H, nu)
        noise: wp.array4d(dtype=float),  # (E, K, H, nu)
        flags: wp.array(dtype=wp.int32),  # (E,)
        # Data out:
        updated: wp.array3d(dtype=float),  # (E, H, nu)
    ):
        e, h, lane = wp.tid()
        samples = weight.shape[1]
        for j in range(nominal.shape[2]):
            u = nominal[e, h, j]
            acc = float(0.0)
            if flags[e] == 0:
                for k in range(lane, samples, wp.static(threads)):
                    acc += weight[e, k] * (wp.clamp(u + noise[e, k, h, j], u_low[j], u_high[j]) - u)
            acc = block_sum(acc)
            if lane == 0:
                updated[e, h, j] = u + acc

    return update


@wp.kernel
def apply_and_shift(
    # Data in:
    updated: wp.array3d(dtype=float),  # (E, H, nu)
    flags: wp.array(dtype=wp.int32),  # (E,): flagged environments keep their action and nominal
    shift: float,  # rollout steps a control step moves the sequence: dt / plan_dt (1: one step)
    # Data out:
    action: wp.array2d(dtype=float),  # (E, nu): the first action, to apply now
    nominal: wp.array3d(dtype=float),  # (E, H, nu): the warm start of the next call
    flagged_steps: wp.array(dtype=wp.int32),  # (E,): calls since the reset in which the environment was flagged
):
    """The first action applied, the sequence moved ``shift`` steps earlier for the next call (linear between steps,
    the last step held)."""
    e, h, j = wp.tid()
    if flags[e] != 0:
        if h == 0 and j == 0:
            flagged_steps[e] = flagged_steps[e] + 1
        return
    horizon = updated.shape[1]
    if h == 0:
        action[e, j] = updated[e, 0, j]
    at = float(h) + shift
    lo = int(wp.floor(at))
    if lo >= horizon - 1:
        nominal[e, h, j] = updated[e, horizon - 1, j]
    else:
        frac = at - float(lo)
        nominal[e, h, j] = updated[e, lo, j] * (1.0 - frac) + updated[e, lo + 1, j] * frac


@wp.kernel
def push_history(
    # Data in:
    x: wp.array2d(dtype=float),  # (E, nx): the state before the last applied action
    u: wp.array2d(dtype=float),  # (E, nu): that action
    # Data in/out:
    history: wp.array3d(dtype=float),  # (E, M, nx + nu), oldest first
):
    """Drop the oldest (x, u) pair of each environment's history and append the newest."""
    e = wp.tid()
    m, width = history.shape[1], history.shape[2]
    nx = x.shape[1]
    for i in range(m - 1):
        for c in range(width):
            history[e, i, c] = history[e, i + 1, c]
    for c in range(nx):
        history[e, m - 1, c] = x[e, c]
    for c in range(width - nx):
        history[e, m - 1, nx + c] = u[e, c]


@wp.kernel
def gather_columns(
    # Model:
    columns: wp.array(dtype=wp.int32),  # (n,) columns of x to keep
    # Data in:
    x: wp.array2d(dtype=float),  # (E, nx) the robot's observed state
    # Data out:
    out: wp.array2d(dtype=float),  # (E, n) a model's state
):
    e, c = wp.tid()
    out[e, c] = x[e, columns[c]]


@wp.kernel
def offset_free_reference(
    # Model:
    state_columns: wp.array(dtype=wp.int32),  # (d,) the tracked columns of x
    reference_columns: wp.array(dtype=wp.int32),  # (d,) the reference's columns they track
    gain: float,  # share of the error added to the offset per call
    radius: float,  # m: integrate only while the error's norm is below it
    limit: float,  # m: bound of each offset column
    # Data in:
    x: wp.array2d(dtype=float),  # (E, nx)
    reference: wp.array3d(dtype=float),  # (E, H, R) the task's reference (not changed)
    # Data in/out:
    offset: wp.array2d(dtype=float),  # (E, d) the integral of the error
    # Data out:
    shifted: wp.array3d(dtype=float),  # (E, H, R) the reference, its tracked columns + offset
):
    """Integral action (MPPIConfig.integral_gain): the tracked error against the reference's first
    step, integrated while it is small and finite (no wind-up on the approach, no NaN kept), and the
    whole horizon's reference shifted by the integral into the planner's own copy."""
    e = wp.tid()
    d = state_columns.shape[0]
    squared = float(0.0)
    for i in range(d):
        error = reference[e, 0, reference_columns[i]] - x[e, state_columns[i]]
        squared += error * error
    if wp.isfinite(squared) and squared < radius * radius:
        for i in range(d):
            error = reference[e, 0, reference_columns[i]] - x[e, state_columns[i]]
            offset[e, i] = wp.clamp(offset[e, i] + gain * error, -limit, limit)
    for h in range(reference.shape[1]):
        for r in range(reference.shape[2]):
            shifted[e, h, r] = reference[e, h, r]
        for i in range(d):
            shifted[e, h, reference_columns[i]] += offset[e, i]
