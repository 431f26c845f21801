"""The history latent's lead (warp_dynamics.LatentLead, mppi.latent_lead): z~_k + (L / S)(z~_k - z~_{k-S})
once z~_{k-S} came from a full history, against the formula in numpy; in the Phase 2 planner after a
witnessed pre-roll; replayed from a CUDA graph as eagerly; bad settings as one-line errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import warp as wp

from wpcanode.core.config import ConfigError
from wpcanode.planning.warp_dynamics import LatentLead

PHASE2 = str(Path(__file__).parents[2] / "scenes" / "quadrotor" / "models" / "phase2")


def reference(zs: np.ndarray, ahead: int, window: int, history: int, witnessed: int) -> np.ndarray:
    """The formula, call by call: call k saw witnessed + k transitions pushed before it."""
    out = zs.copy()
    for k in range(len(zs)):
        if k >= window and witnessed + k - window >= history:
            out[k] = zs[k] + ahead / window * (zs[k] - zs[k - window])
    return out


def fly(lead: LatentLead, zs: np.ndarray, witnessed: int, device, rates: list | None = None) -> np.ndarray:
    """The led latents of the calls (and into ``rates`` the trends per step it reports)."""
    lead.reset()
    for _ in range(witnessed):
        lead.pushed(call=False)
    z = wp.zeros(zs.shape[1:], dtype=float, device=device)
    out = []
    for row in zs:
        z.assign(row)
        out.append(lead.lead(z).numpy().copy())
        if rates is not None:
            rates.append(lead.rate.numpy().copy())
        lead.pushed(call=True)
    return np.stack(out)


@pytest.mark.parametrize("ahead,window,history,witnessed", [(20, 10, 4, 0), (6, 3, 4, 2), (5, 1, 2, 7)])
def test_lead_follows_the_formula(ahead, window, history, witnessed, device):
    rng = np.random.default_rng(ahead + window)
    zs = rng.normal(size=(30, 5, 2)).astype(np.float32)  # 30 calls, 5 environments, nz = 2
    lead = LatentLead(ahead, window, history, 5, 2, device)
    rates: list = []
    got = fly(lead, zs, witnessed, device, rates)
    want = reference(zs, ahead, window, history, witnessed)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    # the trend per step along the horizon (mppi.latent_lead_horizon): (z~_k - z~_{k-S}) / S where led, 0 before
    np.testing.assert_allclose(np.stack(rates), (want - zs) / ahead, rtol=1e-5, atol=1e-6)
    assert np.abs(got - zs).max() > 0.1  # the lead acted
    start = max(window, window + history - witnessed)
    np.testing.assert_array_equal(got[:start], zs[:start])  # not before z~_{k-S} had a full history
    np.testing.assert_allclose(fly(lead, zs, witnessed, device), want, rtol=1e-6, atol=1e-6)  # reset: no stale ring


def test_lead_replays_from_a_graph_as_eagerly(device):
    if not wp.get_device(device).is_cuda:
        pytest.skip("graph capture needs CUDA")
    zs = np.random.default_rng(0).normal(size=(25, 3, 4)).astype(np.float32)
    lead = LatentLead(20, 10, 2, 3, 4, device)
    z = wp.zeros((3, 4), dtype=float, device=device)
    with wp.ScopedCapture(device=device) as cap:
        lead.lead(z)
        lead.pushed(call=True)
    lead.reset()
    got = []
    for row in zs:
        z.assign(row)
        wp.capture_launch(cap.graph)
        got.append(lead.out.numpy().copy())
    np.testing.assert_allclose(np.stack(got), fly(lead, zs, 0, device), rtol=0, atol=0)


@pytest.mark.parametrize("along", [0, 4])
def test_phase2_planner_leads_its_estimate_after_a_pre_roll(along):
    """The planner's z is the lead of its own z~ sequence, the witnessed pre-roll counted as history;
    with mppi.latent_lead_horizon the trend goes to the rollouts (planner.z_rate for that many steps)."""
    from wpcanode.evaluate import make_controller
    from wpcanode.robot import get_robot
    from wpcanode.robots.quadrotor.scene import load_scene

    robot = get_robot("quadrotor")
    sc = load_scene(  # a lead, and a cheap planner
        overrides=[
            "mppi.num_samples=16",
            "mppi.horizon=5",
            "mppi.latent_lead=6",
            "mppi.latent_lead_window=3",
            f"mppi.latent_lead_horizon={along}",
        ]
    )
    env = robot.make_env(sc, 8, context="sinusoid", device="cpu")
    task = robot.make_task(sc, "circle", 8, "cpu")
    ctrl = make_controller("mppi", env, task, PHASE2)
    raw, adapt = [], ctrl.adaptive.adapt

    def recorded(history, x):  # z~_k, as the lead receives it
        z = adapt(history, x)
        raw.append(z.numpy().copy())
        return z

    ctrl.adaptive.adapt = recorded
    starts = task.episode_starts(1, 0)
    env.reset(0, initial_state=starts)
    ctrl.reset()
    m, witnessed = ctrl.model.config.history, ctrl.model.config.history - 2
    hold = robot.control.hold_controller(env, starts)
    for _ in range(witnessed):
        u = hold()
        ctrl.witness(u)
        env.step(u)
    planned, rates = [], []
    for _ in range(8):
        task.write_reference(env.step_count)
        env.step(ctrl())
        planned.append(ctrl.z.numpy().copy())
        assert ctrl.planner.z_steps == along and (ctrl.planner.z_rate is ctrl.lead.rate) == bool(along)
        rates.append(ctrl.lead.rate.numpy().copy())
    want = reference(np.stack(raw), 6, 3, m, witnessed)
    np.testing.assert_allclose(np.stack(planned), want, rtol=1e-5, atol=1e-6)
    assert np.abs(np.stack(planned) - np.stack(raw)).max() > 1e-4
    np.testing.assert_allclose(np.stack(rates), (want - np.stack(raw)) / 6, rtol=1e-4, atol=1e-6)


def test_bad_lead_settings_are_one_line_errors():
    from wpcanode.robots.quadrotor.scene import load_scene

    with pytest.raises(ConfigError, match=r"latent lead -1 over 10 steps: expected L >= 0 and S >= 1"):
        LatentLead(-1, 10, 4, 2, 2, "cpu")
    for key, value in (("latent_lead", "-3"), ("latent_lead_window", "0"), ("latent_lead_horizon", "-1")):
        with pytest.raises(ConfigError, match=rf"mppi\.{key}") as err:
            load_scene(overrides=[f"mppi.{key}={value}"])
        assert "\n" not in str(err.value)
