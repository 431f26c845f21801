"""Wind fields: the fan field against DATT's check values, the sinusoid schedule, the per-episode
training draw, the alpha sweep and spec parsing."""

import json
import math

import numpy as np
import pytest
import warp as wp
from conftest import hover_rows
from wpcanode.kernels.quadrotor import winds as wind_kernels

from wpcanode.core.config import ConfigError
from wpcanode.robots.quadrotor.env import QuadrotorEnv
from wpcanode.robots.quadrotor.winds import parse_wind, wind_function, wind_series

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
    wp.launch(
        wind_kernels.fan_wind_samples,
        dim=(len(points), samples),
        inputs=[param, pos, seed],
        outputs=[out],
        device=device,
    )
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


# -- winds as data ------------------------------------------------------------------------------


def _trace(env, steps: int) -> np.ndarray:
    """e (the wind force) at the start of control steps 0 .. steps, hovering."""
    env.reset(0, initial_state=hover_rows(env.num_worlds))
    values = [env.privileged.numpy().copy()]
    for _ in range(steps):
        env.step(env.hover_command())
        values.append(env.privileged.numpy().copy())
    return np.array(values)


@pytest.mark.parametrize("form", ["csv", "csv-xyz", "npz"])
def test_a_wind_from_a_file_is_sampled_linearly_at_every_control_step(scene, device, tmp_path, form):
    t, f = np.array([0.0, 0.1, 0.3]), np.array([0.0, 1.0, -1.0])  # s, N along the training direction (+x)
    path = tmp_path / ("wind.npz" if form == "npz" else "wind.csv")
    if form == "npz":
        np.savez(path, t=t, force=f)
    elif form == "csv":
        path.write_text("t,F\n" + "".join(f"{a},{b}\n" for a, b in zip(t, f)))
    else:
        path.write_text("".join(f"{a},{b},0,0.5\n" for a, b in zip(t, f)))  # no header, Fx,Fy,Fz
    env = QuadrotorEnv(scene, 2, wind=f"file:{path}", device=device, max_steps=100)
    e = _trace(env, 25)
    dt = scene.simulation.dt
    for k in range(26):  # the reference by hand: linear between the samples, the last held
        tk = k * dt
        expected = tk / 0.1 if tk <= 0.1 else (1.0 - 2.0 * (tk - 0.1) / 0.2 if tk <= 0.3 else -1.0)
        np.testing.assert_allclose(e[k, :, 0], expected, atol=1e-5, err_msg=f"step {k}")
    np.testing.assert_allclose(e[:, :, 2], 0.5 if form == "csv-xyz" else 0.0)


def test_a_wind_given_as_data_pushes_as_the_same_constant_wind(scene, device):
    """A series that stays at (2, -1, 0.5) N flies the vehicle exactly as constant:2,-1,0.5."""
    spec = wind_series([0.0, 1.0], np.array([[2.0, -1.0, 0.5]] * 2), scene.simulation.dt)
    states = []
    for wind in (spec, "constant:2,-1,0.5"):
        env = QuadrotorEnv(scene, 3, wind=wind, device=device, max_steps=100)
        _trace(env, 40)
        states.append(env.x.numpy())
    np.testing.assert_array_equal(states[0], states[1])
    assert np.abs(states[0][:, 0]).max() > 0.05  # it was pushed


def test_schedules_hold_or_ramp_between_their_times(scene, device):
    dt = scene.simulation.dt
    held = _trace(QuadrotorEnv(scene, 1, wind="steps:0=0,0.1=1,0.2=-0.5", device=device, max_steps=50), 15)
    ramped = _trace(QuadrotorEnv(scene, 1, wind="ramps:0=0/0/0,0.1=1/0/2", device=device, max_steps=50), 8)
    for k in range(16):
        tk = k * dt + 1e-9
        np.testing.assert_allclose(held[k, 0], [0.0 if tk < 0.1 else (1.0 if tk < 0.2 else -0.5), 0, 0], atol=1e-6)
    for k in range(9):
        np.testing.assert_allclose(ramped[k, 0], np.array([1.0, 0.0, 2.0]) * min(k * dt / 0.1, 1.0), atol=1e-5)


def test_a_wind_from_a_function_of_time(scene, device):
    dt = scene.simulation.dt
    spec = wind_function(lambda t: [math.sin(3 * t), 0.0, -0.2 * t], 1.0, dt)
    e = _trace(QuadrotorEnv(scene, 1, wind=spec, device=device, max_steps=100), 60)
    for k in range(61):
        t = min(k * dt, 1.0)
        np.testing.assert_allclose(e[k, 0], [math.sin(3 * t), 0.0, -0.2 * t], atol=1e-5)


def test_an_external_wind_is_what_the_step_callback_writes(scene):
    """evaluate's on_step writes each world's force before each step; the recorded privileged
    information (the force the step applied) is that force, and the flights differ from no wind."""
    from wpcanode.evaluate import evaluate

    def on_step(k, env):
        forces = np.zeros((env.num_worlds, 3), np.float32)
        forces[:, 1] = 0.01 * k  # a ramp in +y
        env.set_wind_forces(forces)

    metrics, rollout = evaluate(scene, "goal", "external", "pid", device="cpu", record=True, on_step=on_step)
    contexts = rollout.privileged  # (frames, E, 3): e at every recorded step
    steps = contexts.shape[0] - 1
    np.testing.assert_allclose(
        contexts[:steps, :, 1], np.broadcast_to(0.01 * np.arange(steps)[:, None], (steps, 8)), atol=1e-6
    )
    still, _ = evaluate(scene, "goal", "none", "pid", device="cpu")
    assert metrics["context"] == "external"
    assert metrics["rmse_mean_m"] != still["rmse_mean_m"]


def test_winds_as_data_refuse_bad_input(scene, tmp_path):
    dt = scene.simulation.dt
    bad = tmp_path / "bad.csv"
    cases = {
        "file:" + str(tmp_path / "none.csv"): "no file",
        "steps:0=1,x": "T=F",
        "steps:0=1,1=2/3": "T=Fx/Fy/Fz",
        "steps:0=1,1=2/3/4": "every force",
        "ramps:0.5=1,0.2=0": "increasing",
        "steps:0=1e5": "at most",
    }
    for spec, words in cases.items():
        with pytest.raises(ConfigError, match=words):
            parse_wind(spec, scene.winds, dt)
    for text, words in (("t,a,b\n0,1,2\n", "columns"), ("0,1\n1,nan\n", "finite"), ("0,1\n0,2\n", "increasing")):
        bad.write_text(text)
        with pytest.raises(ConfigError, match=words):
            parse_wind(f"file:{bad}", scene.winds, dt)
    with pytest.raises(ConfigError, match="control steps"):
        wind_series([0.0, 1e9], [0.0, 1.0], dt)
    with pytest.raises(ConfigError, match="dt"):
        parse_wind("steps:0=1", scene.winds)
    env = QuadrotorEnv(scene, 2, wind="none", device="cpu")
    with pytest.raises(ConfigError, match="external"):
        env.set_wind_forces(np.zeros((2, 3)))
    env = QuadrotorEnv(scene, 2, wind="external", device="cpu")
    with pytest.raises(ConfigError, match=r"\(2, 3\)"):
        env.set_wind_forces(np.zeros((3, 3)))


def test_eval_takes_a_wind_file_from_the_command_line(tmp_path):
    from wpcanode.cli import main

    series = tmp_path / "gust.csv"
    series.write_text("t,F\n0,0\n1,2\n2,0\n")
    out = tmp_path / "out.json"
    rc = main(["eval", "--task", "goal", "--wind", f"file:{series}", "--controller", "pid", "--device", "cpu",
               "--json", str(out)])  # fmt: skip
    result = json.loads(out.read_text())
    assert rc == 0 and result["wind"] == f"file:{series}" and result["failed_episodes"] == 0, result
    assert 0.0 < result["rmse_whole_mean_m"] < 0.2
