"""Planning for any robot: MPPI with fused rollouts (through a learned model in Warp tile kernels or
torch, or through the robot's true simulator) and the controllers that put it in the loop."""

from .controllers import CONTROLLERS, FixedNODEMPPI, LearnedMPPI, OracleMPPI
from .mppi import MPPI, MPPIConfig, TorchDynamics, mppi_step_torch
from .warp_dynamics import WarpAdaptiveModule, WarpEncoder, WarpStateNet

__all__ = [
    "CONTROLLERS",
    "MPPI",
    "FixedNODEMPPI",
    "LearnedMPPI",
    "MPPIConfig",
    "OracleMPPI",
    "TorchDynamics",
    "WarpAdaptiveModule",
    "WarpEncoder",
    "WarpStateNet",
    "mppi_step_torch",
]
