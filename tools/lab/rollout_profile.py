#!/usr/bin/env python3
"""Where the fused rollout's time goes on a GPU: variants of kernels/node.py with one part changed or removed, each
built as its own kernel and timed alone (CUDA graph of 10 launches, 200 launches) on the planner's own arrays at E = 1,
K = 4096, H = 40, with each variant's sample costs against the fp32 base kernel's (the same noise: the timing-only
variants are wrong by design, the candidate changes must not be); and the whole MPPI iteration (graph) with its
kernels' split, for whichever tree is on PYTHONPATH (run it once per tree to compare two).

    python tools/lab/rollout_profile.py build VARIANT PRECISION         # compile one (run many at once: the cache)
    python tools/lab/rollout_profile.py variants OUT.json fp32,fp16 [VARIANT,...]
    python tools/lab/rollout_profile.py iteration OUT.json fp32,fp16

Variants: base; draw (the base drawing its noise); one_sync (the inputs written with one tile_assign a stage, not
one synchronising scatter an element); fast_math (CUDA's fast math); combo (both); t256 (256 threads for the 32
samples); timing-only: no_cost, relu (a cheap activation), no_state_scatter / no_u_scatter (the inputs not
rewritten), no_mid (the width -> width layers skipped), no_noise. docs/benchmarks.md has the H100's answer."""

# ruff: noqa: E501 (the variants quote whole lines of kernels/node.py)
from __future__ import annotations

import importlib.util
import json
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import warp as wp

ROOT = Path(__file__).resolve().parents[2]
SRC = (
    (ROOT / "kernels" / "node.py")
    .read_text()
    .replace("from .costs import", "from wpcanode.kernels.costs import")
    .replace("from .mppi import", "from wpcanode.kernels.mppi import")
)
VARIANTS = {
    "base": [],
    "draw": [],
    "one_sync": [
        ("    vec_u = wp.types.vector(length=nu, dtype=float)\n",
         "    vec_u = wp.types.vector(length=nu, dtype=float)\n    vec_in = wp.types.vector(length=n_in, dtype=float)\n"),
        ('        inp_t = wp.tile_zeros(shape=(wp.static(n_in), wp.static(rows)), dtype=wtype, storage="shared")\n',
         '        inp_all = wp.tile_zeros(shape=(wp.static(n_in), wp.static(threads)), dtype=wtype, storage="shared")\n'
         "        inp_t = wp.tile_view(inp_all, offset=(0, 0), shape=(wp.static(n_in), wp.static(rows)))\n"
         "        vin = vec_in()\n"),
        ("            wp.tile_scatter_masked(inp_t, wp.static(n_in - 1), col, wtype(step_input), owner)",
         "            vin[wp.static(n_in - 1)] = step_input"),
        ("                    wp.tile_scatter_masked(inp_t, wp.static(n_state_in + nu) + j, col, wtype(zj), owner)",
         "                    vin[wp.static(n_state_in + nu) + j] = zj"),
        ("                wp.tile_scatter_masked(\n                    inp_t, wp.static(n_state_in) + j, col, wtype((u[j] "
         "- norm[2, j]) / norm[3, j]), owner\n                )",
         "                vin[wp.static(n_state_in) + j] = (u[j] - norm[2, j]) / norm[3, j]"),
        ("                    wp.tile_scatter_masked(inp_t, j, col, wtype((xs[m] - norm[0, m]) / norm[1, m]), owner)\n",
         "                    vin[j] = (xs[m] - norm[0, m]) / norm[1, m]\n                wp.tile_assign(inp_all, wp.tile(vin))\n"),
    ],
    "fast_math": [('options = {"block_dim": threads,', 'options = {"fast_math": True, "block_dim": threads,')],
    "t256": [],
    "no_cost": [],
    "relu": [("wp.tile_map(act,", "wp.tile_map(relu,")],
    "no_state_scatter": [("for j in range(wp.static(n_state_in)):", "for j in range(wp.static(n_state_in) * int(h == 0)):")],
    "no_u_scatter": [("wp.tile_scatter_masked(\n                    inp_t, wp.static(n_state_in) + j,",
                      "if h == 0:\n                    wp.tile_scatter_masked(\n                    inp_t, wp.static(n_state_in) + j,")],
    "no_mid": [("for hid in range(n_mid):", "for hid in range(n_mid * 0):")],
    "no_noise": [("nominal[e, h, j] + eps[j]", "nominal[e, h, j]")],
}  # fmt: skip
VARIANTS["combo"] = VARIANTS["one_sync"] + VARIANTS["fast_math"]
CASE = (1, 4096, 40)


def variant_module(name: str):
    """kernels/node.py with the variant's changes, as a module of its own (its kernel a module of its own)."""
    src = SRC
    for old, new in VARIANTS[name]:
        if old not in src:
            raise SystemExit(f"variant {name}: kernels/node.py no longer has {old[:60]!r}; update the variant")
        src = src.replace(old, new)
    src = src.replace("def node_rollout(", f"def node_rollout_{name}(").replace(
        "    return node_rollout\n", f"    return node_rollout_{name}\n"
    )
    path = Path(tempfile.gettempdir()) / "wpcanode_rollout_variants" / f"node_{name}.py"
    path.parent.mkdir(exist_ok=True)
    if not path.exists() or path.read_text() != src:
        path.write_text(src)
    spec = importlib.util.spec_from_file_location(f"rollout_variant_{name}", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def planner(precision: str, device: str):
    """The bench's planner (wpcanode.bench: the quadrotor's scene, a 3 x 128 State Net) at CASE, one command run."""
    from wpcanode.bench import _bench_model, _problem, _warp_planner
    from wpcanode.robot import get_robot

    robot = get_robot("quadrotor")
    scene = robot.load_scene()
    e, k, h = CASE
    model = _bench_model(robot, (128, 128, 128), "euler", device, scene.dt)
    config = replace(scene.mppi, num_samples=k, horizon=h)
    p, x, z = _warp_planner(model, config, e, device, _problem(robot, scene, model, e, h, device), precision=precision)
    p.command(x, z, p.reference)
    return robot, scene, model, config, p, x, z


def variant_launch(name: str, precision: str, device: str):
    """(planner, launch): one rollout of the variant's kernel over the planner's arrays."""
    from wpcanode.kernels.node import TileLayout

    _, _, _, _, p, x, z = planner(precision, device)
    net, cfg = p.dynamics, p.dynamics.model.config
    layout = TileLayout(32, 256, True) if name == "t256" else net.layout
    kernel = variant_module(name).node_rollout_kernel(
        net.dims, cfg.activation, net.nx, net.nu, net.nz, cfg.kind, cfg.integrator, net.model.layout.unit_blocks(),
        layout, None if name == "no_cost" else p.stage_cost.func, precision, cfg.time_conditioned,
    )  # fmt: skip

    def launch():
        e, k = p.cost.shape
        n = e * k
        net.launch(
            kernel, n, [*p.planner_inputs(), n, *p.noise_inputs(), int(name == "draw")],
            [x, z, net._zeros(e, net.nz), p.z_steps, p.nominal, p.last_action, p.reference, p.noise],
            [net._final_state[n], p.cost.reshape((n,))], layout,
        )  # fmt: skip

    return p, launch


def graph_ms(step, reps: int = 200) -> float:
    """ms per call of ``step`` replayed from a CUDA graph of 10 calls."""
    step()
    wp.synchronize()
    with wp.ScopedCapture() as capture:
        for _ in range(10):
            step()
    wp.capture_launch(capture.graph)
    wp.synchronize()
    t = time.perf_counter()
    for _ in range(reps // 10):
        wp.capture_launch(capture.graph)
    wp.synchronize()
    return (time.perf_counter() - t) / reps * 1e3


def main() -> int:
    wp.init()
    device = "cuda:0"
    mode = sys.argv[1]
    if mode == "build":
        t = time.perf_counter()
        p, launch = variant_launch(sys.argv[2], sys.argv[3], device)
        launch()
        wp.synchronize()
        print("built", sys.argv[2], sys.argv[3], round(time.perf_counter() - t, 1), "s", flush=True)
        return 0
    from wpcanode.bench import kernel_times

    out = {"device": wp.get_device(device).name, "case": "x".join(map(str, CASE)), "command": " ".join(sys.argv),
           "rows": []}  # fmt: skip
    for precision in sys.argv[3].split(","):
        if mode == "iteration":
            robot, scene, model, config, p, x, z = planner(precision, device)
            row = {"precision": precision, "graph_ms": graph_ms(lambda: p.command(x, z, p.reference), 500),
                   "kernels_ms": kernel_times(robot, scene, model, config, CASE[0], device, None, precision, reps=20),
                   "cost_head": p.cost.numpy()[0, :4].tolist()}  # fmt: skip
        else:
            rows = []
            for name in sys.argv[4].split(",") if len(sys.argv) > 4 else list(VARIANTS):
                p, launch = variant_launch(name, precision, device)
                row = {"variant": name, "precision": precision, "rollout_ms": graph_ms(launch)}
                cost = p.cost.numpy().ravel().astype(np.float64)
                if name == "base" and precision == "fp32":
                    out["reference"] = cost.tolist()
                if "reference" in out:
                    rel = np.abs(cost - out["reference"]) / np.maximum(np.abs(out["reference"]), 1e-12)
                    row["cost_rel_err_median"], row["cost_rel_err_max"] = float(np.median(rel)), float(rel.max())
                rows.append(row)
                print(row, flush=True)
            out["rows"] += rows
            continue
        print(row, flush=True)
        out["rows"].append(row)
    out.pop("reference", None)
    Path(sys.argv[2]).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
