"""Warp inference of the adaptive module h (1-D CNN over the (x, u) history, then an MLP), of the
baselines' transition encoder (an MLP over (x_{i+1} - x_i, u_i) rows) and of the environment
encoder g (an MLP): one thread per output element, generic over widths (runtime
shapes), so a checkpoint of any size runs without a new compile. Layouts follow torch: activations
(E, C, L), conv weights (C_out, C_in, K), dense weights (out, in)."""

import warp as wp

wp.set_module_options({"enable_backward": False})

ACT_NONE = wp.constant(0)
ACT_RELU = wp.constant(1)
ACT_TANH = wp.constant(2)
ACT_SILU = wp.constant(3)
ACT_ELU = wp.constant(4)
ACTIVATION_IDS = {"relu": 1, "tanh": 2, "silu": 3, "elu": 4}


@wp.kernel
def normalise_rows(
    # Model:
    mean: wp.array(dtype=float),
    std: wp.array(dtype=float),
    # Data in:
    inp: wp.array2d(dtype=float),
    # Data out:
    out: wp.array2d(dtype=float),
):
    e, c = wp.tid()
    out[e, c] = (inp[e, c] - mean[c]) / std[c]


@wp.kernel
def normalise_history(
    # Model:
    mean: wp.array(dtype=float),
    std: wp.array(dtype=float),
    # Data in:
    history: wp.array3d(dtype=float),  # (E, M, C) oldest first
    # Data out:
    out: wp.array3d(dtype=float),  # (E, C, M)
):
    e, m, c = wp.tid()
    out[e, c, m] = (history[e, m, c] - mean[c]) / std[c]


@wp.kernel
def conv1d_relu(
    # Model:
    weight: wp.array3d(dtype=float),
    bias: wp.array(dtype=float),
    stride: int,
    # Data in:
    inp: wp.array3d(dtype=float),
    # Data out:
    out: wp.array3d(dtype=float),
):
    """out[e, o, t] = relu(bias[o] + sum_{c, k} weight[o, c, k] inp[e, c, t * stride + k])."""
    e, o, t = wp.tid()
    acc = bias[o]
    for c in range(weight.shape[1]):
        for k in range(weight.shape[2]):
            acc += weight[o, c, k] * inp[e, c, t * stride + k]
    out[e, o, t] = wp.max(acc, 0.0)


@wp.kernel
def dense(
    # Model:
    weight: wp.array2d(dtype=float),
    bias: wp.array(dtype=float),
    activation: int,
    # Data in:
    inp: wp.array2d(dtype=float),
    # Data out:
    out: wp.array2d(dtype=float),
):
    """out[e, o] = act(bias[o] + weight[o, :] . inp[e, :])."""
    e, o = wp.tid()
    acc = bias[o]
    for i in range(weight.shape[1]):
        acc += weight[o, i] * inp[e, i]
    if activation == ACT_RELU:
        acc = wp.max(acc, 0.0)
    elif activation == ACT_TANH:
        acc = wp.tanh(acc)
    elif activation == ACT_SILU:
        acc = acc / (1.0 + wp.exp(-acc))
    elif activation == ACT_ELU:
        acc = wp.where(acc > 0.0, acc, wp.exp(acc) - 1.0)
    out[e, o] = acc


@wp.kernel
def transition_rows(
    # Model:
    delta_mean: wp.array(dtype=float),
    delta_std: wp.array(dtype=float),
    u_mean: wp.array(dtype=float),
    u_std: wp.array(dtype=float),
    # Data in:
    history: wp.array3d(dtype=float),  # (E, M, nx + nu) rows (x_i, u_i) oldest first
    x: wp.array2d(dtype=float),  # (E, nx): x_k, the state after the last row
    # Data out:
    out: wp.array2d(dtype=float),  # (E, M * (nx + nu)): the normalised (x_{i+1} - x_i, u_i) rows, flattened
):
    """The transition encoder's input (CaDM, meta): row i's state difference to the next row (to
    x_k for the last one) and its action, normalised as in training."""
    e, i, c = wp.tid()
    nx = x.shape[1]
    width = history.shape[2]
    v = float(0.0)
    if c < nx:
        nxt = x[e, c]
        if i + 1 < history.shape[1]:
            nxt = history[e, i + 1, c]
        v = (nxt - history[e, i, c] - delta_mean[c]) / delta_std[c]
    else:
        v = (history[e, i, c] - u_mean[c - nx]) / u_std[c - nx]
    out[e, i * width + c] = v


@wp.kernel
def lead_latent(
    # Model:
    ahead: float,  # L: the lead in control steps
    history: int,  # M: the transitions of a full history
    # Data in:
    z: wp.array2d(dtype=float),  # (E, nz): this step's estimate z~_k
    counts: wp.array(dtype=wp.int32),  # (2,): transitions pushed into the history, calls, since the reset
    # Data in/out:
    ring: wp.array3d(dtype=float),  # (E, S + 1, nz): the last S + 1 estimates, call k in slot k mod (S + 1)
    # Data out:
    out: wp.array2d(dtype=float),  # (E, nz)
    rate: wp.array2d(dtype=float),  # (E, nz): the trend per step, (z~_k - z~_{k-S}) / S (0 before)
):
    """z~_k + L (z~_k - z~_{k-S}) / S once z~_{k-S} came from a full history, else z~_k."""
    e, c = wp.tid()
    slots = ring.shape[1]
    window = slots - 1
    calls = counts[1]
    v = z[e, c]
    ring[e, calls % slots, c] = v
    trend = float(0.0)
    if calls >= window and counts[0] - window >= history:
        trend = (v - ring[e, (calls - window) % slots, c]) / float(window)
    out[e, c] = v + ahead * trend
    rate[e, c] = trend


@wp.kernel
def count_transition(
    # Data in:
    call: int,  # 1: the planner's own step (pushed after its call), 0: a witnessed one
    # Data in/out:
    counts: wp.array(dtype=wp.int32),  # (2,): transitions pushed, calls
):
    counts[0] = counts[0] + 1
    counts[1] = counts[1] + call
