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


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: a worker per core and one more. The real-time MAVLink tests (a vehicle and its ground station in
    wall-clock time) idle about two thirds of their wall time (tests/robots/quadrotor/test_vehicle_px4.py: 37 s of CPU
    in 103 s); the extra worker keeps the cores busy meanwhile."""
    return (os.cpu_count() or 1) + 1


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


@pytest.fixture(scope="session")
def scene():
    from wpcanode.robots.quadrotor.scene import load_scene

    return load_scene()


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory, scene):
    """Real quadrotor transitions of random actions in the training winds (256 trajectories x 50 steps)."""
    from wpcanode.collect import collect

    out = tmp_path_factory.mktemp("train") / "d"
    collect(scene, out, worlds=128, trajectories=256, steps=50, context="train", seed=4, device="cpu", progress=False)
    return out


def hover_rows(n: int, positions=None):
    """(n, 13) quadrotor states at rest, level, at ``positions`` (default the origin)."""
    from wpcanode.robots.quadrotor.env import rest_states

    return rest_states(n, positions)


def video_facts(path) -> dict:
    """An MP4 read back with PyAV's own decoder: codec, frames, seconds, size, and the last frame's pixel spread
    (a blank frame has none)."""
    import av
    import numpy as np

    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(stream)]
        return {"codec": stream.codec_context.name, "frames": len(frames), "seconds": container.duration / 1e6,
                "size": (stream.width, stream.height), "spread": float(np.std(frames[-1]))}  # fmt: skip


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


def interrupted(module, updates: int):
    """Run the job of ``module`` (wpcanode.collect or wpcanode.learning.training) as if Ctrl-C came after
    ``updates`` progress updates: its resumable state stays behind, as a kill leaves it. Returns a
    context manager; the job is called inside it and raises KeyboardInterrupt."""
    import contextlib

    real = module.Progress

    class Interrupted(real):
        def update(self, n: int = 1) -> None:
            super().update(n)
            self.done_updates = getattr(self, "done_updates", 0) + 1
            if self.done_updates >= updates:
                raise KeyboardInterrupt

    @contextlib.contextmanager
    def patched():
        module.Progress = Interrupted
        try:
            with pytest.raises(KeyboardInterrupt):
                yield
        finally:
            module.Progress = real

    return patched()


RESUME_COLLECT = {"worlds": 2, "trajectories": 8, "steps": 10, "device": "cpu", "progress": False, "seed": 5}
RESUME_TRAIN = ["phase1.epochs=4", "phase1.batches_per_epoch=2", "phase1.batch_size=32",
                "phase1.curriculum=[[0, 1], [2, 2]]", "phase1.patience=1"]  # fmt: skip


def small_shards(scene):
    """The quadrotor scene with shards of two trajectories (20 transitions): a collect of RESUME_COLLECT
    writes four."""
    import dataclasses

    return dataclasses.replace(scene, collect=dataclasses.replace(scene.collect, shard_transitions=20))


@pytest.fixture(scope="session")
def resume_states(tmp_path_factory, scene):
    """A collect interrupted after two of its four shards (``collect``, with the uninterrupted
    dataset ``collect_ref``), and a Phase 1 training run interrupted after two of its four epochs on
    that data (``train``): the stages they leave, to be copied and edited."""
    import wpcanode.collect as collect_job
    from wpcanode.collect import collect
    from wpcanode.learning import training
    from wpcanode.learning.train_job import run_training

    root = tmp_path_factory.mktemp("resume_states")
    small = small_shards(scene)
    collect(small, root / "collect_ref", **RESUME_COLLECT)
    with interrupted(collect_job, 2):
        collect(small, root / "collect", **RESUME_COLLECT)
    with interrupted(training, 2 * 2 + 1):  # in epoch 3, two saved
        run_training(1, str(root / "collect_ref"), str(root / "train"), "quadrotor-small", RESUME_TRAIN,
                     echo=lambda *_: None)  # fmt: skip
    return root
