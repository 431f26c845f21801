"""Per-world random seeds that follow the global world index, so results never depend on how many
worlds run at once or how they are split across processes."""

from __future__ import annotations

import argparse

import numpy as np

from .config import ConfigError

# The largest run seed: seeds reach Warp kernels as int32 and world_seeds keeps 32 bits of them, so a
# larger one would silently repeat a smaller one's random streams.
SEED_MAX = 2**31 - 1


def seed_range(v) -> str | None:
    """Config check (core.config.check): an integer seed in [0, SEED_MAX]."""
    ok = isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= SEED_MAX
    return None if ok else f"an integer seed in [0, {SEED_MAX}]"


def check_seed(seed, name: str = "seed") -> int:
    """``seed`` if it is an integer in [0, SEED_MAX], else ConfigError naming ``name``."""
    if seed_range(seed):
        raise ConfigError(f"{name} {seed!r}: expected {seed_range(seed)}")
    return seed


def seed_arg(text: str) -> int:
    """argparse type of a --seed flag: an integer in [0, SEED_MAX]."""
    try:
        value = int(text)
    except ValueError:
        value = None
    if seed_range(value):
        raise argparse.ArgumentTypeError(f"expected {seed_range(value)}, got {text!r}")
    return value


def world_seeds(seed: int, world_ids: np.ndarray) -> np.ndarray:
    """Seeds (int32, >= 0) from (run seed, global world index) alone: a SplitMix64 finaliser."""
    check_seed(int(seed))
    z = (np.uint64(seed & 0xFFFFFFFF) << np.uint64(32)) ^ np.asarray(world_ids).astype(np.uint64)
    with np.errstate(over="ignore"):
        z = z + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z & np.uint64(0x7FFFFFFF)).astype(np.int32)
