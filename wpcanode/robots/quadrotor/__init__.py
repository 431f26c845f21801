"""The quadrotor (the paper's section V): a batched 6-DOF world with its rate loop and motors, the
paper's winds and tasks, the cascaded PID reference, the oracle MPPI, references in plain torch and
Newton, USD export, and the PX4 offboard bridge with a PX4-like simulated vehicle (px4/)."""

from .env import QuadrotorEnv, rest_states
from .robot import ROBOT, QuadrotorRobot
from .scene import QuadrotorScene, VehicleConfig, load_scene, load_vehicle
from .tasks import Task

__all__ = [
    "ROBOT",
    "QuadrotorEnv",
    "QuadrotorRobot",
    "QuadrotorScene",
    "Task",
    "VehicleConfig",
    "load_scene",
    "load_vehicle",
    "rest_states",
]
