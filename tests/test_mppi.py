"""MPPI with fused NODE rollouts against the same step in plain torch, given the same noise."""

import numpy as np
import pytest
import torch
import warp as wp

from wpcanode.config import ConfigError
from wpcanode.models import ContextDynamics, Layout, ModelConfig
from wpcanode.mppi import MPPI, MPPIConfig, mppi_step_torch
from wpcanode.warp_dynamics import WarpStateNet

QUAD = Layout(("px", "py", "pz", "vx", "vy", "vz", "qx", "qy", "qz", "qw"), ("thrust", "wx", "wy", "wz"),
              ("wind_fx", "wind_fy", "wind_fz"), quaternion=(6, 10), position=(0, 3))
U_LOW, U_HIGH, HOVER = [0.0, -10.0, -10.0, -3.0], [24.0, 10.0, 10.0, 3.0], [9.81, 0.0, 0.0, 0.0]


def small_model(integrator="euler"):
    torch.manual_seed(0)
    model = ContextDynamics(ModelConfig(hidden=(32, 32), latent_dim=4, integrator=integrator, history=24), QUAD, 0.02)
    with torch.no_grad():
        model.u_mean.copy_(torch.tensor([9.81, 0, 0, 0]))
        model.u_std.copy_(torch.tensor([3.0, 2.0, 2.0, 1.0]))
        model.out_std.mul_(0.5)
    return model


@pytest.mark.parametrize("integrator", ["euler", "rk4"])
def test_warp_mppi_matches_torch_with_the_same_noise(integrator, device):
    model = small_model(integrator)
    cfg = MPPIConfig(num_samples=64, horizon=8, lambda_=0.5, w_velocity=0.3, w_action=0.1, w_action_rate=0.2,
                     obstacle_lambda=2.0, obstacle_kappa=5.0, terminal_scale=1.0, seed=3)
    e = 3
    obstacles = np.array([[0.3, 0.0, 0.1, 0.05]], np.float32)
    planner = MPPI(WarpStateNet(model, device), cfg, e, U_LOW, U_HIGH, HOVER, obstacles=obstacles)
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
    action = planner.command(wpa(x), wpa(z), wpa(ref)).numpy()
    noise = torch.tensor(planner.noise.numpy())
    assert noise.abs().max() > 0 and abs(float(noise[..., 1].std()) - 0.7) < 0.1
    d = torch.float64
    with torch.no_grad():
        ref_action, ref_nominal, ref_cost = mppi_step_torch(
            model.double(), cfg, x.to(d), z.to(d), nominal0.to(d), last0.to(d), noise.to(d), ref.to(d),
            torch.tensor(U_LOW, dtype=d), torch.tensor(U_HIGH, dtype=d), torch.tensor(HOVER, dtype=d), torch.tensor(obstacles, dtype=d))
    np.testing.assert_allclose(planner.cost.numpy(), ref_cost.numpy(), rtol=1e-4)
    np.testing.assert_allclose(action, ref_action.numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(planner.nominal.numpy(), ref_nominal.numpy(), rtol=1e-4, atol=1e-4)


def test_noise_is_fresh_on_every_call_and_reproducible(device):
    model = small_model()
    cfg = MPPIConfig(num_samples=16, horizon=4, seed=9)
    draws = []
    for _ in range(2):
        planner = MPPI(WarpStateNet(model, device), cfg, 2, U_LOW, U_HIGH, HOVER)
        planner.sample()
        first = planner.noise.numpy().copy()
        planner.sample()
        draws.append((first, planner.noise.numpy().copy()))
    assert not np.allclose(draws[0][0], draws[0][1])
    np.testing.assert_array_equal(draws[0][0], draws[1][0])
    np.testing.assert_array_equal(draws[0][1], draws[1][1])


def test_bad_planner_arguments():
    model = small_model()
    net = WarpStateNet(model, "cpu")
    with pytest.raises(ConfigError, match="u_low: expected 4 values"):
        MPPI(net, MPPIConfig(), 1, [0.0], U_HIGH, HOVER)
    with pytest.raises(ConfigError, match="num_envs = 0"):
        MPPI(net, MPPIConfig(), 0, U_LOW, U_HIGH, HOVER)
    with pytest.raises(ValueError, match="lambda_ = 0.0: expected a positive number"):
        from wpcanode.config import from_dict

        from_dict(MPPIConfig, {"lambda_": 0.0}, "mppi")
