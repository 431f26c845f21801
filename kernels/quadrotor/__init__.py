"""The quadrotor's device code: the batched world (world.py), winds, tasks, the cascaded PID, the
MPPI state cost and the oracle rollouts, and the Newton reference's wrench."""
