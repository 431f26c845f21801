"""Per-world status bits, one int per world, shared by every robot's world kernels."""

import warp as wp

STATUS_TERMINATED = wp.constant(1)  # the world is frozen until its next reset
STATUS_TIME_LIMIT = wp.constant(2)
STATUS_OUT_OF_BOUNDS = wp.constant(4)
STATUS_NONFINITE_STATE = wp.constant(8)  # the step would have produced NaN/inf: state held
STATUS_NONFINITE_ACTION = wp.constant(16)  # a command had NaN/inf: the last valid one was held
STATUS_ACTION_CLAMPED = wp.constant(32)  # a command was outside the action bounds and was clamped

FAILED = int(STATUS_OUT_OF_BOUNDS) | int(STATUS_NONFINITE_STATE)  # an episode with either bit failed
