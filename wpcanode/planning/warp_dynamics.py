"""The same trained weights inside Warp kernels, from device arrays on any Warp device:
``WarpStateNet`` evaluates a ContextDynamics' State Net fused with its integrator (kernels/node.py),
``WarpAdaptiveModule`` its adaptive module h and ``WarpTransitionEncoder`` the end-to-end baselines'
transition encoder (kernels/adaptive.py)."""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from ..core.config import ConfigError
from ..kernels import adaptive as adaptive_kernels
from ..kernels import costs as cost_kernels
from ..kernels import node as node_kernels
from ..learning.models import ContextDynamics

__all__ = [
    "CUDA_LAYOUTS",
    "WarpAdaptiveModule",
    "WarpEncoder",
    "WarpStateNet",
    "WarpTransitionEncoder",
    "choose_layout",
    "kernel_shared_bytes",
    "resolve_precision",
]


# Tile layouts tried on CUDA, fastest first (H100 measurements: docs/benchmarks.md); the first whose
# shared memory fits the device is used.
CUDA_LAYOUTS = (
    node_kernels.TileLayout(32, 128, True),
    node_kernels.TileLayout(16, 128, True),
    node_kernels.TileLayout(64, 256, False),
    node_kernels.TileLayout(32, 128, False),
    node_kernels.TileLayout(16, 128, False),
    node_kernels.TileLayout(8, 64, False),
    node_kernels.TileLayout(4, 32, False),
)

# The layout for large batches (H100, docs/benchmarks.md): at E = K = 1024 (32 768 blocks of 32 samples) 64 samples /
# 256 threads with the weights loaded per layer is 9-27 % faster than the first of CUDA_LAYOUTS at every precision
# timed; at E = 1, K = 4096 (one wave of blocks) it is 1.4-1.6x slower. Used where the default layout's blocks would
# fill more than BATCH_WAVES waves of the device's SMs (the switch point between the measured 1 and 248 waves is not
# measured).
BATCH_LAYOUT = node_kernels.TileLayout(64, 256, False)
BATCH_WAVES = 8


def batch_rollout(samples: int, layout, sms: int) -> bool:
    """Whether a rollout over ``samples`` takes BATCH_LAYOUT: ``layout``'s blocks would fill more than BATCH_WAVES
    waves of ``sms`` multiprocessors."""
    return samples > BATCH_WAVES * sms * layout.rows


CPU_LAYOUTS = (
    node_kernels.CPU_LAYOUT,
    node_kernels.TileLayout(1, 1, False),
)  # one lane per block; preloaded weights, or per layer
CPU_TILE_ARENA = int(256 * 1024 * 0.97)


def kernel_shared_bytes(kernel, arch: int = 90, mathdx: bool = True) -> int:
    """The static shared memory per block that Warp reserves for ``kernel`` when it compiles it for
    CUDA compute capability ``arch`` (its code generator's own count of the tile variables; no GPU
    or compiler needed). Matched Warp 1.19's launch requests on an H100 to the byte. ``mathdx=False``
    counts the kernel with Warp's own GEMM (the CPU device's: no cuBLASDx build)."""
    from warp._src.context import ModuleBuilder

    options = dict(kernel.module.options)
    options["output_arch"] = arch
    options["enable_mathdx_gemm"] = options.get("enable_mathdx_gemm", True) and mathdx
    ModuleBuilder(kernel.module, options, target="cuda")
    return kernel.adj.get_total_required_shared()


def shared_memory_limit(device) -> tuple[int, int]:
    """(opt-in shared memory per block in bytes, with a 3 % margin; compute capability as an int)."""
    d = wp.get_device(device)
    props = torch.cuda.get_device_properties(d.ordinal)
    limit = getattr(props, "shared_memory_per_block_optin", 0) or 48 * 1024
    return int(limit * 0.97), props.major * 10 + props.minor


def choose_layout(build, limit: int, arch: int, layouts=CUDA_LAYOUTS, mathdx: bool = True) -> node_kernels.TileLayout:
    """The first of ``layouts`` whose kernel (``build(layout)``) fits ``limit`` bytes of shared memory
    per block on compute capability ``arch``; ConfigError naming the last one tried if none does."""
    for layout in layouts:
        need = kernel_shared_bytes(build(layout), arch, mathdx)
        if need <= limit:
            return layout
    raise ConfigError(
        f"the tile layout {layout} needs {need} B of shared memory per block, the device allows {limit} B: "
        "expected a smaller layout (fewer rows, no preload), or mppi.rollouts=torch"
    )


# The precision "auto" picks on CUDA: the fastest that passes the accuracy check on an H100 (median
# sample-cost error below 1e-3 relative, the action within 1e-2 sigma of fp32: `wpcanode bench mppi
# --precisions all`, docs/benchmarks.md): fp16, 1.54x fp32 at E = 1, K = 4096, H = 40 and 2.2x at
# E = K = 1024 (bf16 as fast, 8x the cost error; tf32 1.1x); fp32 on the CPU device.
CUDA_PRECISION = "fp16"


def resolve_precision(precision: str, device) -> str:
    """The rollout kernels' matmul precision for ``precision`` (kernels/node.py PRECISIONS or "auto")."""
    if precision == "auto":
        return CUDA_PRECISION if wp.get_device(device).is_cuda else "fp32"
    if precision not in node_kernels.PRECISIONS:
        raise ConfigError(
            f"mppi.precision = {precision!r}: expected auto or one of {', '.join(node_kernels.PRECISIONS)}"
        )
    return precision


class WarpStateNet:
    """x_{k+1} = step(x_k, u_k, z_k) of ``model`` for batches of any size (N, .) float32 wp.arrays,
    and the fused MPPI rollout with a robot's stage cost (``rollout_costs``) over the same packed weights.

    layout: the kernels' tile layout (kernels/node.py TileLayout); on the CPU device one lane per
    block with preloaded weights. On CUDA the default is the first of CUDA_LAYOUTS whose shared memory
    fits the device; a given layout that does not fit raises ConfigError. precision: the matmuls'
    (kernels/node.py PRECISIONS, default fp32; "auto": resolve_precision, as the planner's mppi.precision
    = auto)."""

    def __init__(
        self,
        model: ContextDynamics,
        device=None,
        layout: node_kernels.TileLayout | None = None,
        precision: str = "fp32",
    ):
        self.device = wp.get_device(device)
        self.precision = resolve_precision(precision, self.device)
        # CUDA's fast math with half-precision operands (hardware tanh, exp, division): the rollout 18 % faster on an
        # H100 at E = 1, K = 4096, H = 40, the sample costs as close to fp32 as without it (docs/benchmarks.md)
        self.fast_math = self.device.is_cuda and self.precision in node_kernels.HALF_TYPES
        cfg = model.config
        linears = [m for m in model.state_net if isinstance(m, torch.nn.Linear)]
        self.dims = (linears[0].in_features, *[m.out_features for m in linears])
        self.model = model
        self.nx, self.nu, self.nz = model.nx, model.nu, model.nz
        self._kernels: dict[
            tuple, object
        ] = {}  # (layout, cost func) -> kernel: the one built to measure a layout is reused
        self._batch_limit, self._batch_layout, self.sms = None, None, 1  # CUDA with the default layout: rollout_layout
        if self.device.is_cpu:  # Warp's CPU tiles live in a 256 KiB arena: weights preloaded where they fit
            self.layout = choose_layout(lambda lay: self._kernel(lay, None), CPU_TILE_ARENA, 90, CPU_LAYOUTS, False)
        else:  # the cost is scalar code: it adds no shared memory, so the bare step measures the layout
            limit, arch = shared_memory_limit(self.device)
            self.layout = choose_layout(
                lambda lay: self._kernel(lay, None),
                limit,
                arch,
                CUDA_LAYOUTS if layout is None else (node_kernels.TileLayout(*layout),),
            )
            if layout is None:  # the default: the wider layout for large batches, where it fits (rollout_layout)
                self._batch_limit = limit, arch
                self.sms = torch.cuda.get_device_properties(self.device.ordinal).multi_processor_count
        w, b = self._packed(model)
        nx, nu = self.nx, self.nu
        norm = np.zeros((6, max(nx, nu)), np.float32)
        for r, name in enumerate(("x_mean", "x_std", "u_mean", "u_std", "out_mean", "out_std")):
            v = getattr(model, name).detach().cpu().numpy()
            norm[r, : len(v)] = v
        c, bs = node_kernels.RK_STAGES[cfg.integrator] if cfg.kind == "node" else ((0.0,), (1.0,))
        dev = self.device
        self.weights = wp.empty(w.shape, dtype=node_kernels.HALF_TYPES.get(self.precision, float), device=dev)
        self._assign_weights(w)
        self.biases = wp.array(b, dtype=float, device=dev)
        self.state_index = wp.array(
            np.flatnonzero(model.state_input_mask.cpu().numpy()).astype(np.int32), dtype=int, device=dev
        )
        self.norm = wp.array(norm, dtype=float, device=dev)
        self.rk = wp.array(np.array([c, bs], np.float32), dtype=float, device=dev)
        self.dt = model.dt if cfg.kind == "node" else 1.0  # the mlp ablation's network is the step itself
        self._step_kernel = self._kernel(self.layout, None)
        big = np.full(nu, 3.0e38, np.float32)
        self._no_bounds = (wp.array(-big, dtype=float, device=dev), wp.array(big, dtype=float, device=dev))
        self._no_cost = (
            wp.zeros(nu, dtype=float, device=dev),
            wp.zeros(cost_kernels.COST_STATE, dtype=float, device=dev),
            wp.zeros((0, 4), dtype=float, device=dev),
            wp.zeros((1, 1, 1), dtype=float, device=dev),
            wp.zeros(1, dtype=float, device=dev),
        )
        # the noise arguments of a bare step (read, not drawn: the zero noise of _zero_noise)
        self._no_noise = (self._no_cost[0], 0.0, 0, 0, wp.zeros(1, dtype=wp.int32, device=dev), 0)
        self._zero_noise: dict[int, wp.array] = {}
        self._zero_rows: dict[tuple[int, int], wp.array] = {}
        self._final_state: dict[int, wp.array] = {}

    def _packed(self, model: ContextDynamics) -> tuple[np.ndarray, np.ndarray]:
        """The State Net's layers stacked by rows: weights (sum of widths, max input width), biases."""
        w = np.zeros((sum(self.dims[1:]), max(self.dims[:-1])), np.float32)
        b = np.zeros((sum(self.dims[1:]), 1), np.float32)
        row = 0
        for m in (m for m in model.state_net if isinstance(m, torch.nn.Linear)):
            w[row : row + m.out_features, : m.in_features] = m.weight.detach().cpu().numpy()
            b[row : row + m.out_features, 0] = m.bias.detach().cpu().numpy()
            row += m.out_features
        return w, b

    def refresh(self) -> None:
        """Copy the torch model's current State Net weights into the device arrays (after online
        fine-tuning steps); the kernels and a captured graph read them from there."""
        w, b = self._packed(self.model)
        self._assign_weights(w)
        self.biases.assign(b)

    def _assign_weights(self, w: np.ndarray) -> None:
        """The packed fp32 weights into the device array, rounded to its dtype (torch rounds to nearest even)."""
        if self.precision in node_kernels.HALF_TYPES:
            half = torch.float16 if self.precision == "fp16" else torch.bfloat16
            wp.to_torch(self.weights).copy_(torch.from_numpy(w).to(half))
        else:
            self.weights.assign(w)

    def _kernel(self, layout: node_kernels.TileLayout, state_cost):
        """The rollout kernel of this net for a tile layout, with a robot's state cost (a wp.func) or none."""
        key = (tuple(layout), state_cost)  # (this net's precision is fixed)
        if key not in self._kernels:
            cfg = self.model.config
            self._kernels[key] = node_kernels.node_rollout_kernel(
                self.dims,
                cfg.activation,
                self.nx,
                self.nu,
                self.nz,
                cfg.kind,
                cfg.integrator,
                self.model.layout.unit_blocks(),
                layout,
                state_cost,
                self.precision,
                cfg.time_conditioned,
                fast_math=self.fast_math,
            )
        return self._kernels[key]

    def model_inputs(self, stride: float = 1.0) -> list:
        """The kernels' model arguments for steps of ``stride`` control steps (ContextDynamics.step)."""
        self.model.check_stride(stride)
        tau = float(np.log2(stride)) if self.model.config.time_conditioned else 0.0
        return [self.weights, self.biases, self.state_index, self.norm, self.rk, self.dt * stride, tau]

    def launch(
        self, kernel, n: int, planner_inputs: list, data_inputs: list, outputs: list, layout=None, stride: float = 1.0
    ) -> None:
        """``kernel`` (built for ``layout``, default self.layout) over n samples, model steps of ``stride`` control
        steps."""
        rows, threads, _ = layout or self.layout
        wp.launch_tiled(
            kernel,
            dim=[(n + rows - 1) // rows],
            block_dim=threads,
            device=self.device,
            inputs=self.model_inputs(stride) + planner_inputs + data_inputs,
            outputs=outputs,
        )

    def _zeros(self, n: int, width: int) -> wp.array:
        """A zero (n, width) array kept for n (allocated once, outside any capture that replays it)."""
        if (n, width) not in self._zero_rows:
            self._zero_rows[n, width] = wp.zeros((n, width), dtype=float, device=self.device)
        return self._zero_rows[n, width]

    draws_noise = True  # rollout_costs can draw MPPI's noise as it rolls out (MPPI.command)

    def rollout_costs(self, planner, x: wp.array, z: wp.array, reference: wp.array, draw: bool = False) -> None:
        """MPPI's sample costs (planner.cost, (E, K)) from x (E, nx) with z (E, nz) at the horizon's first
        step, changing by planner.z_rate (E, nz) per step for planner.z_steps steps (MPPI.command); the noise
        planner.noise, or with ``draw`` drawn here into it (the stream of MPPI.sample; the caller advances the
        counter)."""
        e, k = planner.cost.shape
        n = e * k
        if n not in self._final_state:
            self._final_state[n] = wp.zeros((n, self.nx), dtype=float, device=self.device)
        rate = planner.z_rate if planner.z_rate is not None else self._zeros(e, self.nz)
        layout = self.rollout_layout(n)
        self.launch(
            self._kernel(layout, planner.stage_cost.func),
            n,
            [*planner.planner_inputs(), n, *planner.noise_inputs(), int(draw)],
            [x, z, rate, planner.z_steps, planner.nominal, planner.last_action, reference, planner.noise],
            [self._final_state[n], planner.cost.reshape((n,))],
            layout,
            planner.stride,
        )

    def rollout_layout(self, samples: int):
        """The tile layout of a rollout over ``samples`` samples: BATCH_LAYOUT where batch_rollout says so, the layout
        is the default's (none given) and it fits the device (measured on first use: its MathDx GEMMs are built only
        where a batch needs them), else ``self.layout``."""
        if self._batch_limit is None or not batch_rollout(samples, self.layout, self.sms):
            return self.layout
        if self._batch_layout is None:
            limit, arch = self._batch_limit
            try:
                self._batch_layout = choose_layout(lambda lay: self._kernel(lay, None), limit, arch, (BATCH_LAYOUT,))
            except ConfigError:
                self._batch_layout = self.layout
        return self._batch_layout

    def step(self, x: wp.array, u: wp.array, z: wp.array, out: wp.array | None = None, stride: float = 1.0) -> wp.array:
        """x (N, nx), u (N, nu), z (N, nz) -> x after ``stride`` control steps with u held (N, nx) (written into
        ``out`` if given; ContextDynamics.step)."""
        n = x.shape[0]
        out = out if out is not None else wp.empty((n, self.nx), dtype=float, device=self.device)
        if n not in self._zero_noise:
            self._zero_noise[n] = wp.zeros((n, 1, 1, self.nu), dtype=float, device=self.device)
        u_ref, weights, obstacles, reference, cost = self._no_cost
        self.launch(
            self._step_kernel,
            n,
            [*self._no_bounds, u_ref, weights, obstacles, 0.0, 1, n, *self._no_noise],
            [x, z, self._zeros(n, self.nz), 0, u.reshape((n, 1, self.nu)), u, reference, self._zero_noise[n]],
            [out, cost],
            stride=stride,
        )
        return out


class WarpMLP:
    """A torch nn.Sequential of Linear layers and activations, as dense kernels over (E, .) rows,
    with its buffers preallocated for E rows."""

    def __init__(self, seq: torch.nn.Sequential, activation: str, num_rows: int, device):
        self.device = device
        linears = [m for m in seq if isinstance(m, torch.nn.Linear)]
        self.layers = []
        for j, m in enumerate(linears):
            act = (
                adaptive_kernels.ACTIVATION_IDS[activation] if j < len(linears) - 1 else int(adaptive_kernels.ACT_NONE)
            )
            self.layers.append(
                (
                    wp.array(m.weight.detach().cpu().numpy(), dtype=float, device=device),
                    wp.array(m.bias.detach().cpu().numpy(), dtype=float, device=device),
                    act,
                    wp.zeros((num_rows, m.out_features), dtype=float, device=device),
                )
            )

    def __call__(self, h: wp.array) -> wp.array:
        for weight, bias, act, out in self.layers:
            wp.launch(
                adaptive_kernels.dense, dim=out.shape, inputs=[weight, bias, act, h], outputs=[out], device=self.device
            )
            h = out
        return h


class WarpEncoder:
    """z = g(e) of ``model`` for E environments: privileged e (E, ne) -> z (E, nz) (an internal buffer)."""

    def __init__(self, model: ContextDynamics, num_envs: int, device=None):
        self.device = dev = wp.get_device(device)
        self.mean = wp.array(model.e_mean.detach().cpu().numpy(), dtype=float, device=dev)
        self.std = wp.array(model.e_std.detach().cpu().numpy(), dtype=float, device=dev)
        self.inp = wp.zeros((num_envs, model.ne), dtype=float, device=dev)
        self.mlp = WarpMLP(model.encoder, model.config.activation, num_envs, dev)

    def encode(self, e: wp.array) -> wp.array:
        wp.launch(
            adaptive_kernels.normalise_rows,
            dim=e.shape,
            inputs=[self.mean, self.std, e],
            outputs=[self.inp],
            device=self.device,
        )
        return self.mlp(self.inp)


class WarpAdaptiveModule:
    """z~ = h(history) of ``model`` in Warp kernels for E environments: history (E, M, nx + nu)
    oldest first -> z (E, nz). Buffers are sized for ``num_envs``."""

    def __init__(self, model: ContextDynamics, num_envs: int, device=None):
        self.device = dev = wp.get_device(device)
        self.num_envs = num_envs
        a = model.adaptive
        mean = torch.cat([model.x_mean, model.u_mean]).detach().cpu().numpy()
        std = torch.cat([model.x_std, model.u_std]).detach().cpu().numpy()
        self.mean = wp.array(mean, dtype=float, device=dev)
        self.std = wp.array(std, dtype=float, device=dev)
        channels, length = len(mean), model.config.history
        self.inp = wp.zeros((num_envs, channels, length), dtype=float, device=dev)
        self.convs = []
        # the channels h does not see (model.adaptive_position): their first-layer weights zeroed,
        # the same function as the torch model's zeroed inputs
        seen = model.adaptive_input_mask.detach().cpu()[None, :, None]
        for m in a.conv:
            if isinstance(m, torch.nn.Conv1d):
                length = (length - m.kernel_size[0]) // m.stride[0] + 1
                out = wp.zeros((num_envs, m.out_channels, length), dtype=float, device=dev)
                weight = m.weight.detach().cpu() * (seen if not self.convs else 1.0)
                self.convs.append(
                    (
                        wp.array(weight.numpy(), dtype=float, device=dev),
                        wp.array(m.bias.detach().cpu().numpy(), dtype=float, device=dev),
                        m.stride[0],
                        out,
                    )
                )
        self.head = WarpMLP(a.head, "relu", num_envs, dev)

    def adapt(self, history: wp.array, x: wp.array) -> wp.array:
        """history (E, M, nx + nu) -> z~ (E, nz), a view of an internal buffer (no allocation); the
        current state ``x`` is not an input of the paper's module."""
        e = self.num_envs
        wp.launch(
            adaptive_kernels.normalise_history,
            dim=history.shape,
            inputs=[self.mean, self.std, history],
            outputs=[self.inp],
            device=self.device,
        )
        h = self.inp
        for weight, bias, stride, out in self.convs:
            wp.launch(
                adaptive_kernels.conv1d_relu,
                dim=out.shape,
                inputs=[weight, bias, stride, h],
                outputs=[out],
                device=self.device,
            )
            h = out
        return self.head(h.reshape((e, h.shape[1] * h.shape[2])))  # torch's flatten(1) of (E, C, L)


class WarpTransitionEncoder:
    """z = the transition encoder of an end-to-end ``model`` (CaDM, or the meta model's posterior
    mean) in Warp kernels for E environments: history (E, M, nx + nu) and the current x (E, nx)
    -> z (E, nz). Buffers are sized for ``num_envs``."""

    def __init__(self, model: ContextDynamics, num_envs: int, device=None):
        self.device = dev = wp.get_device(device)
        self.norm = [
            wp.array(getattr(model, name).detach().cpu().numpy(), dtype=float, device=dev)
            for name in ("delta_mean", "delta_std", "u_mean", "u_std")
        ]
        self.inp = wp.zeros((num_envs, model.config.history * (model.nx + model.nu)), dtype=float, device=dev)
        layers = list(model.adaptive)
        last = layers[-1]
        if last.out_features != model.nz:  # the meta model: the posterior's mean, the first nz outputs
            mean = torch.nn.Linear(last.in_features, model.nz)
            mean.weight.data, mean.bias.data = last.weight.data[: model.nz], last.bias.data[: model.nz]
            layers[-1] = mean
        self.mlp = WarpMLP(torch.nn.Sequential(*layers), "relu", num_envs, dev)

    def adapt(self, history: wp.array, x: wp.array) -> wp.array:
        wp.launch(
            adaptive_kernels.transition_rows,
            dim=history.shape,
            inputs=[*self.norm, history, x],
            outputs=[self.inp],
            device=self.device,
        )
        return self.mlp(self.inp)


class LatentLead:
    """A history latent carried ``ahead`` (L) steps on along its trend over the last ``window`` (S)
    steps, against the lag of an estimate from a window of past transitions (docs/mppi.md, "What the
    lag costs"): z = z~_k + (L / S)(z~_k - z~_{k-S}) once z~_{k-S} came from a full history of
    ``history`` (M) transitions, z~_k before. The last S + 1 estimates and the counts live on the
    device (capturable); ``pushed`` after every transition the history takes in."""

    def __init__(self, ahead: int, window: int, history: int, num_envs: int, nz: int, device=None):
        if ahead < 0 or window < 1:
            raise ConfigError(f"latent lead {ahead} over {window} steps: expected L >= 0 and S >= 1 control steps")
        self.device = dev = wp.get_device(device)
        self.ahead, self.window, self.history = ahead, window, history
        self.ring = wp.zeros((num_envs, window + 1, nz), dtype=float, device=dev)
        self.counts = wp.zeros(2, dtype=wp.int32, device=dev)
        self.out = wp.zeros((num_envs, nz), dtype=float, device=dev)
        self.rate = wp.zeros((num_envs, nz), dtype=float, device=dev)  # the trend per step (mppi.latent_lead_horizon)

    def reset(self) -> None:
        self.counts.zero_()

    def lead(self, z: wp.array) -> wp.array:
        """z~_k (E, nz) -> the led latent, a view of an internal buffer; records z~_k and its trend (``rate``)."""
        wp.launch(
            adaptive_kernels.lead_latent,
            dim=z.shape,
            inputs=[float(self.ahead), self.history, z, self.counts],
            outputs=[self.ring, self.out, self.rate],
            device=self.device,
        )
        return self.out

    def pushed(self, call: bool) -> None:
        """The history took in one transition: of the planner's own step (``call``) or a witnessed one."""
        wp.launch(
            adaptive_kernels.count_transition, dim=1, inputs=[int(call)], outputs=[self.counts], device=self.device
        )
