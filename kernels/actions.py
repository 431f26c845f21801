"""Random actions for data collection and online learning, for any number of action components:
uniform in [low, high], or an epsilon choice between a uniform draw and a policy's action. Each
world draws from its own seed and a ``stream`` index (pass the same stream to hold a draw)."""

import warp as wp

wp.set_module_options({"enable_backward": False})


@wp.kernel
def uniform_random_actions(
    # Model:
    low: wp.array(dtype=float),  # (nu,)
    high: wp.array(dtype=float),
    seed: wp.array(dtype=wp.int32),  # (E,) the worlds' seeds
    stream: int,
    # Data out:
    action_out: wp.array2d(dtype=float),  # (E, nu)
):
    i = wp.tid()
    rng = wp.rand_init(seed[i], stream)
    for k in range(action_out.shape[1]):
        action_out[i, k] = low[k] + (high[k] - low[k]) * wp.randf(rng)


@wp.kernel
def epsilon_policy_actions(
    # Model:
    low: wp.array(dtype=float),  # (nu,)
    high: wp.array(dtype=float),
    epsilon: float,
    seed: wp.array(dtype=wp.int32),
    stream: int,
    # Data in:
    policy: wp.array2d(dtype=float),  # (E, nu): the policy's actions
    # Data out:
    action_out: wp.array2d(dtype=float),
):
    """With probability epsilon a uniform action in [low, high], else the policy's clamped to it."""
    i = wp.tid()
    rng = wp.rand_init(seed[i], stream)
    explore = wp.randf(rng) < epsilon
    for k in range(action_out.shape[1]):
        r = low[k] + (high[k] - low[k]) * wp.randf(rng)
        action_out[i, k] = wp.where(explore, r, wp.clamp(policy[i, k], low[k], high[k]))
