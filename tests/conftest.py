"""Shared fixtures: every device-parametrised test runs on "cpu", and on "cuda:0" when there is one.
WPCANODE_TEST_DEVICES=cuda:0 (comma-separated) picks the devices instead, e.g. on a GPU machine
whose Warp has no CPU compiler."""

import os

import numpy as np
import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING
wp.init()

DEVICES = os.environ.get("WPCANODE_TEST_DEVICES", "").split(",") if os.environ.get("WPCANODE_TEST_DEVICES") else (
    ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


@pytest.fixture(scope="session")
def scene():
    from wpcanode.scene import load_scene

    return load_scene()


def hover_rows(n: int, positions=None) -> np.ndarray:
    """(n, 10) states at rest, level, at ``positions`` (default the origin)."""
    x = np.zeros((n, 10), np.float32)
    if positions is not None:
        x[:, :3] = positions
    x[:, 9] = 1.0
    return x
