"""Fixed-step integrators for x_dot = f(x) over one control step with the action held (zero-order
hold). The one definition used by training, evaluation and the reference checks.

``f`` takes and returns tensors of the state's shape; the action and latent are closed over.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

Derivative = Callable[[torch.Tensor], torch.Tensor]


def euler(f: Derivative, x: torch.Tensor, dt: float) -> torch.Tensor:
    return x + dt * f(x)


def midpoint(f: Derivative, x: torch.Tensor, dt: float) -> torch.Tensor:
    return x + dt * f(x + 0.5 * dt * f(x))


def rk4(f: Derivative, x: torch.Tensor, dt: float) -> torch.Tensor:
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


INTEGRATORS = {"euler": euler, "midpoint": midpoint, "rk4": rk4}
ORDER = {"euler": 1, "midpoint": 2, "rk4": 4}
