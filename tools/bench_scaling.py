#!/usr/bin/env python3
"""Scale-out benchmark: aggregate throughput of 1, 2, 4, 8 processes (one per GPU, or gloo processes
on the CPU) under torchrun, as JSON with the machine's description. For each process count N it
launches ``torchrun --nproc_per_node N`` on this script's worker, which times, on every rank at once
between barriers:

  sim    the Warp quadrotor world (graph-captured on CUDA), --worlds per process: env-steps/s
  mppi   one MPPI iteration of the fused NODE planner (3 x 128 State Net), --envs per process
         (K = --samples, H = --horizon): env-steps/s
  train  data-parallel Phase 1 steps (DistributedDataParallel, wpcanode.learning.training), --batch windows of
         --train-horizon steps per process: transition-steps/s

Weak scaling (fixed work per process), the way data-parallel jobs grow; speed-up(N) = aggregate
throughput at N / at 1, target >= 0.9 N (sim, mppi) and >= 0.8 N (train). NCCL_NVLS_ENABLE=0
(no NVLink multicast) for every launch.

    python tools/bench_scaling.py --device cuda --procs 1,2,4,8 --json scaling.json
    python tools/bench_scaling.py --device cpu --procs 1,2 --worlds 256 --envs 2 --samples 32 --horizon 8 \
        --batch 256 --json s.json
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import torch


def worker(args) -> None:
    import warp as wp

    from wpcanode.bench import _bench_model, bench_mppi_warp, bench_warp
    from wpcanode.core.distributed import placement, shutdown
    from wpcanode.core.fileio import write_json
    from wpcanode.learning.training import PhaseConfig, Trajectories, train_phase1
    from wpcanode.robot import get_robot

    wp.config.log_level = wp.LOG_WARNING
    device, here = placement(args.device if args.device == "cpu" else "cuda")
    robot = get_robot(args.robot)
    scene = robot.load_scene()
    d = wp.get_device(device)
    out: dict = {"processes": here.world}

    def timed(name, fn, work):  # every rank at once; throughput = all ranks' work / the slowest rank's time
        fn()  # warm-up (compiles, captures)
        here.barrier()
        t0 = time.perf_counter()
        seconds = fn()
        here.barrier()
        wall = time.perf_counter() - t0
        per_rank = here.gather(work / seconds)
        out[name] = {"aggregate_per_s": sum(per_rank), "per_process_per_s": per_rank, "wall_s": wall}

    timed(
        "sim",
        lambda: bench_warp(robot, scene, args.worlds, d, args.min_time, d.is_cuda)["seconds_per_control_step"],
        args.worlds,
    )
    model = _bench_model(robot, (128, 128, 128), "euler", d, scene.dt)
    config = replace(scene.mppi, num_samples=args.samples, horizon=args.horizon)
    timed(
        "mppi",
        lambda: bench_mppi_warp(robot, scene, model, config, args.envs, d, args.min_time, d.is_cuda)[0],
        args.envs,
    )

    g = torch.Generator().manual_seed(0)
    n, s = 512, 60
    x = torch.randn(n, s + 1, model.nx, generator=g)
    traj = Trajectories(
        x.to(model.x_mean.device),
        torch.randn(n, s, model.nu, generator=g).to(model.x_mean.device),
        torch.randn(n, s, model.ne, generator=g).to(model.x_mean.device),
    )
    cfg = PhaseConfig(
        epochs=1,
        batches_per_epoch=args.train_steps,
        batch_size=args.batch * here.world,
        val_fraction=0.0,
        curriculum=((0, args.train_horizon),),
    )

    def train() -> float:
        t0 = time.perf_counter()
        train_phase1(model.train(), traj, traj.subset(torch.arange(8)), cfg, log=lambda r: None, ranks=here)
        if d.is_cuda:
            torch.cuda.synchronize()
        return (time.perf_counter() - t0) / args.train_steps

    timed("train", train, args.batch * args.train_horizon)
    if here.rank == 0:
        write_json(args.part, out)
    shutdown()


def machine(device: str) -> dict:
    info = {
        "host": platform.node(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_version": torch.__version__,
        "python": platform.python_version(),
    }
    if device != "cpu" and torch.cuda.is_available():
        info["gpus"] = [torch.cuda.get_device_name(i) for i in range(torch.cuda.device_count())]
        try:
            info["nvidia_smi_topology"] = subprocess.run(
                ["nvidia-smi", "topo", "-m"], capture_output=True, text=True, timeout=30
            ).stdout
        except (OSError, subprocess.SubprocessError):
            pass
    return info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default=None, help="which robot (default: the first registered)")
    p.add_argument("--device", default="cuda", choices=["cuda", "cpu"])
    p.add_argument(
        "--procs", default=None, help="comma-separated process counts (default: 1, 2, 4, 8 up to the GPU count)"
    )
    p.add_argument("--json", required=False)
    p.add_argument("--worlds", type=int, default=65536, help="sim: worlds per process")
    p.add_argument("--envs", type=int, default=256, help="mppi: environments per process")
    p.add_argument("--samples", type=int, default=1024, help="mppi: K")
    p.add_argument("--horizon", type=int, default=40, help="mppi: H")
    p.add_argument("--batch", type=int, default=8192, help="train: windows per process per step")
    p.add_argument("--train-horizon", type=int, default=25)
    p.add_argument("--train-steps", type=int, default=20)
    p.add_argument("--min-time", type=float, default=1.0, help="seconds timed per sim / mppi point")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--part", default=None, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.worker:
        return worker(args)
    if not args.json:
        p.error("--json is required")
    available = torch.cuda.device_count() if args.device == "cuda" else (os.cpu_count() or 1)
    if args.device == "cuda" and available == 0:
        sys.exit("bench_scaling: --device cuda but no CUDA device is visible; expected a GPU machine, or --device cpu")
    procs = [int(v) for v in args.procs.split(",")] if args.procs else [n for n in (1, 2, 4, 8) if n <= available]
    if args.device == "cuda" and max(procs) > available:
        sys.exit(f"bench_scaling: --procs {max(procs)} but only {available} GPU(s) are visible")
    env = {**os.environ, "NCCL_NVLS_ENABLE": "0", "PYTHONUNBUFFERED": "1"}
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in procs:
            part = Path(tmp) / f"n{n}.json"
            cmd = [
                sys.executable,
                "-m",
                "torch.distributed.run",
                "--standalone",
                "--nproc_per_node",
                str(n),
                "--log-dir",
                str(Path(tmp) / f"logs{n}"),
                "--redirects",
                "3",  # each rank's stdout and stderr into its own file, shown when a rank fails
                __file__,
                "--worker",
                "--part",
                str(part),
                *_strip(sys.argv[1:]),
            ]
            r = subprocess.run(cmd, env=env, capture_output=True, text=True)
            if r.returncode != 0:
                sys.exit(
                    f"bench_scaling: {n} process(es) failed (exit {r.returncode}):\n{r.stdout[-3000:]}"
                    f"{r.stderr[-3000:]}{rank_logs(Path(tmp) / f'logs{n}')}"
                )
            results.append(json.loads(part.read_text()))
            print(
                f"N={n}: "
                + "  ".join(f"{k} {results[-1][k]['aggregate_per_s']:.3e}/s" for k in ("sim", "mppi", "train")),
                flush=True,
            )
    base = results[0]
    for row in results:
        for k in ("sim", "mppi", "train"):
            row[k]["speedup"] = row[k]["aggregate_per_s"] / base[k]["aggregate_per_s"]
            row[k]["efficiency"] = row[k]["speedup"] * base["processes"] / row["processes"]
    from wpcanode.core.fileio import write_json

    write_json(
        args.json,
        {
            "benchmark": "scaling",
            "device": args.device,
            "machine": machine(args.device),
            "scaling": "weak (fixed work per process)",
            "work_per_process": {
                "sim_worlds": args.worlds,
                "mppi_envs": args.envs,
                "mppi_samples": args.samples,
                "mppi_horizon": args.horizon,
                "train_batch": args.batch,
                "train_horizon": args.train_horizon,
                "state_net": [128, 128, 128],
            },
            "units": {
                "sim": "env-steps/s (control steps x worlds)",
                "mppi": "env-steps/s (MPPI iterations x envs)",
                "train": "transition-steps/s (windows x horizon per optimiser step)",
            },
            "targets": {"sim": 0.9, "mppi": 0.9, "train": 0.8},
            "nccl_nvls_enable": "0",
            "results": results,
        },
    )
    print(f"wrote {args.json}")


def rank_logs(log_dir: Path, lines: int = 25) -> str:
    """The last lines of every rank's stderr under torchrun's --log-dir (what a crashed rank said)."""
    out = []
    for f in sorted(log_dir.glob("*/attempt_*/*/stderr.log")):
        tail = f.read_text(errors="replace").splitlines()[-lines:]
        out.append(f"\n--- rank {f.parent.name} stderr (last {len(tail)} lines) ---\n" + "\n".join(tail))
    return "".join(out)


def _strip(argv: list[str]) -> list[str]:
    """The command line minus --procs/--json (and their values), for the workers."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a in ("--procs", "--json"):
            skip = True
        elif not a.startswith(("--procs=", "--json=")):
            out.append(a)
    return out


if __name__ == "__main__":
    main()
