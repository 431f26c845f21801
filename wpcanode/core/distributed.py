"""Scale-out with torch.distributed: one process per device, launched with torchrun (gloo on the
CPU, NCCL on CUDA). Work is split by global index (episodes, worlds) and every random stream depends
on that index, never on the rank, so merged results do not depend on the process count."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

import torch.distributed as dist


@dataclass(frozen=True)
class Ranks:
    rank: int = 0
    world: int = 1

    def shard(self, n: int) -> tuple[int, int]:
        """This rank's contiguous share [start, stop) of n items (the first n % world get one more)."""
        base, extra = divmod(n, self.world)
        start = self.rank * base + min(self.rank, extra)
        return start, start + base + (self.rank < extra)

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def gather(self, obj) -> list:
        """Every rank's ``obj``, in rank order (on every rank)."""
        if self.world == 1:
            return [obj]
        out = [None] * self.world
        dist.all_gather_object(out, obj)
        return out


def ranks(device: str | None = None) -> Ranks:
    """The process's place under torchrun (RANK, WORLD_SIZE), initialising the process group once;
    Ranks() when not launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Ranks()
    if not dist.is_initialized():
        backend = "gloo"
        if device and device.startswith("cuda"):
            import torch

            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))  # NCCL collectives run on the current device
            backend = "nccl"
        dist.init_process_group(backend, **_attempt_store(world))
    return Ranks(dist.get_rank(), dist.get_world_size())


def _attempt_store(world: int) -> dict:
    """After torchrun restarted the workers (--max-restarts), the process group's keys under a prefix
    of the attempt: the agent's store outlives the workers, and the killed attempt's addresses in it
    made the new group connect to dead ranks (gloo: "connectFullMesh failed ... Connection refused")."""
    from datetime import timedelta

    attempt = int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0"))
    if attempt == 0 or os.environ.get("TORCHELASTIC_USE_AGENT_STORE") != "True":
        return {}
    store = dist.TCPStore(
        os.environ["MASTER_ADDR"], int(os.environ["MASTER_PORT"]), world, is_master=False, timeout=timedelta(minutes=10)
    )
    return {
        "store": dist.PrefixStore(f"wpcanode/attempt{attempt}", store),
        "rank": int(os.environ["RANK"]),
        "world_size": world,
    }


def restarted() -> bool:
    """Whether torchrun restarted this worker after a failure (--max-restarts): resumable work continues."""
    return int(os.environ.get("TORCHELASTIC_RESTART_COUNT", "0")) > 0


def shutdown(status: int = 0) -> int:
    """Under torchrun, once a command is done: wait for every rank, leave the process group (a rank
    that exits while another still works, without this, can abort in gloo's teardown) and end the
    process with ``status`` here, skipping the interpreter's finalisation: a DistributedDataParallel
    keeps the group's gloo threads alive in C++ after destroy_process_group, and about one two-rank
    exit in 30-90 under load then aborted in the finalisation ("terminate called without an active
    exception", no Python frame left; tools/bench_scaling.py's CI run of 2026-12-21). Without
    torchrun: ``status``."""
    if dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


def placement(device: str | None) -> tuple[str | None, Ranks]:
    """(this process's device, its Ranks): what every command run under torchrun starts with."""
    device = local_device(device)
    return device, ranks(device)


def local_device(device: str | None) -> str | None:
    """Under torchrun, ``cuda`` means this process's GPU (LOCAL_RANK)."""
    if device in ("cuda", "cuda:0") and "LOCAL_RANK" in os.environ and int(os.environ.get("WORLD_SIZE", "1")) > 1:
        return f"cuda:{int(os.environ['LOCAL_RANK'])}"
    return device
