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
