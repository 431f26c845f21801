"""Device code (Warp kernels and functions), importable as ``wpcanode.kernels``; no torch here.
Generic kernels sit at this level (NODE rollouts, the adaptive module, MPPI, random actions, cost
terms, status bits); each robot's world, cost and oracle sit in ``kernels/<robot>/``."""
