"""Per-world random seeds that follow the global world index, so results never depend on how many
worlds run at once or how they are split across processes."""

from __future__ import annotations

import numpy as np


def world_seeds(seed: int, world_ids: np.ndarray) -> np.ndarray:
    """Seeds (int32, >= 0) from (run seed, global world index) alone: a SplitMix64 finaliser."""
    z = (np.uint64(seed & 0xFFFFFFFF) << np.uint64(32)) ^ np.asarray(world_ids).astype(np.uint64)
    with np.errstate(over="ignore"):
        z = z + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z & np.uint64(0x7FFFFFFF)).astype(np.int32)
