"""The planner at a longer step than the control step (mppi.plan_dt): the fused kernel of a time-conditioned or a
fixed-dt NODE against its torch twin at several steps, the whole MPPI step against mppi_step_torch (the time-weighted
cost, the per-time discount and noise correlation, the interpolated warm-start shift), the horizon reference at the
planner's step, the control step reproducing today's planner to the bit, and the refusals."""

import numpy as np
import pytest
import torch
import warp as wp
from wpcanode.kernels import costs as cost_kernels

from wpcanode.core.config import ConfigError, from_dict
from wpcanode.evaluate import evaluate
from wpcanode.learning.models import ContextDynamics, ModelConfig
from wpcanode.planning.mppi import MPPI, MPPIConfig, mppi_step_torch, shifted_warm_start
from wpcanode.planning.warp_dynamics import WarpStateNet
from wpcanode.robot import get_robot

ROBOT = get_robot("quadrotor")
QUAD = ROBOT.layout.select(("position", "velocity", "quaternion"))
COST = ROBOT.stage_cost(QUAD)
U_LOW, U_HIGH, HOVER = [0.0, -10.0, -10.0, -3.0], [24.0, 10.0, 10.0, 3.0], [9.81, 0.0, 0.0, 0.0]
MODELS = ROBOT.scenes_dir() / "models"


def model_of(strides, integrator="euler", seed=0):
    torch.manual_seed(seed)
    model = ContextDynamics(
        ModelConfig(hidden=(24, 24), latent_dim=3, integrator=integrator, history=24, strides=strides), QUAD, 0.02
    )
    with torch.no_grad():
        model.u_mean.copy_(torch.tensor([9.81, 0, 0, 0]))
        model.u_std.copy_(torch.tensor([3.0, 2.0, 2.0, 1.0]))
        model.out_std.mul_(0.5)
    return model


def states(n, seed=1):
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, 10, generator=g) * 0.3
    x[:, 6:] = torch.tensor([0.0, 0.0, 0.0, 1.0]) + 0.05 * x[:, 6:]
    x[:, 6:] /= x[:, 6:].norm(dim=1, keepdim=True)
    return x, torch.randn(n, 4, generator=g) + torch.tensor(HOVER), torch.randn(n, 3, generator=g)


@pytest.mark.parametrize("strides,integrator", [((1, 2, 4, 8), "euler"), ((1, 4), "rk4"), ((1,), "rk4")])
def test_the_kernels_step_is_the_torch_models_at_every_stride(strides, integrator, device):
    """WarpStateNet.step over stride x dt (a time-conditioned model told tau = log2 stride) against
    ContextDynamics.step; tau reaches the net (the conditioned model's step differs from its own at tau = 0
    integrated as far)."""
    model = model_of(strides, integrator)
    net = WarpStateNet(model, device)
    x, u, z = states(37)
    arrays = [wp.array(a.numpy(), dtype=float, device=device) for a in (x, u, z)]
    for stride in (1.0, 2.0, 3.0, 8.0):
        with torch.no_grad():
            ref = model.step(x, u, z, stride=stride).numpy()
        out = net.step(*arrays, stride=stride).numpy()
        np.testing.assert_allclose(out, ref, rtol=1e-5, atol=1e-5 * np.abs(ref).max())
    if model.config.time_conditioned:
        with torch.no_grad():
            tau0 = model.renormalise(x + 0.16 * model.network(x, u, z, torch.zeros(37, 1))).numpy()
        assert integrator != "euler" or np.abs(net.step(*arrays, stride=8.0).numpy() - tau0).max() > 1e-3


def planner_case(stride, strides, device, e=3, k=48, h=6, hold="zero"):
    model = model_of(strides, "rk4")
    cfg = MPPIConfig(
        num_samples=k, horizon=h, lambda_=0.5, noise_sigma=(2.45, 0.7, 0.7, 0.7), noise_correlation=0.8,
        cost={"w_position": 5.0, "w_attitude": 0.05, "w_velocity": 0.3}, w_action=0.1, w_action_rate=0.2,
        terminal_scale=1.0, discount=0.9, discount_horizon=8, seed=3, plan_dt=0.02 * stride, plan_hold=hold,
    )  # fmt: skip
    planner = MPPI(WarpStateNet(model, device), cfg, COST, e, U_LOW, U_HIGH, HOVER, stride=cfg.stride(0.02))
    return model, cfg, planner


@pytest.mark.parametrize(
    "stride,strides,hold",
    [(2.0, (1, 2, 4), "zero"), (1.5, (1, 2), "zero"), (4.0, (1,), "zero"), (4.0, (1, 4), "linear")],
)
def test_the_planner_at_a_longer_step_is_the_torch_step(stride, strides, hold, device):
    """One MPPI call at plan_dt = stride x dt against mppi_step_torch in float64 with the same noise: the costs (each
    step's cost x stride, the discount per time, the rate term per control step; with a linear hold each step's mean
    action), the action and the warm start moved 1 / stride of a step (interpolated)."""
    model, cfg, planner = planner_case(stride, strides, device, hold=hold)
    assert planner.ramp == (pytest.approx(3.0 / 8.0) if hold == "linear" else 0.0)
    e, h = 3, cfg.horizon
    assert planner.stride == stride and planner.noise_correlation() == pytest.approx(0.8**stride)
    row = planner.cost_weights.numpy()
    assert row[cost_kernels.COST_STEP_TIME] == np.float32(stride)
    assert row[cost_kernels.COST_DISCOUNT] == np.float32(0.9**stride if h * stride >= 8 else 1.0)
    x, _, z = states(e, seed=5)
    ref = torch.zeros(e, h, 10)
    ref[..., 9], ref[..., 0] = 1.0, 0.2
    g = torch.Generator().manual_seed(7)
    nominal0 = torch.tensor(planner.nominal.numpy()) + 0.3 * torch.randn(e, h, 4, generator=g)
    planner.nominal.assign(nominal0.numpy())
    last0 = torch.tensor(planner.last_action.numpy())
    wpa = lambda t: wp.array(t.numpy().astype(np.float32), dtype=float, device=device)  # noqa: E731
    action = planner.command(wpa(x), wpa(z), wpa(ref)).numpy()
    noise = torch.tensor(planner.noise.numpy())
    d = torch.float64
    with torch.no_grad():
        ref_action, ref_nominal, ref_cost = mppi_step_torch(
            model.double(), cfg, COST.torch, x.to(d), z.to(d), nominal0.to(d), last0.to(d), noise.to(d), ref.to(d),
            *(torch.tensor(v, dtype=d) for v in (U_LOW, U_HIGH, HOVER)), None, None, stride, planner.ramp,
        )  # fmt: skip
        held, _, _ = mppi_step_torch(
            model.double(), cfg, COST.torch, x.to(d), z.to(d), nominal0.to(d), last0.to(d), noise.to(d), ref.to(d),
            *(torch.tensor(v, dtype=d) for v in (U_LOW, U_HIGH, HOVER)),
        )  # fmt: skip
    np.testing.assert_allclose(planner.cost.numpy(), ref_cost.numpy(), rtol=1e-4)
    np.testing.assert_allclose(action, ref_action.numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(planner.nominal.numpy(), ref_nominal.numpy(), rtol=1e-4, atol=1e-4)
    assert np.abs(held.numpy() - ref_action.numpy()).max() > 1e-4  # the step changes the plan


def test_the_stride_is_plan_dt_over_the_control_step():
    assert MPPIConfig(plan_dt=0.06).stride(0.02) == 3.0 and MPPIConfig().stride(0.02) == 1.0
    assert MPPIConfig(plan_dt=0.03).stride(0.02) == pytest.approx(1.5)


def test_the_warm_start_shift_interpolates_and_holds_the_last_step():
    seq = torch.arange(5.0)[None, :, None]  # steps 0 .. 4
    torch.testing.assert_close(shifted_warm_start(seq, 1.0)[0, :, 0], torch.tensor([1.0, 2, 3, 4, 4]))
    torch.testing.assert_close(shifted_warm_start(seq, 0.25)[0, :, 0], torch.tensor([0.25, 1.25, 2.25, 3.25, 4]))
    torch.testing.assert_close(shifted_warm_start(seq, 2.0 / 3.0)[0, :, 0], torch.tensor([2, 5, 8, 11, 12]) / 3.0)


@pytest.mark.parametrize("robot_name,task", [("quadrotor", "circle"), ("sphero", "triangle")])
def test_the_horizon_reference_is_at_the_planners_steps(robot_name, task):
    """The reference at H steps of stride 2 (and 1.5) is the one at 2H (3H/1.5 = 2H) steps of one at the same times."""
    robot = get_robot(robot_name)
    scene = robot.load_scene(None, [])
    tasks = robot.make_task(scene, task, 2, "cpu")
    count = wp.array(np.array([3, 11], np.int32), dtype=wp.int32, device="cpu")
    width = robot.stage_cost(robot.layout.select(robot.model_blocks)).reference_width
    fine = wp.zeros((2, 12, width), dtype=float, device="cpu")
    coarse = wp.zeros((2, 6, width), dtype=float, device="cpu")
    tasks.write_horizon_reference(count, fine)
    tasks.write_horizon_reference(count, coarse, 2.0)
    np.testing.assert_allclose(coarse.numpy(), fine.numpy()[:, 1::2], rtol=1e-6, atol=1e-6)
    assert np.abs(coarse.numpy() - fine.numpy()[:, :6]).max() > 1e-3


def test_the_control_step_is_todays_planner():
    """mppi.plan_dt = the control step runs today's planner: the episodes equal to the bit (Phase 2, its lead on)."""
    scene = ROBOT.load_scene(
        None, ["mppi.num_samples=24", "mppi.horizon=10", "task.duration=0.3", "task.final_window=0.2"]
    )
    same = ROBOT.load_scene(
        None,
        ["mppi.num_samples=24", "mppi.horizon=10", "task.duration=0.3", "task.final_window=0.2", "mppi.plan_dt=0.02"],
    )
    coarse = ROBOT.load_scene(
        None,
        ["mppi.num_samples=24", "mppi.horizon=10", "task.duration=0.3", "task.final_window=0.2", "mppi.plan_dt=0.04"],
    )
    runs = [
        evaluate(s, "circle", "sinusoid", "mppi", device="cpu", record=True, model=str(MODELS / "phase2"))[1].states
        for s in (scene, same, coarse)
    ]
    np.testing.assert_array_equal(runs[0], runs[1])
    assert np.abs(runs[2] - runs[0]).max() > 1e-3


def test_refusals_are_one_line():
    scene = ROBOT.load_scene(None, ["mppi.plan_dt=0.04", "task.duration=0.1", "task.final_window=0.1"])
    odd = ROBOT.load_scene(None, ["mppi.plan_dt=0.03", "task.duration=0.1", "task.final_window=0.1"])
    with pytest.raises(ConfigError, match=r"mppi.plan_dt = 0.03: the oracle planner holds each action for whole"):
        evaluate(odd, "goal", "sinusoid", "mppi-oracle", device="cpu")
    with pytest.raises(ConfigError, match=r"mppi.plan_dt = 0.04: --model .* is a discrete-time mlp model"):
        evaluate(scene, "goal", "sinusoid", "mppi", device="cpu", model=str(MODELS / "mlp-phase1"))
    with pytest.raises(ConfigError, match=r"mppi.latent_lead_horizon = 5 with mppi.plan_dt = 0.04"):
        MPPI(WarpStateNet(model_of((1,)), "cpu"), MPPIConfig(noise_sigma=(1.0,) * 4, latent_lead_horizon=5,
             plan_dt=0.04, cost=COST_WEIGHTS), COST, 1, U_LOW, U_HIGH, HOVER, stride=2.0)  # fmt: skip
    with pytest.raises(ConfigError, match=r"mppi.plan_dt = -0.1: expected a number >= 0"):
        from_dict(MPPIConfig, {"plan_dt": -0.1}, "mppi")


COST_WEIGHTS = {"w_position": 1.0, "w_attitude": 0.0, "w_velocity": 0.0}
