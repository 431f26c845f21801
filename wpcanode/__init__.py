"""wpcanode: Warp GPU-kernel simulation and planning for context-aware Neural ODE dynamics."""

__version__ = "0.1.0"
