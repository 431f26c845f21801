"""The rolling robot's device code: the batched world on its friction floor (world.py), the tasks'
references and metrics, the MPPI state cost (the paper's J1 and J2) and the oracle rollouts."""
