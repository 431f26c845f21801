"""Wind specifications: the CLI string -> the device rows (kind, params) of kernels/winds.py.

Specs: ``none``, ``train`` (constant per episode, uniform in the scene's range), ``train:N`` (the same
range re-drawn every N control steps: in-range winds that change within an episode), ``train-ramp:N``
(the same draws joined linearly: in-range winds that change smoothly), ``constant:F``
(F N along the scene's training direction, or ``constant:Fx,Fy,Fz``), ``sinusoid`` (test wind i),
``fan`` (test wind ii), ``alpha:A`` (the constant A * alpha_unit of the generalisation sweep).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...core.config import ConfigError, float32_safe
from ...kernels.quadrotor import winds as wk
from .scene import WindsConfig

SPEC_FORMS = "none, train, train:N, train-ramp:N, constant:F, constant:Fx,Fy,Fz, sinusoid, fan, alpha:A"


@dataclass(frozen=True)
class WindSpec:
    text: str
    kind: int
    param: tuple[float, ...]  # WIND_PARAM_WIDTH values


def _floats(text: str, spec: str, n: tuple[int, ...]) -> list[float]:
    try:
        values = [float(t) for t in text.split(",")]
    except ValueError:
        values = []
    if len(values) not in n or not all(float32_safe(v) for v in values):
        raise ConfigError(
            f"--wind {spec!r}: expected {' or '.join(f'{k} number(s)' for k in n)} after ':'; forms: {SPEC_FORMS}"
        )
    return values


def _row(values: list[float]) -> tuple[float, ...]:
    row = np.zeros(wk.WIND_PARAM_WIDTH)
    row[: len(values)] = values
    return tuple(float(v) for v in row)


def _unit(v: tuple[float, float, float], where: str) -> list[float]:
    n = float(np.linalg.norm(v))
    if n == 0:
        raise ConfigError(f"{where}: expected a non-zero direction")
    return [c / n for c in v]


def parse_wind(spec: str, winds: WindsConfig) -> WindSpec:
    """Parse a wind spec against the scene's wind config."""
    name, _, arg = spec.partition(":")
    if name == "none" and not arg:
        return WindSpec(spec, int(wk.WIND_CONSTANT), _row([]))
    # the training range: drawn per episode, re-drawn every N steps (train:N), or those draws joined linearly
    if name == "train" or (name == "train-ramp" and arg):
        t = winds.train
        row = [t.low, t.high, *_unit(t.direction, "winds.train.direction")]
        if not arg:
            return WindSpec(spec, int(wk.WIND_UNIFORM_CONSTANT), _row(row))
        hold = _floats(arg, spec, (1,))[0]
        if hold < 1 or hold != int(hold):
            raise ConfigError(f"--wind {spec!r}: expected a whole number of control steps >= 1 after '{name}:'")
        kind = wk.WIND_UNIFORM_STEPS if name == "train" else wk.WIND_UNIFORM_RAMP
        return WindSpec(spec, int(kind), _row([*row, hold]))
    if name == "constant" and arg:
        values = _floats(arg, spec, (1, 3))
        force = (
            values
            if len(values) == 3
            else [values[0] * c for c in _unit(winds.train.direction, "winds.train.direction")]
        )
        return WindSpec(spec, int(wk.WIND_CONSTANT), _row(force))
    if name == "alpha" and arg:
        (alpha,) = _floats(arg, spec, (1,))
        return WindSpec(spec, int(wk.WIND_CONSTANT), _row([alpha * c for c in winds.alpha_unit]))
    if name == "sinusoid" and not arg:
        s = winds.sinusoid
        return WindSpec(
            spec,
            int(wk.WIND_SINUSOID),
            _row(
                [s.mean, s.amplitude, s.period, s.hold_steps, s.phase, *_unit(s.direction, "winds.sinusoid.direction")]
            ),
        )
    if name == "fan" and not arg:
        f = winds.fan
        row = [*f.origin, *_unit(f.direction, "winds.fan.direction"), f.v_max, f.k_perp, f.k_para, f.radius]
        row += [math.tan(math.radians(f.spread_deg)), f.force_per_speed, f.noise_per_speed_ratio]
        return WindSpec(spec, int(wk.WIND_FAN), _row(row))
    raise ConfigError(f"--wind {spec!r}: unknown wind; expected one of {SPEC_FORMS}")
