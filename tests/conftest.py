"""Shared fixtures: every device-parametrised test runs on "cpu", and on "cuda:0" when there is one.
WPCANODE_TEST_DEVICES=cuda:0 (comma-separated) picks the devices instead, e.g. on a GPU machine
whose Warp has no CPU compiler."""

import os

if os.environ.get("PYTEST_XDIST_WORKER"):  # `pytest -n N`: one core per worker, its subprocesses (torchrun) too
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)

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


def pytest_sessionfinish(session):
    if hasattr(session.config, "workeroutput"):  # an xdist worker: its counts go to the controller
        session.config.workeroutput["fuzz_counts"] = dict(FUZZ_COUNTS)


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # the xdist controller: a worker is done
    for k, v in getattr(node, "workeroutput", {}).get("fuzz_counts", {}).items():
        FUZZ_COUNTS[k] = FUZZ_COUNTS.get(k, 0) + v


def pytest_terminal_summary(terminalreporter):
    if FUZZ_COUNTS:
        terminalreporter.write_line("fuzz cases per target: " + ", ".join(f"{k} {v}" for k, v in FUZZ_COUNTS.items()))
