"""Warp inference of a trained State Net fused with its integrator and, for MPPI, with the rollout
over the horizon and the cost. A block of ``threads`` threads owns ``rows`` samples: the layers are
tile matmuls (weights (out, in) x activations (in, rows)) that all the block's threads share, and
thread ``lane < rows`` runs sample ``lane``'s scalar work (normalisation, integrator, unit-block
renormalisation, cost), writing its inputs into the shared input tile (tile_scatter_masked) and
reading its outputs back (tile_extract). Lanes >= rows repeat the last sample's scalar work and
only help with the matmuls, so ``threads`` can exceed ``rows``: the matmul work per sample is large
(3 x 128: ~75 k FLOP per evaluation), the scalar work small.

The kernel is built per architecture (layer widths, activation, integrator, the state's unit blocks),
tile layout (``TileLayout``) and robot stage cost (a ``wp.func`` closed over, see wpcanode.robot.StageCost)
by ``node_rollout_kernel``; widths become compile-time tile shapes through
closure constants. Hidden layers of one width run in a runtime loop over views of one stacked
weight tile, so their activation tiles exist once (Warp reserves shared memory for every tile
expression in the code, not per execution). ``preload``: all weights loaded into tiles once per
block before the horizon (needed on the CPU device, whose tile arena grows with every tile
expression a loop iteration runs); otherwise each layer's weights are loaded where they are used
(L2-resident, less shared memory). Explicit Runge-Kutta schemes whose stage s only uses stage s - 1
(Euler, midpoint, RK4): x_s = x + c_s dt k_{s-1}, x_next = x + dt sum_s b_s k_s.

``precision`` (PRECISIONS): the matmuls' operands. "fp32": fp32 tiles through Warp's own tile GEMM
(fast to compile). "tf32", "fp16", "bf16": cuBLASDx (MathDx) GEMMs on the tensor cores with fp32
accumulation: tf32 keeps fp32 tiles and the tensor cores truncate the operands to TF32 (the low 13
mantissa bits dropped); fp16/bf16 keep the weights and the layer inputs in half precision (half the
shared memory) and everything else in
fp32 (layer outputs, bias, activation, state, integrator, cost). On the CPU device there is no MathDx:
tf32 computes in fp32, fp16/bf16 with half-precision operands and fp32 accumulation (the same
rounding of weights and inputs as on CUDA).

Sample n = e K + k of environment e starts from x0[e] and applies, at step h, u = clamp(nominal[e, h] + noise[e, k,
h], u_low, u_high) (with a ramp r > 0, a linear hold over a longer step: u_h + r (u_{h+1} - u_h), the mean of the
control steps' actions, the last step held) with the latent z[e] + min(h, z_steps) z_rate[e] (a latent that changes
along the horizon; z_steps = 0: z[e] at every step). The noise is read, or with ``draw`` drawn as the rollout goes
(kernels/mppi.py noise_stream and noise_step, sample_noise's stream and recursion: the same values) and written to
``noise`` for the update. A single model step is the case K = H = 1 with zero noise."""

from typing import NamedTuple

import warp as wp

from .costs import action_cost, step_scale
from .mppi import noise_stream, rollout_noise

RK_STAGES = {
    "euler": ((0.0,), (1.0,)),
    "midpoint": ((0.0, 0.5), (0.0, 1.0)),
    "rk4": ((0.0, 0.5, 0.5, 1.0), (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)),
}


@wp.func
def silu(x: float):
    return x / (1.0 + wp.exp(-x))


@wp.func
def relu(x: float):
    return wp.max(x, 0.0)


@wp.func
def elu(x: float):
    return wp.where(x > 0.0, x, wp.exp(x) - 1.0)


ACTIVATIONS = {"tanh": wp.tanh, "silu": silu, "relu": relu, "elu": elu}


class TileLayout(NamedTuple):
    """How a block of the rollout kernel is laid out: samples per block, threads per block, and
    whether the weights are preloaded (see the module docstring)."""

    rows: int
    threads: int
    preload: bool


CPU_LAYOUT = TileLayout(1, 1, True)  # Warp runs one lane per block on the CPU device

PRECISIONS = ("fp32", "tf32", "fp16", "bf16")
HALF_TYPES = {"fp16": wp.float16, "bf16": wp.bfloat16}  # the weights' and layer inputs' dtype


def node_rollout_kernel(
    dims: tuple[int, ...],
    activation: str,
    nx: int,
    nu: int,
    nz: int,
    kind: str,
    integrator: str,
    unit_blocks: tuple[tuple[int, int], ...],
    layout: TileLayout,
    state_cost=None,
    precision: str = "fp32",
    time_input: bool = False,
    fast_math: bool = False,
):
    """Build the rollout kernel for one architecture. dims = (inputs, hidden..., nx) of the State Net, whose last
    input is the step input tau (the kernel's ``step_input``) where ``time_input`` (a time-conditioned NODE);
    unit_blocks: up to two [start, stop) ranges of the state renormalised after every step (quaternion,
    heading); state_cost: a robot's wp.func state_cost(x, reference, e, h, weights, obstacles) (adds
    the MPPI cost with the generic action and terminal terms), or None for the bare model step;
    precision: one of PRECISIONS (the module docstring); fast_math: CUDA's fast math (hardware tanh, exp and division
    approximations; WarpStateNet sets it for the half precisions on CUDA, where it changes the sample costs by less than
    the half-precision operands do: docs/benchmarks.md)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision {precision!r}: expected one of {', '.join(PRECISIONS)}")
    rows, threads, preload = layout
    if not 1 <= rows <= threads:
        raise ValueError(f"tile layout {layout}: expected 1 <= rows <= threads")
    n_in, n_layers = dims[0], len(dims) - 1
    n_state_in = n_in - nu - nz - int(time_input)
    offsets = [sum(dims[1 : layer + 1]) for layer in range(n_layers)]
    width = dims[1]
    # Layers 1 .. n_layers - 2 map width -> width when every hidden layer has one width: they run in
    # a runtime loop over one stacked tile; otherwise every layer is its own unrolled tile expression.
    looped = n_layers >= 3 and len(set(dims[1:-1])) == 1
    mid = n_layers - 2 if looped else 0
    unrolled = [0, n_layers - 1] if looped else list(range(n_layers))
    c, b = RK_STAGES[integrator] if kind == "node" else ((0.0,), (1.0,))
    n_stages = len(c)
    act = ACTIVATIONS[activation]
    if len(unit_blocks) > 2:
        raise ValueError(f"unit_blocks {unit_blocks}: expected at most two (quaternion, heading)")
    (ua, ub), (va, vb) = (tuple(unit_blocks) + ((0, 0), (0, 0)))[:2]
    with_cost = state_cost is not None
    last = n_layers - 1
    vec_x = wp.types.vector(length=nx, dtype=float)
    vec_u = wp.types.vector(length=nu, dtype=float)
    half = precision in HALF_TYPES
    tf32 = precision == "tf32"
    wtype = HALF_TYPES.get(precision, float)

    # fp32: Warp's own tile GEMM, not MathDx, which compiles for tens of seconds per GEMM shape on the
    # GPU (tools/bench_mppi's first-call rows); the tensor-core precisions need MathDx.
    options = {"block_dim": threads, "enable_mathdx_gemm": precision != "fp32", "enable_backward": False}
    if fast_math:
        options["fast_math"] = True

    @wp.kernel(enable_backward=False, module="unique", module_options=options)
    def node_rollout(
        # Model:
        weights: wp.array2d(dtype=wtype),  # layers stacked by rows: (sum of widths, max input width)
        biases: wp.array2d(dtype=float),  # (sum of widths, 1)
        state_index: wp.array(dtype=int),  # the state components the State Net sees
        norm: wp.array2d(dtype=float),  # rows: x mean, x std, u mean, u std, out mean, out std (padded)
        rk: wp.array2d(dtype=float),  # (2, stages): c, b
        dt: float,  # the model step (the planner's, mppi.plan_dt)
        step_input: float,  # tau of that step (a time-conditioned State Net's last input; unused otherwise)
        # Planner:
        u_low: wp.array(dtype=float),
        u_high: wp.array(dtype=float),
        u_ref: wp.array(dtype=float),  # the action the magnitude term pulls towards (e.g. hover)
        cost_weights: wp.array(dtype=float),  # kernels/costs.py row
        obstacles: wp.array2d(dtype=float),
        ramp: float,  # the next step's share in a step's action (MPPI.ramp; 0: each step's own, held)
        samples: int,  # K per environment
        n: int,  # E K
        # (the noise's, kernels/mppi.py sample_noise, used with draw)
        sigma: wp.array(dtype=float),  # (nu,)
        correlation: float,
        seed: int,
        env_offset: int,
        counter: wp.array(dtype=wp.int32),  # (1,): the call's index
        draw: int,  # 1: draw the noise here (and write it); 0: read it
        # Data in:
        x0: wp.array2d(dtype=float),  # (E, nx)
        z: wp.array2d(dtype=float),  # (E, nz): the latent at the horizon's first step
        z_rate: wp.array2d(dtype=float),  # (E, nz): its change per step along the horizon
        z_steps: int,  # the steps it changes for (then held); 0: z all along the horizon
        nominal: wp.array3d(dtype=float),  # (E, H, nu)
        last_action: wp.array2d(dtype=float),  # (E, nu): the action applied before, for the rate term
        reference: wp.array3d(dtype=float),  # (E, H, the cost's reference width), with_cost only
        # Data in/out:
        noise: wp.array4d(dtype=float),  # (E, K, H, nu): read, or written with draw
        # Data out:
        x_out: wp.array2d(dtype=float),  # (E K, nx): the final state
        cost_out: wp.array(dtype=float),  # (E K,), with_cost only
    ):
        blk, lane = wp.tid()
        col = wp.min(lane, wp.static(rows - 1))  # this thread's sample column in the tiles
        owner = lane < wp.static(rows)
        i = wp.min(blk * wp.static(rows) + col, n - 1)  # every lane takes part in the tile ops
        e = i / samples
        k = i - e * samples
        if wp.static(preload):
            b_all = wp.tile_load(biases, shape=(wp.static(sum(dims[1:])), 1))
            if wp.static(looped):  # exact tiles: first layer, the stacked width -> width layers, last layer
                w_first = wp.tile_load(weights, shape=(wp.static(dims[1]), wp.static(dims[0])))
                w_mid = wp.tile_load(
                    weights, shape=(wp.static(mid * width), wp.static(width)), offset=(wp.static(offsets[1]), 0)
                )
                w_last = wp.tile_load(
                    weights, shape=(wp.static(dims[-1]), wp.static(width)), offset=(wp.static(offsets[last]), 0)
                )
            else:  # one padded tile of every layer
                w_all = wp.tile_load(weights, shape=(wp.static(sum(dims[1:])), wp.static(max(dims[:-1]))))
        inp_t = wp.tile_zeros(shape=(wp.static(n_in), wp.static(rows)), dtype=wtype, storage="shared")
        x = vec_x()
        for j in range(nx):
            x[j] = x0[e, j]
        u_prev = vec_u()
        for j in range(nu):
            u_prev[j] = last_action[e, j]
        total = float(0.0)
        horizon = nominal.shape[1]
        writer = owner and blk * wp.static(rows) + lane < n  # the lane that owns sample i (writes its results)
        rng = wp.uint32(0)
        if draw != 0:
            rng = noise_stream(seed, counter[0], env_offset, e, samples, k)
        eps = vec_u()  # this step's noise; eps_next the next step's (drawn, or read, a step ahead)
        for j in range(wp.static(nu)):
            draw_n = wp.where(draw != 0, wp.randn(rng), 0.0)
            eps[j] = rollout_noise(noise, e, k, 0, j, 0.0, sigma[j], correlation, draw, draw_n, writer)
        n_mid = int(0)
        if wp.static(looped):  # = mid, from a runtime shape: Warp unrolls loops over constant ranges
            n_mid = (weights.shape[0] - wp.static(dims[1] + dims[-1])) / wp.static(width)
        if wp.static(time_input):
            wp.tile_scatter_masked(inp_t, wp.static(n_in - 1), col, wtype(step_input), owner)
        for h in range(horizon):
            if h <= z_steps:  # z + min(h, z_steps) z_rate: written while it changes
                for j in range(wp.static(nz)):
                    zj = z[e, j] + float(h) * z_rate[e, j]
                    wp.tile_scatter_masked(inp_t, wp.static(n_state_in + nu) + j, col, wtype(zj), owner)
            eps_next = vec_u()
            if h + 1 < horizon:
                for j in range(wp.static(nu)):
                    draw_n = wp.where(draw != 0, wp.randn(rng), 0.0)
                    eps_next[j] = rollout_noise(
                        noise, e, k, h + 1, j, eps[j], sigma[j], correlation, draw, draw_n, writer
                    )
            u = vec_u()
            for j in range(wp.static(nu)):
                u[j] = wp.clamp(nominal[e, h, j] + eps[j], u_low[j], u_high[j])
                if ramp > 0.0 and h + 1 < horizon:  # a linear hold: the mean of the control steps' actions
                    u_next = wp.clamp(nominal[e, h + 1, j] + eps_next[j], u_low[j], u_high[j])
                    u[j] = u[j] + ramp * (u_next - u[j])
                wp.tile_scatter_masked(
                    inp_t, wp.static(n_state_in) + j, col, wtype((u[j] - norm[2, j]) / norm[3, j]), owner
                )
            k_prev = vec_x()
            acc = vec_x()
            for s in range(n_stages):
                xs = x + (rk[0, s] * dt) * k_prev
                for j in range(wp.static(n_state_in)):
                    m = state_index[j]
                    wp.tile_scatter_masked(inp_t, j, col, wtype((xs[m] - norm[0, m]) / norm[1, m]), owner)
                for layer in range(wp.static(n_layers)):  # unrolled; the width -> width layers in a runtime loop
                    if wp.static(layer in unrolled):
                        if wp.static(preload and looped and layer == 0):
                            w = w_first
                        elif wp.static(preload and looped):
                            w = w_last
                        elif wp.static(preload):
                            w = wp.tile_view(
                                w_all,
                                offset=(wp.static(offsets[layer]), 0),
                                shape=(wp.static(dims[layer + 1]), wp.static(dims[layer])),
                            )
                        if wp.static(preload):
                            bias = wp.tile_view(
                                b_all, offset=(wp.static(offsets[layer]), 0), shape=(wp.static(dims[layer + 1]), 1)
                            )
                        else:
                            w = wp.tile_load(
                                weights,
                                shape=(wp.static(dims[layer + 1]), wp.static(dims[layer])),
                                offset=(wp.static(offsets[layer]), 0),
                            )
                            bias = wp.tile_load(
                                biases, shape=(wp.static(dims[layer + 1]), 1), offset=(wp.static(offsets[layer]), 0)
                            )
                        if wp.static(layer == 0):
                            a = inp_t
                        # (inline at both GEMM sites: a wp.func cannot return an owning shared tile, and
                        # tile_matmul's precision must be a literal)
                        bias_t = wp.tile_broadcast(bias, shape=(wp.static(dims[layer + 1]), wp.static(rows)))
                        if wp.static(half):  # half operands, an fp32 result
                            o = wp.tile_zeros(shape=(wp.static(dims[layer + 1]), wp.static(rows)), dtype=float)
                            wp.tile_matmul(w, a, o, beta=0.0)
                            y = o + bias_t
                        elif wp.static(tf32):
                            y = wp.tile_matmul(w, a, precision="tf32") + bias_t
                        else:
                            y = wp.tile_matmul(w, a) + bias_t
                        if wp.static(layer < n_layers - 1):  # the next layer's input: a (wtype)
                            if wp.static(half):
                                a = wp.tile_astype(wp.tile_map(act, y), wtype)
                            else:
                                a = wp.tile_map(act, y)
                    elif wp.static(layer == 1):
                        for hid in range(n_mid):
                            row = wp.static(offsets[1]) + hid * wp.static(width)
                            if wp.static(preload):  # (own names: a loop-carried name must keep one tile type)
                                w_h = wp.tile_view(
                                    w_mid,
                                    offset=(row - wp.static(offsets[1]), 0),
                                    shape=(wp.static(width), wp.static(width)),
                                )
                                b_h = wp.tile_view(b_all, offset=(row, 0), shape=(wp.static(width), 1))
                            else:
                                w_h = wp.tile_load(weights, shape=(wp.static(width), wp.static(width)), offset=(row, 0))
                                b_h = wp.tile_load(biases, shape=(wp.static(width), 1), offset=(row, 0))
                            b_t = wp.tile_broadcast(b_h, shape=(wp.static(width), wp.static(rows)))
                            if wp.static(half):
                                o_h = wp.tile_zeros(shape=(wp.static(width), wp.static(rows)), dtype=float)
                                wp.tile_matmul(w_h, a, o_h, beta=0.0)
                                a = wp.tile_astype(wp.tile_map(act, o_h + b_t), wtype)
                            elif wp.static(tf32):
                                a = wp.tile_map(act, wp.tile_matmul(w_h, a, precision="tf32") + b_t)
                            else:
                                a = wp.tile_map(act, wp.tile_matmul(w_h, a) + b_t)
                for j in range(nx):
                    k_prev[j] = norm[4, j] + norm[5, j] * wp.tile_extract(y, j, col)
                acc = acc + rk[1, s] * k_prev
            x = x + dt * acc
            if wp.static(ub > ua):
                qn = float(0.0)
                for j in range(ua, ub):
                    qn += x[j] * x[j]
                qn = wp.sqrt(wp.max(qn, 1.0e-24))
                for j in range(ua, ub):
                    x[j] = x[j] / qn
            if wp.static(vb > va):
                hn = float(0.0)
                for j in range(va, vb):
                    hn += x[j] * x[j]
                hn = wp.sqrt(wp.max(hn, 1.0e-24))
                for j in range(va, vb):
                    x[j] = x[j] / hn
            if wp.static(with_cost):
                c = state_cost(x, reference, e, h, cost_weights, obstacles)
                c += action_cost(u, u_prev, nu, cost_weights, u_ref, u_low, u_high)
                total += step_scale(c, h, horizon, cost_weights)
            u_prev = u
            eps = eps_next
        if writer:
            for j in range(nx):
                x_out[i, j] = x[j]
            if wp.static(with_cost):
                cost_out[i] = total

    return node_rollout
