"""Task references generated on the device: starts, and the circle's derivatives."""

import numpy as np
import warp as wp

from wpcanode.robots.quadrotor.tasks import Task, vertex_starts


def test_vertex_starts(scene):
    s = vertex_starts(scene)
    assert s.shape == (8, 3) and len({tuple(r) for r in s}) == 8
    np.testing.assert_allclose(np.abs(s - np.array(scene.task.centre)), scene.task.box_half_size)


def test_circle_reference_and_its_derivatives(scene, device):
    task = Task(scene, "circle", 1, device)
    dt = scene.simulation.dt
    rows = []
    for k in range(0, 101):
        steps = wp.array([k], dtype=wp.int32, device=device)
        task.write_reference(steps)
        rows.append(task.reference.numpy()[0].copy())
    r = np.array(rows)
    c, rad = np.array(scene.task.centre), scene.task.circle_radius
    np.testing.assert_allclose(np.linalg.norm(r[:, :3] - c, axis=1), rad, rtol=1e-6)
    np.testing.assert_allclose(r[0, :3], c + [rad, 0, 0], atol=1e-6)
    # central differences of p, v, a give v, a, jerk
    for lo, hi in ((0, 3), (3, 6), (6, 9)):
        fd = (r[2:, lo:hi] - r[:-2, lo:hi]) / (2 * dt)
        np.testing.assert_allclose(fd, r[1:-1, lo + 3 : hi + 3], atol=2e-3 * np.abs(r[:, lo + 3 : hi + 3]).max())
    goal = Task(scene, "goal", 1, device)
    goal.write_reference(wp.array([37], dtype=wp.int32, device=device))
    np.testing.assert_allclose(goal.reference.numpy()[0], [*c, *np.zeros(9)])


def test_an_episode_above_the_failure_line_counts_as_failed(scene):
    """The paper's failure line (final RMSE above 0.2 m): with the line at 2 cm, the PID's goal
    episodes in wind (i) (about 2.2 cm, all inside the arena) fail by it alone, and the mean still
    covers them (said in the JSON)."""
    from dataclasses import replace

    from wpcanode.evaluate import evaluate

    strict = replace(scene, task=replace(scene.task, failure_rmse=0.02))
    r, _ = evaluate(strict, "goal", "sinusoid", "pid", device="cpu")
    above = [v > 0.02 for v in r["rmse_episode_m"]]
    assert 0 < sum(above) and r["failed_episodes"] == sum(above) == r["failed_by"]["rmse > 0.02"]
    assert r["failed_by"]["status"] == 0 and r["failure_limits"] == [{"metric": "rmse", "side": ">", "value_m": 0.02}]
    assert r["mean_includes_failed"] and abs(r["rmse_mean_m"] - np.mean(r["rmse_episode_m"])) < 1e-12
    default, _ = evaluate(scene, "goal", "sinusoid", "pid", device="cpu")
    assert default["failed_episodes"] == 0 and default["failure_limits"][0]["value_m"] == 0.2
