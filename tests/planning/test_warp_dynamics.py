"""The State Net fused with its integrator in a Warp tile kernel against the torch model, on the
same weights and inputs (fp32, ~1e-5 relative), for every integrator, both model kinds, several
widths and activations, state layouts with one or two unit blocks, and batches from 1 upwards."""

import copy

import numpy as np
import pytest
import torch
import warp as wp

from wpcanode.core.config import ConfigError
from wpcanode.learning.models import ContextDynamics, ModelConfig
from wpcanode.planning.warp_dynamics import WarpStateNet
from wpcanode.robot import Layout

QUAD = Layout(
    ("px", "py", "pz", "vx", "vy", "vz", "qx", "qy", "qz", "qw"),
    ("thrust", "wx", "wy", "wz"),
    ("wind_fx", "wind_fy", "wind_fz"),
    (("position", 0, 3), ("velocity", 3, 6), ("quaternion", 6, 10)),
)
# a made-up layout with two unit blocks, a heading before a quaternion, to exercise the generic code
TWO_UNITS = Layout(
    ("x", "y", "c", "s", "vx", "vy", "qx", "qy", "qz", "qw"),
    ("a", "b", "c", "d"),
    ("e0", "e1", "e2"),
    (("position", 0, 2), ("heading", 2, 4), ("velocity", 4, 6), ("quaternion", 6, 10)),
)
CASES = [
    ("node", "euler", "tanh", (128, 128, 128), False),  # the paper's setting
    ("node", "rk4", "silu", (16, 24, 16), True),
    ("node", "midpoint", "relu", (64, 64), False),
    ("mlp", "euler", "elu", (32,), False),
]


def random_model(kind, integrator, activation, hidden, use_position, seed=0, layout=QUAD):
    torch.manual_seed(seed)
    model = ContextDynamics(
        ModelConfig(
            kind=kind,
            integrator=integrator,
            activation=activation,
            hidden=hidden,
            latent_dim=6,
            use_position=use_position,
            history=24,
        ),
        layout,
        0.02,
    )
    with torch.no_grad():  # normalisers away from identity so that every term is exercised
        for name in ("x", "u", "out"):
            getattr(model, f"{name}_mean").normal_(0, 0.3)
            getattr(model, f"{name}_std").uniform_(0.5, 2.0)
    return model


def inputs(n, seed=1, layout=QUAD):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 10, generator=g)
    for a, b in layout.unit_blocks():
        x[:, a:b] /= x[:, a:b].norm(dim=1, keepdim=True)
    return x, torch.randn(n, 4, generator=g), torch.randn(n, 6, generator=g)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}-{len(c[3])}x{c[3][0]}")
def test_warp_state_net_matches_torch(case, device):
    model = random_model(*case)
    net = WarpStateNet(model, device)
    sizes = (1, 7, 300) if device == "cpu" else (1, 7, 1000, 100_000)
    for n in sizes:
        x, u, z = inputs(n)
        ref = model.step(x, u, z).detach().numpy()
        out = net.step(*(wp.array(a.numpy(), dtype=float, device=device) for a in (x, u, z))).numpy()
        np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())
        np.testing.assert_allclose(np.linalg.norm(out[:, 6:], axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_two_unit_blocks_are_renormalised_like_torch(integrator, device):
    model = random_model("node", integrator, "tanh", (32, 32), False, layout=TWO_UNITS)
    net = WarpStateNet(model, device)
    x, u, z = inputs(50, layout=TWO_UNITS)
    ref = model.step(x, u, z).detach().numpy()
    out = net.step(*(wp.array(a.numpy(), dtype=float, device=device) for a in (x, u, z))).numpy()
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())
    for a, b in TWO_UNITS.unit_blocks():
        np.testing.assert_allclose(np.linalg.norm(out[:, a:b], axis=1), 1.0, atol=1e-6)


def test_warp_rollout_stays_with_torch(device):
    """Fifty autoregressive steps: the fp32 rounding of the two implementations stays small."""
    model = random_model("node", "euler", "tanh", (64, 64), False)
    net = WarpStateNet(model, device)
    x, _, z = inputs(16)
    u = torch.randn(50, 16, 4, generator=torch.Generator().manual_seed(3))
    xw = wp.array(x.numpy(), dtype=float, device=device)
    zw = wp.array(z.numpy(), dtype=float, device=device)
    with torch.no_grad():
        xt = x
        for k in range(50):
            xt = model.step(xt, u[k], z)
            xw = net.step(xw, wp.array(u[k].numpy(), dtype=float, device=device), zw)
    np.testing.assert_allclose(xw.numpy(), xt.numpy(), rtol=1e-4, atol=1e-4 * np.abs(xt.numpy()).max())


def test_layout_choice_counts_shared_memory_like_warp():
    """Warp's code generator counts the rollout kernel's shared tiles for a CUDA target (no GPU needed;
    for the previous kernel design this count equalled the H100's launch requests to the byte). The
    count grows with the samples per block and with preloading, the hidden layers of one width are
    counted once (a runtime loop), and the chosen layout is the first candidate that fits."""
    from wpcanode.kernels.node import TileLayout

    from wpcanode.planning.warp_dynamics import CUDA_LAYOUTS, choose_layout, kernel_shared_bytes

    def build(hidden, layout):
        net = WarpStateNet(random_model("node", "euler", "tanh", hidden, False), "cpu")
        return net._kernel(layout, None)

    deep = lambda lay: build((128,) * 5, lay)  # noqa: E731
    b = {
        lay: kernel_shared_bytes(deep(lay))
        for lay in (TileLayout(16, 128, False), TileLayout(32, 128, False), TileLayout(32, 128, True))
    }
    assert b[TileLayout(16, 128, False)] < b[TileLayout(32, 128, False)] < b[TileLayout(32, 128, True)]
    # per layer: at least the input, the three width x width weight loads (one tile in the loop) and two
    # activation tiles per distinct layer expression; far below five unrolled layers' worth
    per_layer = b[TileLayout(32, 128, False)]
    assert 4 * 128 * 128 < per_layer < 4 * (3 * 128 * 128 + 5 * 2 * 128 * 32)
    assert kernel_shared_bytes(build((128,) * 3, TileLayout(32, 128, False))) == per_layer  # depth is free
    h100 = int(232_448 * 0.97)
    chosen = choose_layout(deep, h100, 90)
    assert kernel_shared_bytes(deep(chosen)) <= h100
    assert all(kernel_shared_bytes(deep(lay)) > h100 for lay in CUDA_LAYOUTS[: CUDA_LAYOUTS.index(chosen)])
    with pytest.raises(ConfigError, match="needs .* B of shared memory per block, the device allows 1000 B"):
        choose_layout(deep, 1000, 90)
    # the default architecture (3 x 128, the scene's latent) fits the first two layouts on an H100 in fp32 (Warp's
    # GEMM; the MathDx precisions: test_the_default_architecture_takes_the_first_layout_at_every_precision on CUDA):
    # one more 128 x 32 activation tile (235 kB) once left fp32 16 samples per block, 358 ms against 196 ms an MPPI
    # iteration at E = K = 1024, H = 40 (docs/benchmarks.md)
    default = WarpStateNet(ContextDynamics(ModelConfig(history=24), QUAD, 0.02), "cpu")
    for lay in CUDA_LAYOUTS[:2]:
        assert kernel_shared_bytes(default._kernel(lay, None), mathdx=False) <= h100, lay
    # the MPPI cost is scalar code: the kernel with a robot's cost reserves the same shared memory
    from wpcanode.robot import get_robot

    net = WarpStateNet(random_model("node", "euler", "tanh", (128,) * 3, False), "cpu")
    cost = get_robot("quadrotor").stage_cost(QUAD).func
    assert kernel_shared_bytes(net._kernel(TileLayout(32, 128, True), cost)) == kernel_shared_bytes(
        net._kernel(TileLayout(32, 128, True), None)
    )


@pytest.mark.parametrize("precision", ["fp32", "tf32", "fp16", "bf16"])
def test_the_default_architecture_takes_the_first_layout_at_every_precision(precision, device):
    """On a GPU the default architecture (3 x 128) takes CUDA_LAYOUTS[0] (32 samples / 128 threads, weights preloaded)
    at every precision, measured against the device's own shared-memory limit (its MathDx GEMMs included), and the
    wide per-layer BATCH_LAYOUT fits beside it."""
    if device == "cpu":
        pytest.skip("the CUDA layouts are chosen on a CUDA device (the CPU runs one lane per block)")
    from wpcanode.planning.warp_dynamics import BATCH_LAYOUT, CUDA_LAYOUTS

    net = WarpStateNet(ContextDynamics(ModelConfig(history=24), QUAD, 0.02), device, precision=precision)
    assert net.layout == CUDA_LAYOUTS[0] and net.rollout_layout(4096) == CUDA_LAYOUTS[0]
    assert net.rollout_layout(1024 * 1024) == BATCH_LAYOUT


def test_refresh_follows_fine_tuned_weights(device):
    """After the torch weights change (online fine-tuning), refresh() makes the kernels use them."""
    model = random_model("node", "euler", "tanh", (32, 32), False)
    net = WarpStateNet(model, device)
    x, u, z = inputs(9)
    args = [wp.array(a.numpy(), dtype=float, device=device) for a in (x, u, z)]
    before = net.step(*args).numpy().copy()
    with torch.no_grad():
        for p in model.state_net.parameters():
            p.add_(0.05 * torch.randn_like(p))
    ref = model.step(x, u, z).detach().numpy()
    assert np.abs(ref - before).max() > 1e-3
    net.refresh()
    np.testing.assert_allclose(net.step(*args).numpy(), ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())


@pytest.mark.parametrize(
    "history, channels, kernels, stride, position",
    [
        (50, 64, (8, 5, 5), 2, True),
        (24, 8, (8, 5, 5), 2, True),
        (12, 16, (4, 3, 3), 1, True),
        (24, 8, (8, 5, 5), 2, False),
    ],
)
def test_warp_adaptive_module_matches_torch(history, channels, kernels, stride, position, device):
    from wpcanode.planning.warp_dynamics import WarpAdaptiveModule

    torch.manual_seed(2)
    model = ContextDynamics(
        ModelConfig(
            latent_dim=6,
            history=history,
            adaptive_channels=channels,
            adaptive_hidden=(32, 32),
            adaptive_kernels=kernels,
            adaptive_stride=stride,
            adaptive_position=position,
        ),
        QUAD,
        0.02,
    )
    with torch.no_grad():
        for name in ("x", "u"):
            getattr(model, f"{name}_mean").normal_(0, 0.3)
            getattr(model, f"{name}_std").uniform_(0.5, 2.0)
    e = 5
    hist = torch.randn(e, history, 14, generator=torch.Generator().manual_seed(4))
    x = torch.randn(e, 10)
    ref = model.adapt(hist, x).detach().numpy()
    out = WarpAdaptiveModule(model, e, device).adapt(wp.array(hist.numpy(), dtype=float, device=device), None).numpy()
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())


@pytest.mark.parametrize("context", ["cadm", "meta"])
def test_warp_transition_encoder_matches_torch(context, device):
    """The baselines' transition encoder in Warp against the torch model, and the torch model's input
    rows against the definition: (x_{i+1} - x_i, u_i), x_M the current state, normalised."""
    from wpcanode.planning.warp_dynamics import WarpTransitionEncoder

    torch.manual_seed(3)
    model = ContextDynamics(
        ModelConfig(kind="mlp", latent_dim=5, history=7, context=context, context_hidden=(24, 16)), QUAD, 0.02
    )
    with torch.no_grad():
        for name in ("delta", "u"):
            getattr(model, f"{name}_mean").normal_(0, 0.3)
            getattr(model, f"{name}_std").uniform_(0.5, 2.0)
    e = 6
    g = torch.Generator().manual_seed(5)
    hist, x = torch.randn(e, 7, 14, generator=g), torch.randn(e, 10, generator=g)
    xs = torch.cat([hist[:, :, :10], x[:, None]], dim=1)
    rows = torch.cat(
        [(xs[:, 1:] - xs[:, :-1] - model.delta_mean) / model.delta_std, (hist[:, :, 10:] - model.u_mean) / model.u_std],
        dim=-1,
    )
    ref = model.adaptive(rows.flatten(1))[:, :5].detach()  # meta: the posterior mean, the first nz outputs
    np.testing.assert_allclose(model.adapt(hist, x).detach().numpy(), ref.numpy(), rtol=1e-6, atol=1e-6)
    warp_hist = wp.array(hist.numpy(), dtype=float, device=device)
    out = WarpTransitionEncoder(model, e, device).adapt(warp_hist, wp.array(x.numpy(), dtype=float, device=device))
    np.testing.assert_allclose(out.numpy(), ref.numpy(), rtol=1e-5, atol=1e-5 * ref.abs().max().item())


@pytest.mark.parametrize("activation", ["tanh", "silu", "elu", "relu"])
def test_warp_encoder_matches_torch(activation, device):
    from wpcanode.planning.warp_dynamics import WarpEncoder

    torch.manual_seed(3)
    model = ContextDynamics(
        ModelConfig(latent_dim=5, encoder_hidden=(16, 8), activation=activation, history=24), QUAD, 0.02
    )
    with torch.no_grad():
        model.e_mean.normal_(0, 0.3)
        model.e_std.uniform_(0.5, 2.0)
    e = torch.randn(9, 3, generator=torch.Generator().manual_seed(6))
    ref = model.encode(e).detach().numpy()
    out = WarpEncoder(model, 9, device).encode(wp.array(e.numpy(), dtype=float, device=device)).numpy()
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-6)


def test_history_too_short_for_the_convolutions_is_one_line():
    with pytest.raises(
        ValueError, match=r"history = 23: expected at least 24 steps for the adaptive module's three convolutions"
    ):
        ModelConfig(history=23)
    with pytest.raises(
        ValueError, match=r"history = 10: expected at least 11 steps .* \(kernels \[3, 3, 3\], stride 2\)"
    ):
        ModelConfig(
            history=10, adaptive_kernels=(3, 3, 3), adaptive_stride=2
        )  # (11 - 3) // 2 + 1 - 2 - 2 = 1 step left
    ModelConfig(history=11, adaptive_kernels=(3, 3, 3), adaptive_stride=2)


def test_a_net_too_big_for_the_cpu_tile_arena_runs_per_layer():
    """CaDM's 4 x 200 State Net does not fit Warp's 256 KiB CPU tile arena preloaded (an abort, not an
    error, if launched so): the CPU layout loads it layer by layer and matches torch."""
    from wpcanode.kernels.node import TileLayout

    model = random_model("mlp", "euler", "silu", (200, 200, 200, 200), False)
    net = WarpStateNet(model, "cpu")
    assert net.layout == TileLayout(1, 1, False)
    x, u, z = inputs(3)
    ref = model.step(x, u, z).detach().numpy()
    out = net.step(*(wp.array(a.numpy(), dtype=float, device="cpu") for a in (x, u, z))).numpy()
    np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())


class RoundedStateNet(torch.nn.Module):
    """The State Net with the fused kernel's reduced-precision math in plain torch: the weights and
    every layer's input rounded to ``dtype`` (fp16/bf16, to nearest even; "tf32": the operands truncated to
    TF32's 10-bit mantissa, as the tensor cores read fp32 operands: on an H200 the kernel equals this
    reference bit for bit on one row, where rounding to nearest differs by 5x its own effect), products, sums,
    bias and activation in fp32."""

    def __init__(self, seq: torch.nn.Sequential, precision: str):
        super().__init__()
        self.seq, self.precision = seq, precision

    def round(self, t: torch.Tensor) -> torch.Tensor:
        if self.precision == "tf32":  # the 13 dropped mantissa bits cleared
            return (t.contiguous().view(torch.int32) & ~0x1FFF).view(torch.float32)
        return t.to(torch.float16 if self.precision == "fp16" else torch.bfloat16).float()

    def forward(self, a: torch.Tensor) -> torch.Tensor:
        for m in self.seq:
            a = self.round(a) @ self.round(m.weight).T + m.bias if isinstance(m, torch.nn.Linear) else m(a)
        return a


def rounded_model(model, precision):
    out = copy.deepcopy(model)
    out.state_net = RoundedStateNet(out.state_net, precision)
    return out


@pytest.mark.parametrize("precision", ["tf32", "fp16", "bf16"])
def test_reduced_precision_state_net_matches_its_rounded_torch_math(precision, device):
    """The fp16/bf16 kernels (and tf32 on CUDA; on the CPU device tf32 computes in fp32) against the
    same rounding in plain torch: agreement far inside the rounding's own effect on the step (on the
    CPU 99.5 % of the outputs are bit-equal), which is the error the accuracy check (bench mppi's
    accuracy rows) then measures in the loop."""
    model = random_model("node", "euler", "tanh", (128, 128, 128), False)
    net = WarpStateNet(model, device, precision=precision)
    exact = precision == "tf32" and device == "cpu"
    ref_model = model if exact else rounded_model(model, precision)
    for n in (1, 300) if device == "cpu" else (1, 1000, 100_000):
        x, u, z = inputs(n)
        with torch.no_grad():
            fp32 = model.step(x, u, z).numpy()
            ref = ref_model.step(x, u, z).numpy()
        out = net.step(*(wp.array(a.numpy(), dtype=float, device=device) for a in (x, u, z))).numpy()
        delta = np.abs(fp32 - x.numpy()).max()  # the step's own size
        if exact:
            np.testing.assert_allclose(out, fp32, rtol=1e-5, atol=1e-5 * np.abs(fp32).max())
            continue
        rms = lambda a: np.sqrt(np.mean(np.square(a)))  # noqa: E731
        rounding = rms(ref - fp32)
        assert rounding > 1e-6 * delta  # the rounding is real: the reference is not fp32
        # the same math up to the summation order: a rare layer input rounds the other way (<1 % of outputs); with
        # CUDA's fast math (half precisions on CUDA) the hardware tanh's error, below a half-precision ulp, moves some
        # more layer inputs to the neighbouring value: still well inside the rounding's own effect
        bound = 0.5 if net.fast_math else 0.1
        assert rms(out - ref) <= bound * rounding, (rms(out - ref), rounding)
        assert np.abs(out - ref).max() <= np.abs(ref - fp32).max()
        np.testing.assert_allclose(np.linalg.norm(out[:, 6:], axis=1), 1.0, atol=1e-6)


def test_half_precision_halves_the_weights_shared_memory():
    """fp16 weights preloaded take half the bytes of fp32 ones: more samples fit one block."""
    from wpcanode.kernels.node import TileLayout

    from wpcanode.planning.warp_dynamics import kernel_shared_bytes

    model = random_model("node", "euler", "tanh", (128,) * 3, False)
    lay = TileLayout(32, 128, True)
    full = kernel_shared_bytes(WarpStateNet(model, "cpu")._kernel(lay, None), mathdx=False)
    half = kernel_shared_bytes(WarpStateNet(model, "cpu", precision="fp16")._kernel(lay, None), mathdx=False)
    weights = 4 * (128 * 17 + 128 * 128 + 10 * 128)  # fp32 bytes of the three preloaded weight tiles
    assert full - half >= 0.4 * weights, (full, half)


def test_unknown_precision_is_a_config_error():
    with pytest.raises(ConfigError, match="mppi.precision = 'int8': expected auto or one of fp32, tf32, fp16, bf16"):
        WarpStateNet(random_model("node", "euler", "tanh", (16,), False), "cpu", precision="int8")


def test_large_batches_take_the_batch_layout():
    """batch_rollout: the default layout up to BATCH_WAVES waves of its blocks over the SMs, the batch layout beyond
    (E = 1, K = 4096 on an H100's 132 SMs: one wave, the default; E = K = 1024: 248 waves, the batch layout); on the
    CPU device (one lane per block) a planner always keeps its own layout."""
    from wpcanode.planning.warp_dynamics import BATCH_WAVES, CUDA_LAYOUTS, batch_rollout

    first = CUDA_LAYOUTS[0]
    assert not batch_rollout(4096, first, 132) and batch_rollout(1024 * 1024, first, 132)
    edge = BATCH_WAVES * 132 * first.rows
    assert not batch_rollout(edge, first, 132) and batch_rollout(edge + 1, first, 132)
    net = WarpStateNet(random_model("node", "euler", "tanh", (16,), False), "cpu")
    assert net.rollout_layout(1024 * 1024) == net.layout
