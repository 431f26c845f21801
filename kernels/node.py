"""Warp inference of a trained State Net fused with its integrator: one thread per sample, a block
of ``rows`` samples shares each layer as a tile matmul (weights (out, in) x activations (in, rows)).

The kernel is built per architecture (layer widths, activation, integrator, state layout) by
``state_net_step_kernel``; widths become compile-time tile shapes through closure constants and the
layer loop is unrolled. All weights are loaded into one tile per block before the integrator's stages, which run in a
runtime loop over views of it (Warp's CPU tile arena grows with every tile expression a loop
iteration runs; loading the weights inside the loop overflowed it from two stages of a 3 x 128
net). Explicit Runge-Kutta
schemes whose stage s only uses stage s - 1 (Euler, midpoint, RK4), with coefficients
x_s = x + c_s dt k_{s-1}, x_next = x + dt sum_s b_s k_s.
"""

import warp as wp

RK_STAGES = {"euler": ((0.0,), (1.0,)), "midpoint": ((0.0, 0.5), (0.0, 1.0)),
             "rk4": ((0.0, 0.5, 0.5, 1.0), (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0))}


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


def state_net_step_kernel(dims: tuple[int, ...], activation: str, nx: int, nu: int, nz: int, kind: str, integrator: str,
                          quaternion: tuple[int, int] | None, rows: int):
    """Build the kernel for one architecture. dims = (inputs, hidden..., nx) of the State Net."""
    n_in, n_layers = dims[0], len(dims) - 1
    n_state_in = n_in - nu - nz
    offsets = [sum(dims[1 : l + 1]) for l in range(n_layers)]
    c, b = RK_STAGES[integrator] if kind == "node" else ((0.0,), (1.0,))
    n_stages = len(c)
    act = ACTIVATIONS[activation]
    qa, qb = quaternion if quaternion else (0, 0)
    vec_x = wp.types.vector(length=nx, dtype=float)
    vec_in = wp.types.vector(length=n_in, dtype=float)

    # Warp's own tile GEMM, not MathDx: MathDx compiles for minutes per shape on the GPU (measured
    # elsewhere: ~246 s for seven shapes); which is faster at run time is for the MPPI benchmark.
    @wp.kernel(enable_backward=False, module="unique", module_options={"block_dim": rows, "enable_mathdx_gemm": False})
    def state_net_step(
        # Model:
        weights: wp.array2d(dtype=float),  # layers stacked by rows: (sum of widths, max input width)
        biases: wp.array2d(dtype=float),  # (sum of widths, 1)
        state_index: wp.array(dtype=int),  # the state components the State Net sees
        norm: wp.array2d(dtype=float),  # rows: x mean, x std, u mean, u std, out mean, out std (padded)
        rk: wp.array2d(dtype=float),  # (2, stages): c, b
        dt: float,
        n: int,
        # Data in:
        x: wp.array2d(dtype=float),
        u: wp.array2d(dtype=float),
        z: wp.array2d(dtype=float),
        # Data out:
        x_out: wp.array2d(dtype=float),
    ):
        blk, lane = wp.tid()
        i = wp.min(blk * rows + lane, n - 1)  # every lane takes part in the tile ops
        x0 = vec_x()
        for k in range(nx):
            x0[k] = x[i, k]
        inp = vec_in()
        for k in range(nu):
            inp[n_state_in + k] = (u[i, k] - norm[2, k]) / norm[3, k]
        for k in range(nz):
            inp[n_state_in + nu + k] = z[i, k]
        # Every weight once per block, before the stage loop; the layers are views into it.
        w_all = wp.tile_load(weights, shape=(wp.static(sum(dims[1:])), wp.static(max(dims[:-1]))))
        b_all = wp.tile_load(biases, shape=(wp.static(sum(dims[1:])), 1))
        k_prev = vec_x()
        acc = vec_x()
        for s in range(n_stages):
            xs = x0 + (rk[0, s] * dt) * k_prev
            for k in range(n_state_in):
                j = state_index[k]
                inp[k] = (xs[j] - norm[0, j]) / norm[1, j]
            h = wp.tile(inp)
            for l in range(wp.static(n_layers)):
                w = wp.tile_view(w_all, offset=(wp.static(offsets[l]), 0), shape=(wp.static(dims[l + 1]), wp.static(dims[l])))
                bias = wp.tile_view(b_all, offset=(wp.static(offsets[l]), 0), shape=(wp.static(dims[l + 1]), 1))
                h = wp.tile_matmul(w, h) + wp.tile_broadcast(bias, shape=(wp.static(dims[l + 1]), rows))
                if wp.static(l < n_layers - 1):
                    h = wp.tile_map(act, h)
            r = wp.untile(h)
            for k in range(nx):
                k_prev[k] = norm[4, k] + norm[5, k] * r[k]
            acc = acc + rk[1, s] * k_prev
        x1 = x0 + dt * acc
        if wp.static(qb > qa):
            qn = float(0.0)
            for k in range(qa, qb):
                qn += x1[k] * x1[k]
            qn = wp.sqrt(wp.max(qn, 1.0e-24))
            for k in range(qa, qb):
                x1[k] = x1[k] / qn
        if blk * rows + lane < n:
            for k in range(nx):
                x_out[i, k] = x1[k]

    return state_net_step
