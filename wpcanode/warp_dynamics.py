"""The same trained weights inside Warp kernels: ``WarpStateNet`` evaluates a ContextDynamics'
State Net fused with its integrator (kernels/node.py) on any Warp device, from device arrays."""

from __future__ import annotations

import numpy as np
import torch
import warp as wp

from .kernels import node as nk
from .models import ContextDynamics


class WarpStateNet:
    """x_{k+1} = step(x_k, u_k, z_k) of ``model`` for batches of any size (N, .) float32 wp.arrays.

    rows: samples per block sharing a tile (forced to 1 on the CPU device, where Warp runs one
    thread per block); default 32 on CUDA."""

    def __init__(self, model: ContextDynamics, device=None, rows: int | None = None):
        self.device = wp.get_device(device)
        self.rows = 1 if self.device.is_cpu else int(rows or 32)
        cfg, lay = model.config, model.layout
        linears = [m for m in model.state_net if isinstance(m, torch.nn.Linear)]
        dims = (linears[0].in_features, *[m.out_features for m in linears])
        width = max(dims[:-1])
        w = np.zeros((sum(dims[1:]), width), np.float32)
        b = np.zeros((sum(dims[1:]), 1), np.float32)
        row = 0
        for m in linears:
            w[row : row + m.out_features, : m.in_features] = m.weight.detach().cpu().numpy()
            b[row : row + m.out_features, 0] = m.bias.detach().cpu().numpy()
            row += m.out_features
        nx, nu = model.nx, model.nu
        norm = np.zeros((6, max(nx, nu)), np.float32)
        for r, name in enumerate(("x_mean", "x_std", "u_mean", "u_std", "out_mean", "out_std")):
            v = getattr(model, name).detach().cpu().numpy()
            norm[r, : len(v)] = v
        c, bs = nk.RK_STAGES[cfg.integrator] if cfg.kind == "node" else ((0.0,), (1.0,))
        dev = self.device
        self.weights = wp.array(w, dtype=float, device=dev)
        self.biases = wp.array(b, dtype=float, device=dev)
        self.state_index = wp.array(np.flatnonzero(model.state_input_mask.cpu().numpy()).astype(np.int32), dtype=int, device=dev)
        self.norm = wp.array(norm, dtype=float, device=dev)
        self.rk = wp.array(np.array([c, bs], np.float32), dtype=float, device=dev)
        self.dt = model.dt if cfg.kind == "node" else 1.0  # the mlp ablation's network is the step itself
        self.kernel = nk.state_net_step_kernel(dims, cfg.activation, nx, nu, model.nz, cfg.kind, cfg.integrator, lay.quaternion, self.rows)
        self.nx = nx

    def step(self, x: wp.array, u: wp.array, z: wp.array, out: wp.array | None = None) -> wp.array:
        """x (N, nx), u (N, nu), z (N, nz) -> x_next (N, nx) (written into ``out`` if given)."""
        n = x.shape[0]
        out = out if out is not None else wp.empty((n, self.nx), dtype=float, device=self.device)
        blocks = (n + self.rows - 1) // self.rows
        wp.launch_tiled(
            self.kernel, dim=[blocks], block_dim=self.rows, device=self.device,
            inputs=[self.weights, self.biases, self.state_index, self.norm, self.rk, self.dt, n, x, u, z], outputs=[out],
        )
        return out
