"""The rolling robot (the paper's section VI mobile robot, a Sphero BOLT): a batched planar rolling
body with a hidden low-level speed and heading controller, an overhead camera at 60 fps, control at
15 Hz, on a pool table with high-friction cloth and low-friction paper patches in two layouts; its
tasks (goal reaching, circle and triangle tracking), the oracle MPPI, a plain torch reference and USD."""

from .env import SpheroEnv, states
from .robot import ROBOT, SpheroRobot
from .scene import SpheroScene, load_scene
from .tasks import Task

__all__ = ["ROBOT", "SpheroEnv", "SpheroRobot", "SpheroScene", "Task", "load_scene", "states"]
