"""wpcanode: Warp GPU-kernel simulation and planning for context-aware Neural ODE dynamics.

The robots are plug-ins (``get_robot("quadrotor")``); the generic engine is in ``wpcanode.learning``
(models, datasets, two-phase training), ``wpcanode.planning`` (MPPI and its controllers) and
``wpcanode.evaluate``. Importing this package loads nothing heavy: Warp, torch and a robot load on use.
"""

__version__ = "0.2.0"
__all__ = ["get_robot", "robot_names"]


def get_robot(name: str | None = None):
    """The registered robot ``name`` (default: the first registered), imported on first use."""
    from .robot import get_robot

    return get_robot(name)


def robot_names() -> list[str]:
    """The registered robots, the default first."""
    from .robot import robot_names

    return robot_names()
