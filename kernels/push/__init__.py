"""The pushing robot's device code: the push primitive and the worlds' bookkeeping around
mujoco-warp's step (world.py), the tasks' metrics, the MPPI state cost (the paper's L2 goal cost with
the obstacle barrier) and the oracle rollouts' glue."""
