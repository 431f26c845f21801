"""Shared fixtures: every device-parametrised test runs on "cpu", and on "cuda:0" when there is one.
WPCANODE_TEST_DEVICES=cuda:0 (comma-separated) picks the devices instead, e.g. on a GPU machine
whose Warp has no CPU compiler."""

import os

import pytest
import warp as wp

from wpcanode.core.warp_init import init_warp

wp.config.log_level = wp.LOG_WARNING
init_warp()

DEVICES = (
    os.environ.get("WPCANODE_TEST_DEVICES", "").split(",")
    if os.environ.get("WPCANODE_TEST_DEVICES")
    else (["cpu"] + (["cuda:0"] if wp.is_cuda_available() else []))
)


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


@pytest.fixture(scope="session")
def scene():
    from wpcanode.robots.quadrotor.scene import load_scene

    return load_scene()


def hover_rows(n: int, positions=None):
    """(n, 13) quadrotor states at rest, level, at ``positions`` (default the origin)."""
    from wpcanode.robots.quadrotor.env import rest_states

    return rest_states(n, positions)


FUZZ_COUNTS: dict[str, int] = {}  # tests/test_fuzz.py: cases tried per target


def pytest_terminal_summary(terminalreporter):
    if FUZZ_COUNTS:
        terminalreporter.write_line("fuzz cases per target: " + ", ".join(f"{k} {v}" for k, v in FUZZ_COUNTS.items()))
