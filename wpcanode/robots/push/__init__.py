"""Planar pushing (the paper's section VI manipulator platform): a box with a hidden internal weight
pushed quasi-statically by a position-controlled pusher, thousands of mujoco-warp worlds with per-world
centres of mass; the paper's five centre-of-mass conditions, goal reaching with and without an
obstacle, MuJoCo C as the reference and the benchmark baseline. Importing it imports mujoco_warp only
when an env is made."""

from .env import PushEnv, states
from .robot import ROBOT, PushRobot
from .scene import PushScene, load_scene
from .tasks import Task

__all__ = ["ROBOT", "PushEnv", "PushRobot", "PushScene", "Task", "load_scene", "states"]
