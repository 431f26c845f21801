"""The context fitted through f and g (planning/context_fit.py, mppi.latent_estimate = fit): on transitions the
shipped models themselves generate it recovers the context they were made with, after a change inside the history it
answers from the transitions since (the short window chosen), its Gauss-Newton estimate is the minimum a dense grid
search of the same objective finds, it holds the components that never varied in training, and in the loop it
follows a real step of the pushing robot's weight faster than the adaptive module."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch
import warp as wp

from wpcanode.core.config import ConfigError, from_dict
from wpcanode.evaluate import make_controller
from wpcanode.planning.context_fit import ContextFit, fit_windows, varied_context
from wpcanode.planning.mppi import MPPIConfig
from wpcanode.robot import get_robot

TOOL = Path(__file__).resolve().parents[2] / "tools" / "context_fit_cost.py"
spec = importlib.util.spec_from_file_location("context_fit_cost", TOOL)
cost = importlib.util.module_from_spec(spec)
spec.loader.exec_module(cost)
shipped, flown = cost.shipped, cost.model_history  # the shipped models and histories they make themselves


def fitted(model, history, x, gamma=2.5, calls=3, order=0):
    fit = ContextFit(model, history.shape[0], gamma, "cpu", order)
    fit.seen = history.shape[1]
    for _ in range(calls):  # a few control steps on the same history: the Gauss-Newton iterations converge
        z = fit.fit(history, x)
    return fit, z


def test_the_windows_double_up_to_the_history():
    assert fit_windows(50) == [2, 4, 8, 16, 32, 50]
    assert fit_windows(16) == [2, 4, 8, 16] and fit_windows(8) == [2, 4, 8] and fit_windows(2) == [2]


@pytest.mark.parametrize("robot", ["push", "sphero", "quadrotor"])
def test_it_recovers_the_context_the_model_made_the_transitions_with(robot):
    model = shipped(robot)
    dims = varied_context(model)
    m, worlds = model.config.history, 6
    e = model.e_mean.repeat(worlds, 1)
    e[:, dims] += model.e_std[dims] * torch.linspace(-1.5, 1.5, worlds)[:, None]
    history, x = flown(model, e[:, None].expand(-1, m, -1))
    fit, z = fitted(model, history, x)
    got = model.e_mean + model.e_std * fit.estimate()
    assert torch.allclose(got[:, dims], e[:, dims], atol=0.02 * float(model.e_std[dims].min())), (got, e)
    assert torch.allclose(z, model.encode(e), atol=1e-3)
    assert (fit.window == len(fit.windows) - 1).all()  # one context throughout: the longest window


def test_after_a_change_it_answers_from_the_transitions_since():
    model = shipped("quadrotor")  # M = 50; the wind along x is the trained component
    dims = varied_context(model)
    m = model.config.history
    before, after = model.e_mean.clone(), model.e_mean.clone()
    before[dims], after[dims] = -0.8, 0.8
    for since in (4, 8, 12):
        e_rows = torch.stack([before if i < m - since else after for i in range(m)])[None]
        history, x = flown(model, e_rows, seed=since, noise=0.02)
        fit, z = fitted(model, history, x)
        got = float(model.e_mean[dims[0]] + model.e_std[dims[0]] * fit.estimate()[0, dims[0]])
        assert abs(got - 0.8) < 0.1, (since, got)  # the new wind, not an average with the old
        assert fit.windows[int(fit.window[0])] <= since  # a window inside the new context
    # the same history through h: the module still averages the old wind in
    frac = (model.adapt(history, x) - model.encode(before[None])).norm() / (
        model.encode(after[None]) - model.encode(before[None])
    ).norm()
    assert float(frac) < 0.8


def test_a_context_linear_in_time_is_recovered_at_its_latest_value_by_the_first_order_fit():
    """A wind ramping over the whole history: the level-and-slope fit (latent_fit_order = 1) gives its value at the
    latest transition; the level-only fit over the same windows lags behind it."""
    model = shipped("quadrotor")
    (d,) = varied_context(model)
    m = model.config.history
    ramp = torch.linspace(-0.6, 0.9, m)  # N along x, one value per transition, the last 0.9
    e_rows = model.e_mean.repeat(1, m, 1)
    e_rows[0, :, d] = ramp
    history, x = flown(model, e_rows, seed=5)
    got = {}
    for order in (0, 1):
        fit, _ = fitted(model, history, x, gamma=1e6, calls=4, order=order)  # gamma huge: the longest window
        assert fit.windows[int(fit.window[0])] == m
        got[order] = float(model.e_mean[d] + model.e_std[d] * fit.estimate()[0, d])
    assert abs(got[1] - 0.9) < 0.03, got
    assert abs(got[0] - float(ramp.mean())) < 0.05 and got[0] < 0.5, got  # the window's mean: lagging by M / 2


def test_the_handover_gives_h_until_a_detected_change_and_the_fit_for_m_steps_after():
    """mppi.latent_estimate = handover: in one wind h's z at every call (the rule keeps the longest window); a history
    whose wind changed 8 transitions ago makes the rule choose a short window, and the fit's z is given from that
    call for at least M calls, and h's again once the new wind has held that long."""
    model = shipped("quadrotor")  # M = 50; windows up to 16
    dims = varied_context(model)
    m = model.config.history
    steady, changed = model.e_mean.clone(), model.e_mean.clone()
    steady[dims], changed[dims] = -0.8, 0.8
    history, x = flown(model, steady[None, None].expand(1, m, -1), seed=1, noise=0.02)
    e_rows = torch.stack([steady if i < m - 8 else changed for i in range(m)])[None]
    history_changed, x_changed = flown(model, e_rows, seed=1, noise=0.02)
    history_new, x_new = flown(model, changed[None, None].expand(1, m, -1), seed=2, noise=0.02)
    fit = ContextFit(model, 1, 2.5, "cpu", 0, 16)
    z_h = wp.from_torch(model.encode(steady[None]) + 0.05)  # h's z: anything the fit would not give

    def fit_given(history, x):
        z_fit = wp.from_torch(fit.fit(history, x).contiguous())
        return torch.equal(wp.to_torch(fit.handover(z_h, z_fit)), wp.to_torch(z_fit))

    assert fit.handover(z_h, z_h) is z_h  # nothing seen: h's z
    for _ in range(m):
        fit.pushed()
    assert not any(fit_given(history, x) for _ in range(10))  # one wind: h's z
    assert (fit.window == len(fit.windows) - 1).all()  # the longest window, no change detected
    given = [fit_given(history_changed, x_changed) for _ in range(3)]
    assert fit.windows[int(fit.window[0])] <= 8 and given[-1]  # the change seen (within the Gauss-Newton steps)
    given += [fit_given(history_new, x_new) for _ in range(m + 5)]  # the new wind settled: no change detected
    first, last = given.index(True), len(given) - 1 - given[::-1].index(True)
    assert all(given[first : last + 1]) and last - first + 1 >= m and not any(given[last + 1 :]), given


def test_the_gauss_newton_estimate_is_the_minimum_of_the_objective():
    """Against a plain dense grid search of the same sum of squared one-step residuals (noisy transitions, where
    the minimum is not the generating context)."""
    model = shipped("push")
    (d,) = varied_context(model)
    m = model.config.history
    e = model.e_mean.clone()
    e[d] += 0.7 * model.e_std[d]
    history, x = flown(model, e[None, None].expand(1, m, -1), seed=3, noise=0.3)
    fit, _ = fitted(model, history, x, calls=6)
    nx = model.nx
    states = torch.cat([history[..., :nx], x[:, None]], dim=1)[0]
    grid = model.e_mean[d] + model.e_std[d] * torch.linspace(-3, 3, 6001)
    es = model.e_mean.repeat(len(grid), 1)
    es[:, d] = grid
    objective = torch.zeros(len(grid))
    with torch.no_grad():
        for i in range(m):
            pred = model.step(
                states[i].expand(len(grid), -1), history[0, i, nx:].expand(len(grid), -1), model.encode(es)
            )
            objective += (((pred - states[i + 1]) / model.delta_std) ** 2).sum(-1)
    best = float(grid[objective.argmin()])
    got = float(model.e_mean[d] + model.e_std[d] * fit.params[0, -1, 0])  # the longest window: all M transitions
    assert abs(got - best) < 2e-3 * float(model.e_std[d]), (got, best)


def test_components_that_never_varied_in_training_stay_at_their_value():
    model = shipped("quadrotor")
    assert varied_context(model) == [0]  # the training winds: along x only
    m = model.config.history
    e = model.e_mean.clone()
    e[0] = 0.5
    e[1] = 0.9  # a y wind the model never saw: the fit does not chase it with the untrained direction of g
    history, x = flown(model, e[None, None].expand(1, m, -1))
    fit, _ = fitted(model, history, x)
    assert float(fit.estimate()[0, 1]) == 0.0 and float(fit.estimate()[0, 2]) == 0.0


def test_the_planner_call_on_every_device_is_the_fit(device):
    """``ContextFit.__call__`` on the planner's Warp arrays (zero-copy, torch on Warp's stream on CUDA) gives the
    host fit's z; before any transition it passes h's z through."""
    model = shipped("push")
    m, worlds = model.config.history, 5
    e = model.e_mean.repeat(worlds, 1)
    e[:, 0] += model.e_std[0] * torch.linspace(-1.0, 1.0, worlds)
    history, x = flown(model, e[:, None].expand(-1, m, -1), seed=2, noise=0.05)
    host = ContextFit(model, worlds, 2.5, "cpu")
    host.seen = m
    expected = [host.fit(history, x) for _ in range(3)]
    dev = wp.get_device(device)
    on = model.to("cpu" if dev.is_cpu else f"cuda:{dev.ordinal}")
    fit = ContextFit(on, worlds, 2.5, device)
    z_module = wp.zeros((worlds, model.nz), dtype=float, device=device)
    h_wp, x_wp = wp.from_torch(history.to(on.e_mean.device)), wp.from_torch(x.to(on.e_mean.device))
    assert fit(h_wp, x_wp, z_module) is z_module  # nothing seen yet
    for _ in range(m):
        fit.pushed()
    for want in expected:
        got = wp.to_torch(fit(h_wp, x_wp, z_module)).cpu()
        np.testing.assert_allclose(got.numpy(), want.numpy(), atol=2e-4)
    model.to("cpu")


def test_the_setting_is_checked():
    with pytest.raises(ConfigError, match="^mppi.latent_estimate = 'h': expected module, fit or handover$"):
        from_dict(MPPIConfig, {"latent_estimate": "h"}, "mppi")
    with pytest.raises(ConfigError, match="^mppi.latent_fit_gamma = 0.0: expected a positive number$"):
        from_dict(MPPIConfig, {"latent_fit_gamma": 0.0}, "mppi")


@pytest.mark.parametrize("estimate", ["fit", "handover"])
def test_a_planner_with_the_fit_is_not_captured(estimate):
    from wpcanode.evaluate import evaluate

    robot = get_robot("quadrotor")
    scene = robot.load_scene(
        overrides=["mppi.num_samples=8", "mppi.horizon=3", "mppi.rollouts=warp", f"mppi.latent_estimate={estimate}"]
    )
    match = rf"^--graph: this planner's latent is fitted in torch \(mppi.latent_estimate = {estimate}\)"
    with pytest.raises(ConfigError, match=match):
        evaluate(scene, "goal", "sinusoid", "mppi", device="cpu", model=str(robot.scenes_dir() / "models" / "phase2"),
                 capture=True)  # fmt: skip


def test_in_the_loop_it_follows_the_pushing_weight_faster_than_the_module():
    """The pushing robot's time_varying weight (it moves once, at push 10): a Phase 2 planner flying with each
    estimate (the handover's z the fit's once the change is detected); the steps until z is 90 % of the way from
    g(e_before) to g(e_after)."""
    robot = get_robot("push")
    steps = {}
    for estimate in ("module", "fit", "handover"):
        scene = robot.load_scene(overrides=["mppi.num_samples=32", f"mppi.latent_estimate={estimate}"])
        task = robot.make_task(scene, "goal", 1, "cpu")
        n = task.starts_per_seed
        env = robot.make_env(scene, n, context="time_varying", device="cpu")
        task = robot.make_task(scene, "goal", n, env.device)
        ctrl = make_controller("mppi", env, task, str(robot.scenes_dir() / "models" / "phase2"))
        assert estimate == "module" or not ctrl.capturable  # torch on the planner's device: not in a Warp graph
        env.reset(0, initial_state=task.episode_starts(1, 0))
        task.reset()
        ctrl.reset()
        zs, es = [], []
        for _ in range(env.max_steps):
            task.write_reference(env.step_count)
            action = ctrl()
            zs.append(wp.to_torch(ctrl.z).clone())
            es.append(wp.to_torch(env.privileged).clone())
            env.step(action)
        z, e = torch.stack(zs, 1), torch.stack(es, 1)  # (E, T, .)
        g = ctrl.model.encode(e)
        reached = []
        for w in range(n):
            k = int(torch.nonzero((e[w, 1:] - e[w, :-1]).abs().sum(-1) > 1e-4)[0]) + 1
            step = g[w, k] - g[w, k - 1]
            f = (z[w, k:] - g[w, k - 1]) @ step / (step @ step)
            reached.append(int(torch.nonzero(f >= 0.9)[0]) if (f >= 0.9).any() else len(f))
        steps[estimate] = float(np.median(reached))
    assert steps["fit"] <= steps["module"] / 2 and steps["handover"] <= steps["module"] / 2, steps
