"""Run seeds: the whole accepted range gives distinct streams, anything outside it is refused."""

import numpy as np
import pytest

from wpcanode.core.config import ConfigError
from wpcanode.core.seeds import SEED_MAX, world_seeds


def test_every_accepted_seed_has_its_own_streams_and_larger_ones_are_refused():
    ids = np.arange(64)
    seeds = [world_seeds(s, ids) for s in (0, 1, 2**31 - 2, SEED_MAX)]
    assert all(s.dtype == np.int32 and s.min() >= 0 for s in seeds)
    assert len({s.tobytes() for s in seeds}) == len(seeds)  # no two run seeds share the worlds' seeds
    for bad in (-1, SEED_MAX + 1, 2**32):  # 2^32 once aliased seed 0
        with pytest.raises(ConfigError, match=rf"seed {bad}: expected an integer seed in \[0, {SEED_MAX}\]"):
            world_seeds(bad, ids)
