"""Wind fields: the fan field against DATT's check values, the sinusoid schedule, the per-episode
training draw, the alpha sweep and spec parsing."""

import math

import numpy as np
import pytest
import warp as wp
from conftest import hover_rows
from wpcanode.kernels.quadrotor import winds as wk

from wpcanode.core.config import ConfigError
from wpcanode.robots.quadrotor.env import QuadrotorEnv
from wpcanode.robots.quadrotor.winds import parse_wind

# DATT WindField defaults: mean F_x (N) at points on and around the fan axis.
FAN_CHECKS = [
    ((-0.2, 0, 0), 2.000),
    ((0, 0, 0), 1.774),
    ((0.5, 0, 0), 1.314),
    ((1, 0, 0), 0.974),
    ((0, 0.3, 0), 1.473),
    ((0, 0.5, 0), 0.662),
    ((-0.3, 0, 0), 0.0),
]


def fan_samples(scene, device, points, samples=20000, seed=7):
    spec = parse_wind("fan", scene.winds)
    param = wp.array(np.array([spec.param], np.float32), dtype=float, device=device)
    pos = wp.array(np.array(points, np.float32), dtype=wp.vec3, device=device)
    out = wp.zeros((len(points), samples), dtype=wp.vec3, device=device)
    wp.launch(wk.fan_wind_samples, dim=(len(points), samples), inputs=[param, pos, seed], outputs=[out], device=device)
    return out.numpy()


def test_fan_field_check_values(scene, device):
    f = fan_samples(scene, device, [p for p, _ in FAN_CHECKS])
    for (point, fx), s in zip(FAN_CHECKS, f):
        # mean of 20000 draws: standard error <= 0.5 / sqrt(20000) = 0.0035 N
        assert abs(s[:, 0].mean() - fx) < 0.012, (point, s[:, 0].mean(), fx)
    std = f.std(axis=1)
    np.testing.assert_allclose(std[0], 0.5, rtol=0.03)  # at the fan, every axis
    np.testing.assert_allclose(std[1], 0.443, rtol=0.03)  # at the origin
    assert np.all(f[-1] == 0.0)  # behind the fan: no wind, no noise


def test_fan_noise_is_white_and_per_world(scene, device):
    env = QuadrotorEnv(scene, 4, wind="fan", device=device, max_steps=100)
    rows = hover_rows(4)
    env.reset(np.array([1, 2, 3, 1], np.int32), initial_state=rows)
    e0 = env.privileged.numpy().copy()
    np.testing.assert_array_equal(e0[0], e0[3])  # same seed, same place: same draw
    assert not np.allclose(e0[0], e0[1])
    env.step(env.hover_command())
    assert not np.allclose(env.privileged.numpy()[0], e0[0])  # a new draw every step


def test_sinusoid_schedule(scene, device):
    s = scene.winds.sinusoid
    env = QuadrotorEnv(scene, 1, wind="sinusoid", device=device, max_steps=100)
    env.reset(0, initial_state=hover_rows(1))
    values = [float(env.privileged.numpy()[0, 0])]
    for _ in range(60):
        env.step(env.hover_command())
        values.append(float(env.privileged.numpy()[0, 0]))
    dt = scene.simulation.dt
    for k, v in enumerate(values):
        held = (k // s.hold_steps) * s.hold_steps * dt
        assert v == pytest.approx(s.mean + s.amplitude * math.sin(2 * math.pi * held / s.period + s.phase), abs=1e-6)
    changes = [k for k in range(1, len(values)) if values[k] != values[k - 1]]
    assert all(k % s.hold_steps == 0 for k in changes) and len(changes) >= 5  # (sin 0.4 pi = sin 0.6 pi)


def test_training_wind_is_drawn_per_world_and_episode(scene, device):
    n = 2000
    env = QuadrotorEnv(scene, n, wind="train", device=device, max_steps=10)
    env.reset(11, initial_state=hover_rows(n))
    first = env.privileged.numpy().copy()
    assert first[:, 0].min() >= -1.0 and first[:, 0].max() <= 1.0
    assert abs(first[:, 0].mean()) < 0.05 and first[:, 0].std() == pytest.approx(1 / math.sqrt(3), rel=0.05)
    np.testing.assert_array_equal(first[:, 1:], 0.0)
    env.step(env.hover_command())
    np.testing.assert_array_equal(env.privileged.numpy(), first)  # constant within the episode
    env.reset(12, initial_state=hover_rows(n))
    assert not np.allclose(env.privileged.numpy(), first)  # redrawn at the next episode
    env.reset(11, initial_state=hover_rows(n))
    np.testing.assert_array_equal(env.privileged.numpy(), first)  # reproducible from the seed


def test_redrawn_training_wind_is_piecewise_constant_in_the_range(scene, device):
    n, hold = 500, 7
    env = QuadrotorEnv(scene, n, wind=f"train:{hold}", device=device, max_steps=40)
    env.reset(3, initial_state=hover_rows(n))
    values = [env.privileged.numpy()[:, 0].copy()]
    for _ in range(3 * hold):
        env.step(env.hover_command())
        values.append(env.privileged.numpy()[:, 0].copy())
    v = np.array(values)  # (steps + 1, n): e at the start of each control step
    assert v.min() >= -1.0 and v.max() <= 1.0 and v.std() == pytest.approx(1 / math.sqrt(3), rel=0.1)
    for k in range(1, len(v)):  # held within a block of `hold` steps, a new draw at every block's start
        if k % hold:
            np.testing.assert_array_equal(v[k], v[k - 1])
        else:
            assert np.mean(v[k] != v[k - 1]) > 0.99
    assert np.corrcoef(v[0], v[hold])[0, 1] == pytest.approx(0.0, abs=0.15)  # independent draws
    np.testing.assert_array_equal(env.privileged.numpy()[:, 1:], 0.0)
    env.reset(3, initial_state=hover_rows(n))
    np.testing.assert_array_equal(env.privileged.numpy()[:, 0], v[0])  # reproducible from the seed


def test_ramp_training_wind_joins_the_redrawn_values_linearly(scene, device):
    n, hold = 500, 7
    steps, ramp = (
        QuadrotorEnv(scene, n, wind=f"{w}:{hold}", device=device, max_steps=40) for w in ("train", "train-ramp")
    )
    values = []
    for env in (steps, ramp):
        env.reset(3, initial_state=hover_rows(n))
        v = [env.privileged.numpy()[:, 0].copy()]
        for _ in range(3 * hold):
            env.step(env.hover_command())
            v.append(env.privileged.numpy()[:, 0].copy())
        values.append(np.array(v))
    held, joined = values
    for k in range(len(joined)):  # the piecewise-constant wind's draws, joined: the reference by hand
        block, frac = divmod(k, hold)
        a = held[block * hold]
        b = held[(block + 1) * hold] if frac else a
        np.testing.assert_allclose(joined[k], a + frac / hold * (b - a), atol=1e-5)
    assert joined.min() >= -1.0 and joined.max() <= 1.0
    assert np.abs(np.diff(joined, axis=0)).max() <= 2.0 / hold + 1e-5  # continuous: at most the range per block
    np.testing.assert_array_equal(ramp.privileged.numpy()[:, 1:], 0.0)


def test_alpha_and_constant_specs(scene):
    assert parse_wind("alpha:2.5", scene.winds).param[:3] == (2.5, 0.0, 0.0)
    assert parse_wind("constant:-0.7", scene.winds).param[:3] == pytest.approx((-0.7, 0.0, 0.0))
    assert parse_wind("constant:0,1,2", scene.winds).param[:3] == (0.0, 1.0, 2.0)


@pytest.mark.parametrize(
    "spec",
    [
        "gust",
        "constant",
        "constant:x",
        "constant:1,2",
        "alpha:",
        "fan:3",
        "sinusoid:1",
        "train:0",
        "train:2.5",
        "train-ramp",
        "train-ramp:0",
    ],
)
def test_bad_wind_specs(scene, spec):
    with pytest.raises(ConfigError, match="--wind"):
        parse_wind(spec, scene.winds)
