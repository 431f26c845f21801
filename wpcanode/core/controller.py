"""The controller contract: what evaluate, online learning, the bench and the demo use of a controller.
A controller is built as ``cls(env, task, checkpoint)`` for the env's E worlds and called once per
control step for the action (E, nu), a device array; the robot's reference controllers
(Robot.control.reference_controllers), the generic planners (wpcanode.planning.controllers) and the exported
policies (wpcanode.rl.controller) all derive from it. Online learning takes a learned planner
(planning.controllers.LearnedMPPI), which adds ``planned()`` (the state and latent it planned from) and
``set_exploration(explore)`` to this contract."""

from __future__ import annotations

from abc import ABC, abstractmethod

import warp as wp


class Controller(ABC):
    """``name``: its --controller name; ``capturable``: the call is Warp launches only, so a captured
    graph can replay it (evaluate --graph); ``capture_refusal``: why not, where it is not (evaluate's one line)."""

    name = ""
    capturable = True
    capture_refusal = "this controller's call is host or torch work, not Warp launches only"

    @abstractmethod
    def reset(self) -> None:
        """After the env's reset: a new episode (histories, integrators, warm starts)."""

    @abstractmethod
    def __call__(self) -> wp.array:
        """The action (E, nu) for the env's current state and the task's reference (written before)."""

    def witness(self, action: wp.array) -> None:  # noqa: B027 (a hook: most controllers keep no history)
        """Another controller acted (evaluate's pre-roll): a controller with a history of its own
        actions takes ``action`` into it; by default there is nothing to follow."""
