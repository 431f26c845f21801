"""kernels/actions.py: the random actions of data collection and online learning, for any number of
action components (collect --policy random | mppi-oracle, eval --online)."""

import numpy as np
import pytest
import warp as wp
from wpcanode.kernels import actions as action_kernels

N = 10000


def arrays(nu):
    low = np.linspace(-1.0, 0.0, nu).astype(np.float32)
    high = low + np.linspace(1.0, 3.0, nu).astype(np.float32)
    seeds = wp.array(np.arange(N, dtype=np.int32) * 7919 + 1, dtype=wp.int32, device="cpu")
    return low, high, wp.array(low, dtype=float, device="cpu"), wp.array(high, dtype=float, device="cpu"), seeds


@pytest.mark.parametrize("nu", [2, 3, 4])
def test_uniform_actions_fill_the_box(nu):
    low, high, lo, hi, seeds = arrays(nu)
    out = wp.zeros((N, nu), dtype=float, device="cpu")
    wp.launch(action_kernels.uniform_random_actions, dim=N, inputs=[lo, hi, seeds, 5], outputs=[out], device="cpu")
    a = out.numpy()
    assert np.all(a >= low) and np.all(a <= high)
    np.testing.assert_allclose(a.mean(0), 0.5 * (low + high), atol=0.02 * (high - low).max())
    np.testing.assert_allclose(a.std(0), (high - low) / np.sqrt(12), rtol=0.03)  # uniform
    again = wp.zeros_like(out)
    wp.launch(action_kernels.uniform_random_actions, dim=N, inputs=[lo, hi, seeds, 5], outputs=[again], device="cpu")
    np.testing.assert_array_equal(again.numpy(), a)  # the same stream: the same draw (held actions)


@pytest.mark.parametrize("nu", [2, 4])
def test_epsilon_action(nu):
    low, high, lo, hi, seeds = arrays(nu)
    planned = wp.array(np.full((N, nu), 0.25, np.float32), dtype=float, device="cpu")

    def draw(epsilon):
        out = wp.zeros((N, nu), dtype=float, device="cpu")
        wp.launch(
            action_kernels.epsilon_policy_actions,
            dim=N,
            inputs=[lo, hi, epsilon, seeds, 3, planned],
            outputs=[out],
            device="cpu",
        )
        a = out.numpy().copy()
        return a, (a != np.clip(0.25, low, high)).any(1)

    a, explored = draw(0.2)
    assert abs(explored.mean() - 0.2) < 0.02
    np.testing.assert_array_equal(
        a[~explored], np.broadcast_to(np.clip(0.25, low, high), a[~explored].shape)
    )  # the policy's, clamped
    assert np.all(a >= low) and np.all(a <= high)
    assert draw(0.0)[1].sum() == 0 and draw(1.0)[1].mean() > 0.99
