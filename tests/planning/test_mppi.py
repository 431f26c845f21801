"""MPPI with fused NODE rollouts against the same step in plain torch, given the same noise."""

import dataclasses

import numpy as np
import pytest
import torch
import warp as wp
from wpcanode.kernels import costs as cost_kernels

from wpcanode.core.config import ConfigError
from wpcanode.learning.models import ContextDynamics, ModelConfig
from wpcanode.planning.mppi import MPPI, MPPIConfig, mppi_step_torch
from wpcanode.planning.warp_dynamics import WarpStateNet
from wpcanode.robot import get_robot

ROBOT = get_robot("quadrotor")
QUAD = ROBOT.layout.select(("position", "velocity", "quaternion"))  # [p, v, q]
COST = ROBOT.stage_cost(QUAD)
U_LOW, U_HIGH, HOVER = [0.0, -10.0, -10.0, -3.0], [24.0, 10.0, 10.0, 3.0], [9.81, 0.0, 0.0, 0.0]
SIGMA = (2.45, 0.7, 0.7, 0.7)


def config(w_velocity=0.0, **kw) -> MPPIConfig:
    return MPPIConfig(noise_sigma=SIGMA, cost={"w_position": 5.0, "w_attitude": 0.05, "w_velocity": w_velocity}, **kw)


def small_model(integrator="euler"):
    torch.manual_seed(0)
    model = ContextDynamics(ModelConfig(hidden=(32, 32), latent_dim=4, integrator=integrator, history=24), QUAD, 0.02)
    with torch.no_grad():
        model.u_mean.copy_(torch.tensor([9.81, 0, 0, 0]))
        model.u_std.copy_(torch.tensor([3.0, 2.0, 2.0, 1.0]))
        model.out_std.mul_(0.5)
    return model


@pytest.mark.parametrize(
    "integrator,ess_scale,trend", [("euler", 0.0, 0), ("rk4", 0.0, 0), ("euler", 1.0, 0), ("rk4", 0.0, 5)]
)
def test_warp_mppi_matches_torch_with_the_same_noise(integrator, ess_scale, trend, device):
    """The fused planner against mppi_step_torch in float64: fixed and ESS-set temperatures, and a
    latent that changes along the horizon (z + min(h, latent_lead_horizon) z_rate)."""
    model = small_model(integrator)
    cfg = config(
        num_samples=64,
        horizon=8,
        lambda_=0.5,
        ess_scale=ess_scale,
        latent_lead_horizon=trend,
        w_velocity=0.3,
        w_action=0.1,
        w_action_rate=0.2,
        obstacle_lambda=2.0,
        obstacle_kappa=5.0,
        terminal_scale=1.0,
        discount=0.9,
        seed=3,
    )
    e = 3
    obstacles = np.array([[0.3, 0.0, 0.1, 0.05]], np.float32)
    planner = MPPI(WarpStateNet(model, device), cfg, COST, e, U_LOW, U_HIGH, HOVER, obstacles=obstacles)
    g = torch.Generator().manual_seed(5)
    x = torch.randn(e, 10, generator=g) * 0.3
    x[:, 6:] = torch.tensor([0.0, 0.0, 0.0, 1.0]) + 0.05 * x[:, 6:]
    x[:, 6:] /= x[:, 6:].norm(dim=1, keepdim=True)
    z = torch.randn(e, 4, generator=g)
    ref = torch.zeros(e, cfg.horizon, 10)
    ref[..., 9] = 1.0
    ref[..., 0] = 0.2
    wpa = lambda t: wp.array(t.numpy().astype(np.float32), dtype=float, device=device)  # noqa: E731
    nominal0 = torch.tensor(planner.nominal.numpy()) + 0.3 * torch.randn(e, cfg.horizon, 4, generator=g)
    planner.nominal.assign(nominal0.numpy())
    last0 = torch.tensor(planner.last_action.numpy())
    rate = torch.randn(e, 4, generator=g) * 0.2 if trend else None
    action = planner.command(wpa(x), wpa(z), wpa(ref), wpa(rate) if trend else None).numpy()
    noise = torch.tensor(planner.noise.numpy())
    assert noise.abs().max() > 0 and abs(float(noise[..., 1].std()) - 0.7) < 0.1
    d = torch.float64
    with torch.no_grad():
        ref_action, ref_nominal, ref_cost = mppi_step_torch(
            model.double(),
            cfg,
            COST.torch,
            x.to(d),
            z.to(d),
            nominal0.to(d),
            last0.to(d),
            noise.to(d),
            ref.to(d),
            torch.tensor(U_LOW, dtype=d),
            torch.tensor(U_HIGH, dtype=d),
            torch.tensor(HOVER, dtype=d),
            torch.tensor(obstacles, dtype=d),
            rate.to(d) if trend else None,
        )
    if trend:  # the trend changes the costs (it is used)
        _, _, held_cost = mppi_step_torch(
            model.double(), cfg, COST.torch, x.to(d), z.to(d), nominal0.to(d), last0.to(d), noise.to(d), ref.to(d),
            *(torch.tensor(v, dtype=d) for v in (U_LOW, U_HIGH, HOVER, obstacles)),
        )  # fmt: skip
        assert (held_cost - ref_cost).abs().max() > 1e-3
    np.testing.assert_allclose(planner.cost.numpy(), ref_cost.numpy(), rtol=1e-4)
    np.testing.assert_allclose(action, ref_action.numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(planner.nominal.numpy(), ref_nominal.numpy(), rtol=1e-4, atol=1e-4)


def _weights(costs: np.ndarray, cfg: MPPIConfig, device):
    """kernels/mppi.py sample_weights on (E, K) costs: (weights, lambda, ESS, flags, ESS sum, calls)."""
    from wpcanode.kernels import mppi as mppi_kernels

    from wpcanode.planning.mppi import BLOCK_THREADS

    e, k = costs.shape
    dev = wp.get_device(device)
    kernel = mppi_kernels.sample_weights(1 if dev.is_cpu else BLOCK_THREADS)
    z = lambda *shape, t=float: wp.zeros(shape, dtype=t, device=dev)  # noqa: E731
    flags, ess_sum, calls, w, lam, ess = z(e, t=wp.int32), z(e), z(e, t=wp.int32), z(e, k), z(e), z(e)
    for _ in range(2):  # the sums accumulate over calls
        wp.launch_tiled(
            kernel,
            dim=e,
            inputs=[cfg.lambda_, cfg.ess_scale, cfg.ess_exponent, wp.array(costs, dtype=float, device=dev)]
            + [flags, ess_sum, calls],
            outputs=[w, lam, ess],
            block_dim=kernel.module.options["block_dim"],
            device=dev,
        )
    return w.numpy(), lam.numpy(), ess.numpy(), flags.numpy(), ess_sum.numpy(), calls.numpy()


@pytest.mark.parametrize("samples", [7, 300, 4096])
def test_temperature_rule_reaches_the_effective_sample_size(samples, device):
    """MPPIConfig.ess_scale: the weights' ESS (sum w)^2 / sum w^2 is ess_scale x n^ess_exponent of the n
    finite samples (within [1, n]), lambda equals the float64 bisection of temperature_torch, the weights
    are the softmax at that lambda, and they do not change when the costs are scaled (lambda scales with
    them); the fixed lambda_ is the plain softmax; its ESS is reported and summed over calls."""
    from wpcanode.planning.mppi import temperature_torch

    rng = np.random.default_rng(samples)
    base = rng.gamma(1.5, 1.0, (4, samples)) + 3.0  # a positive offset: only differences matter
    base[1] = base[1] ** 4  # a heavy tail
    base[2, : samples // 3] = np.inf  # a third not finite
    base[3] = 2.0  # all equal: uniform weights
    finite = np.isfinite(base)
    for scale, exponent in ((0.0, 0.5), (1.0, 0.5), (0.05, 1.0), (12.0, 0.0)):
        cfg = MPPIConfig(lambda_=0.7, ess_scale=scale, ess_exponent=exponent)
        out = [_weights((base * c).astype(np.float32), cfg, device) for c in (1.0, 1e3)]
        w, lam, ess, flags, ess_sum, calls = out[0]
        target = np.clip(scale * finite.sum(1) ** exponent, 1.0, finite.sum(1))
        costs = torch.tensor(base.astype(np.float32), dtype=torch.float64)
        expected_lam = temperature_torch(costs, cfg)[:, 0].numpy()
        gap = np.where(finite, base - np.where(finite, base, np.inf).min(1, keepdims=True), np.inf)
        soft = np.exp(-gap / np.where(np.isinf(lam), np.inf, lam)[:, None])
        soft = np.where(finite, np.nan_to_num(soft, nan=1.0), 0.0)
        soft /= soft.sum(1, keepdims=True)
        np.testing.assert_allclose(w, soft, rtol=2e-4, atol=1e-7)
        np.testing.assert_allclose(ess, 1.0 / (soft**2).sum(1), rtol=1e-4)
        np.testing.assert_allclose(ess_sum, 2 * ess, rtol=1e-6)
        assert calls.tolist() == [2] * 4 and not flags.any()
        assert w[2, : samples // 3].max() == 0.0
        np.testing.assert_allclose(w[3], 1.0 / samples, rtol=1e-5)  # every cost equal
        if scale:
            for row in range(3):
                if 1 < target[row] < finite[row].sum():  # a lambda inside the search
                    assert target[row] <= ess[row] <= target[row] * 1.001 + 1e-3, (scale, row, ess[row])
                    np.testing.assert_allclose(lam[row], expected_lam[row], rtol=1e-4)
            np.testing.assert_allclose(out[1][0], w, rtol=2e-4, atol=1e-7)  # costs x 1000: the same weights
            np.testing.assert_allclose(out[1][1][:3], 1e3 * lam[:3], rtol=2e-4)
        else:
            np.testing.assert_array_equal(lam, np.float32(0.7))
    nan = np.full((1, samples), np.nan, np.float32)  # no finite cost: flagged, zero weights
    w, _, ess, flags, _, _ = _weights(nan, MPPIConfig(ess_scale=1.0), device)
    assert flags[0] != 0 and not w.any() and ess[0] == 0.0


def test_torch_rollouts_give_the_warp_kernels_costs(device):
    """TorchDynamics (batched GEMMs on views of the planner's arrays) and the fused Warp kernel: the
    same costs and action for the same noise, with a latent that changes along the horizon."""
    from wpcanode.planning.mppi import TorchDynamics

    cfg = config(num_samples=48, horizon=7, w_velocity=0.2, w_action_rate=0.1, seed=4, latent_lead_horizon=4)
    e = 2
    x = np.zeros((e, 10), np.float32)
    x[:, 9], x[:, 0] = 1.0, [0.2, -0.1]
    z = np.random.default_rng(0).normal(size=(e, 4)).astype(np.float32)
    ref = np.zeros((e, cfg.horizon, 10), np.float32)
    ref[..., 9] = 1.0
    out = []
    for dyn in (WarpStateNet(small_model(), device), TorchDynamics(small_model(), device)):
        planner = MPPI(dyn, cfg, COST, e, U_LOW, U_HIGH, HOVER)
        wpa = lambda a: wp.array(a, dtype=float, device=device)  # noqa: E731
        action = planner.command(wpa(x), wpa(z), wpa(ref), wpa(0.1 * z[::-1].copy())).numpy().copy()  # a trend
        out.append((planner.cost.numpy().copy(), action))
    np.testing.assert_allclose(out[1][0], out[0][0], rtol=1e-4)
    np.testing.assert_allclose(out[1][1], out[0][1], rtol=1e-4, atol=1e-4)


def test_nan_observation_flags_and_holds_only_that_environment(device):
    model = small_model()
    cfg = config(num_samples=32, horizon=6, seed=1)
    e = 3
    x = np.zeros((e, 10), np.float32)
    x[:, 9] = 1.0
    x[:, 0] = [0.1, -0.2, 0.3]
    z = np.zeros((e, 4), np.float32)
    ref = np.zeros((e, cfg.horizon, 10), np.float32)
    ref[..., 9] = 1.0
    actions, flags = [], []
    for bad in (None, 1):
        planner = MPPI(WarpStateNet(model, device), cfg, COST, e, U_LOW, U_HIGH, HOVER)
        xb = x.copy()
        if bad is not None:
            xb[bad, 3] = np.nan
        wpa = lambda a: wp.array(a, dtype=float, device=device)  # noqa: E731
        actions.append(planner.command(wpa(xb), wpa(z), wpa(ref)).numpy().copy())
        flags.append(planner.flagged())
        nominal = planner.nominal.numpy()
    assert flags[0].tolist() == [False, False, False] and flags[1].tolist() == [False, True, False]
    np.testing.assert_array_equal(actions[1][[0, 2]], actions[0][[0, 2]])  # the other environments plan as before
    np.testing.assert_array_equal(actions[1][1], np.float32(HOVER))  # held: its last action (the initial u_ref)
    np.testing.assert_array_equal(nominal[1], np.tile(np.float32(HOVER), (cfg.horizon, 1)))  # nominal untouched
    assert np.all(np.isfinite(actions[1]))


def test_integral_action_shifts_the_reference_by_the_integrated_error(device):
    """MPPIConfig.integral_gain against the same integral in numpy: the error of the tracked columns
    (position) against the reference's first step is integrated only while it is small and finite,
    each column bounded, and the whole horizon's reference is shifted by it into the planner's copy
    (the caller's reference is not changed, so a reference reused across calls is not shifted twice);
    reset forgets it."""
    gain, radius, limit = 0.2, 0.15, 0.03
    cfg = config(num_samples=16, horizon=5, seed=2, integral_gain=gain, integral_radius=radius, integral_limit=limit)
    e = 4
    planner = MPPI(WarpStateNet(small_model(), device), cfg, COST, e, U_LOW, U_HIGH, HOVER)
    x = np.zeros((e, 10), np.float32)
    x[:, 9] = 1.0
    x[:, :3] = [[0.05, -0.02, 0.01], [0.3, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.1, -0.1]]
    x[2, 0] = np.nan  # not integrated, and no NaN kept
    z = np.zeros((e, 4), np.float32)
    ref = np.zeros((e, cfg.horizon, 10), np.float32)
    ref[..., 9] = 1.0
    ref[..., :3] = np.linspace(0.0, 0.04, cfg.horizon)[None, :, None]  # a moving reference: its first step counts
    wpa = lambda a: wp.array(a, dtype=float, device=device)  # noqa: E731
    expected = np.zeros((e, 3))
    given = wpa(ref)  # one reference for every call
    for _ in range(4):
        planner.command(wpa(x), wpa(z), given)
        np.testing.assert_array_equal(given.numpy(), ref)
        error = ref[:, 0, :3] - x[:, :3]
        norm = np.linalg.norm(error, axis=1)
        inside = (np.isfinite(norm) & (norm < radius))[:, None]
        expected = np.where(inside, np.clip(expected + gain * np.nan_to_num(error), -limit, limit), expected)
        np.testing.assert_allclose(planner.offset.numpy(), expected, atol=1e-6)
        out = planner.shifted.numpy()
        np.testing.assert_allclose(out[..., :3], ref[..., :3] + expected[:, None, :], atol=1e-6)
        np.testing.assert_array_equal(out[..., 3:], ref[..., 3:])  # velocity and attitude untouched
    assert np.all(np.abs(expected[0]) > 0) and np.all(expected[1:3] == 0) and np.abs(expected[3]).max() == limit
    planner.reset()
    assert not planner.offset.numpy().any()
    untracked = dataclasses.replace(COST, tracked_state=(), tracked_reference=())
    with pytest.raises(ConfigError, match="mppi.integral_gain = 0.2: this robot's cost tracks no state"):
        MPPI(WarpStateNet(small_model(), device), cfg, untracked, e, U_LOW, U_HIGH, HOVER)


def test_noise_is_fresh_on_every_call_and_reproducible(device):
    model = small_model()
    cfg = config(num_samples=16, horizon=4, seed=9)
    draws = []
    for _ in range(2):
        planner = MPPI(WarpStateNet(model, device), cfg, COST, 2, U_LOW, U_HIGH, HOVER)
        planner.sample()
        first = planner.noise.numpy().copy()
        planner.sample()
        draws.append((first, planner.noise.numpy().copy()))
    assert not np.allclose(draws[0][0], draws[0][1])
    np.testing.assert_array_equal(draws[0][0], draws[1][0])
    np.testing.assert_array_equal(draws[0][1], draws[1][1])


@pytest.mark.parametrize("stride,hold", [(1.0, "zero"), (2.0, "linear")])
def test_the_fused_rollouts_draw_the_noise_of_sample(stride, hold, device):
    """MPPI.command on the fused kernel draws its noise as the rollouts go (no noise launch): bit for bit the noise
    MPPI.sample draws for the same call (one home for the stream and the AR(1) recursion: kernels/mppi.py
    noise_stream, noise_step), also where a linear hold reads the next step's noise; the costs equal those of the
    kernel reading that noise back, and the counter advances once per call. K = 37: a partial last block on CUDA."""
    model = small_model()
    cfg = config(num_samples=37, horizon=5, noise_correlation=0.6, seed=4, plan_hold=hold)
    e = 2
    drawn = MPPI(WarpStateNet(model, device), cfg, COST, e, U_LOW, U_HIGH, HOVER, env_offset=3, stride=stride)
    read = MPPI(WarpStateNet(model, device), cfg, COST, e, U_LOW, U_HIGH, HOVER, env_offset=3, stride=stride)
    assert drawn.ramp == (0.25 if hold == "linear" else 0.0)
    x = wp.array(
        np.tile(np.array([0.1, 0.0, 0.2, 0, 0, 0, 0, 0, 0, 1], np.float32), (e, 1)), dtype=float, device=device
    )
    z = wp.zeros((e, 4), dtype=float, device=device)
    for call in range(2):
        action = drawn.command(x, z, drawn.reference).numpy()
        read.sample()
        read.evaluate(x, z, read.reference)
        np.testing.assert_array_equal(drawn.noise.numpy(), read.noise.numpy())
        np.testing.assert_array_equal(drawn.cost.numpy(), read.cost.numpy())
        np.testing.assert_array_equal(action, read.update().numpy())
        assert drawn.counter.numpy()[0] == read.counter.numpy()[0] == call + 1
    noise = drawn.noise.numpy()
    lag1 = np.corrcoef(noise[..., :-1, 0].ravel(), noise[..., 1:, 0].ravel())[0, 1]
    assert abs(lag1 - 0.6**stride) < 0.15 and abs(noise[..., 1].std() - 0.7) < 0.1


def test_bad_planner_arguments():
    model = small_model()
    net = WarpStateNet(model, "cpu")
    with pytest.raises(ConfigError, match="u_low: expected 4 values"):
        MPPI(net, config(), COST, 1, [0.0], U_HIGH, HOVER)
    with pytest.raises(ConfigError, match="num_envs = 0"):
        MPPI(net, config(), COST, 0, U_LOW, U_HIGH, HOVER)
    with pytest.raises(ConfigError, match="mppi.noise_sigma: expected 4 values"):
        MPPI(net, MPPIConfig(cost=config().cost), COST, 1, U_LOW, U_HIGH, HOVER)
    with pytest.raises(
        ConfigError, match="mppi.w_velocity: missing; expected the cost weights w_position, w_attitude, w_velocity"
    ):
        MPPI(
            net,
            MPPIConfig(noise_sigma=SIGMA, cost={"w_position": 1.0, "w_attitude": 1.0}),
            COST,
            1,
            U_LOW,
            U_HIGH,
            HOVER,
        )
    from wpcanode.core.config import from_dict

    with pytest.raises(ValueError, match="lambda_ = 0.0: expected a positive number"):
        from_dict(MPPIConfig, {"lambda_": 0.0}, "mppi")
    with pytest.raises(ValueError, match=r"ess_scale = -0.1: expected a number >= 0"):
        from_dict(MPPIConfig, {"ess_scale": -0.1}, "mppi")
    with pytest.raises(ValueError, match=r"ess_exponent = 1.5: expected a number in \[0, 1\]"):
        from_dict(MPPIConfig, {"ess_exponent": 1.5}, "mppi")
    with pytest.raises(ValueError, match=r"discount = 0.0: expected a number in \(0, 1\], 0 excluded"):
        from_dict(MPPIConfig, {"discount": 0.0}, "mppi")
    # the discount applies from discount_horizon steps on: the kernels' weight row and the torch reference see 1 below
    terms = ("position",)
    for horizon, expected in ((20, 1.0), (30, 0.9), (40, 0.9)):
        c = from_dict(
            MPPIConfig, {"discount": 0.9, "discount_horizon": 30, "horizon": horizon, "cost": {"position": 1.0}}, "mppi"
        )
        assert c.step_discount() == expected
        assert c.weight_row(terms)[cost_kernels.COST_DISCOUNT] == np.float32(expected)
    # per rollout step of 2 control steps: the look-ahead in control steps decides, the discount per step squared,
    # each step's cost weighs 2, the action rate per control step
    c = from_dict(MPPIConfig, {"discount": 0.9, "discount_horizon": 30, "horizon": 15, "w_action_rate": 0.4,
                               "cost": {"position": 1.0}}, "mppi")  # fmt: skip
    row = c.weight_row(terms, 2.0)
    assert c.step_discount(2.0) == pytest.approx(0.81) and row[cost_kernels.COST_DISCOUNT] == np.float32(0.81)
    assert row[cost_kernels.COST_STEP_TIME] == 2.0 and row[cost_kernels.COST_ACTION_RATE] == np.float32(0.1)
    assert c.step_discount(1.0) == 1.0  # 15 control steps: below discount_horizon


@pytest.mark.parametrize(
    "wind,foresight,stride,hold",
    [
        ("constant:0.8", False, 1, "zero"),
        ("fan", True, 1, "zero"),
        ("fan", True, 3, "zero"),
        ("fan", True, 3, "linear"),
    ],
)
def test_oracle_rollout_costs_match_stepping_the_world(scene, device, wind, foresight, stride, hold):
    """The oracle's fused rollout against flying copies of the world with the same clamped actions
    and computing the same cost in numpy: a constant wind held, and the fan's field (turbulence included)
    along the horizon with ``winds.oracle_foresight`` (each copy's world then meets the same wind); at a planner step
    of ``stride`` control steps each action held that long (or ramping to the next step's: a linear hold, the action
    terms on the step's mean action), the cost at the step's end (x stride, the discount per control step, the action
    rate per control step)."""
    from conftest import hover_rows

    from wpcanode.robots.quadrotor.env import QuadrotorEnv
    from wpcanode.robots.quadrotor.oracle import oracle_dynamics

    e, k, h = 2, 3, 6
    scene = dataclasses.replace(scene, winds=dataclasses.replace(scene.winds, oracle_foresight=foresight))
    env = QuadrotorEnv(scene, e, wind=wind, device=device)
    env.reset(0, initial_state=hover_rows(e, positions=[[0.1, -0.2, 0.0], [-0.2, 0.2, 0.2]]))
    env.step(
        env.hover_command() + np.array([1.0, 0.3, -0.2, 0.1], np.float32)
    )  # body rates, motors, integrals non-trivial
    v = scene.vehicle
    cfg = config(
        num_samples=k,
        horizon=h,
        w_velocity=0.5,
        w_action=0.2,
        w_action_rate=0.3,
        terminal_scale=2.0,
        discount=0.8,
        seed=1,
        plan_hold=hold,
    )
    planner = MPPI(
        oracle_dynamics(env),
        cfg,
        ROBOT.stage_cost(ROBOT.layout),
        e,
        v.action_low,
        v.action_high,
        [v.hover_thrust, 0, 0, 0],
        stride=stride,
    )
    ref = np.zeros((e, h, 10), np.float32)
    ref[..., 9] = 1.0
    ref[..., 2] = 0.1
    planner.sample()
    planner.evaluate(env.x, env.x, wp.array(ref, dtype=float, device=device))
    cost = planner.cost.numpy()
    noise, nominal, last = planner.noise.numpy(), planner.nominal.numpy(), planner.last_action.numpy()
    lo, hi, u_ref = np.array(v.action_low), np.array(v.action_high), np.array([v.hover_thrust, 0, 0, 0])
    scale = 2 / (hi - lo)
    for s in range(k):
        copy = QuadrotorEnv(scene, e, wind=wind, device=device)
        copy.reset(0, initial_state=env.x.numpy())
        for name in ("motor_speed", "rate_integral", "privileged", "seed", "step_count", "wind_draw"):
            getattr(copy, name).assign(getattr(env, name).numpy())
        total, u_prev = np.zeros(e), last.copy()
        for step in range(h):
            u = np.clip(nominal[:, step] + noise[:, s, step], lo, hi).astype(np.float32)
            u_next = np.clip(nominal[:, step + 1] + noise[:, s, step + 1], lo, hi) if step + 1 < h else u
            u_next = u_next if hold == "linear" else u
            for j in range(stride):
                copy.step((u + j / stride * (u_next - u)).astype(np.float32))
            u = u + (stride - 1) / (2 * stride) * (u_next - u)  # the step's mean action: its action terms
            x = copy.x.numpy()
            w = cfg.cost
            c = w["w_position"] * np.sum((x[:, :3] - ref[:, step, :3]) ** 2, 1) + w["w_attitude"] * (
                1 - np.sum(x[:, 6:10] * ref[:, step, 6:], 1) ** 2
            )
            c += w["w_velocity"] * np.sum(x[:, 3:6] ** 2, 1)
            c += cfg.w_action_rate / stride**2 * np.sum(((u - u_prev) * scale) ** 2, 1) + cfg.w_action * np.sum(
                ((u - u_ref) * scale) ** 2, 1
            )
            total += stride * c * cfg.discount ** (stride * step) * (1 + cfg.terminal_scale if step == h - 1 else 1)
            u_prev = u
        np.testing.assert_allclose(cost[:, s], total, rtol=1e-4)
