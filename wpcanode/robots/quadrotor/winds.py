"""Wind specifications: the CLI string -> the device rows (kind, params) of kernels/winds.py.

Specs: ``none``, ``train`` (constant per episode, uniform in the scene's range), ``train:N`` (the same
range re-drawn every N control steps: in-range winds that change within an episode), ``train-ramp:N``
(the same draws joined linearly: in-range winds that change smoothly), ``constant:F``
(F N along the scene's training direction, or ``constant:Fx,Fy,Fz``), ``sinusoid`` (test wind i),
``fan`` (test wind ii), ``alpha:A`` (the constant A * alpha_unit of the generalisation sweep).

Winds as data, sampled at every control step into a row of the env's wind table: ``file:PATH`` (a
time series: CSV with columns t,F or t,Fx,Fy,Fz, an optional header line, or NPZ with arrays ``t``
and ``force`` (T,) or (T, 3); linear between samples), ``steps:T=F,T=F,...`` (a schedule held from
each time T s on) and ``ramps:T=F,...`` (joined linearly), F a force in N along the training direction
or Fx/Fy/Fz; before the first time the first value, after the last the last. From Python:
``wind_series`` (arrays), ``wind_function`` (a function of time) and ``external`` (the caller
writes every world's force each step: QuadrotorEnv.set_wind_forces, e.g. from evaluate's on_step).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ...core.config import ConfigError, float32_safe, real_number
from ...kernels.quadrotor import winds as wind_kernels
from .scene import WindsConfig

SPEC_FORMS = (
    "none, train, train:N, train-ramp:N, constant:F, constant:Fx,Fy,Fz, sinusoid, fan, alpha:A, file:PATH, "
    "steps:T=F,..., ramps:T=F,..., external"
)
MAX_TABLE_STEPS = 1_000_000  # control steps a wind given as data may span (5.5 h at 50 Hz)
MAX_TABLE_FORCE = 1e4  # N: a force beyond it is a unit error, not a wind


@dataclass(frozen=True)
class WindSpec:
    text: str
    kind: int
    param: tuple[float, ...]  # WIND_PARAM_WIDTH values
    # a wind given as data: (T, 3) forces (N, ENU) of control steps 0 .. T-1; None for ``external``
    table: np.ndarray | None = field(default=None, compare=False, repr=False)
    external: bool = False  # the caller writes the force every step (QuadrotorEnv.set_wind_forces)


def wind_series(times, forces, dt: float, name: str = "series", direction=None, linear: bool = True) -> WindSpec:
    """A wind from samples: ``times`` (T,) s, increasing, >= 0; ``forces`` (T,) N along ``direction``
    (a unit 3-vector; default +x) or (T, 3) N in the world frame; sampled at each control step of
    ``dt`` s, linearly between samples (``linear``) or held from each sample on; before the first
    sample its value, after the last the last."""
    t = np.asarray(times, np.float64).reshape(-1)
    f = np.asarray(forces, np.float64)
    if f.ndim == 1:
        f = f[:, None] * np.asarray(_unit(tuple(direction or (1.0, 0.0, 0.0)), f"{name}: direction"))[None]
    if t.size == 0 or f.shape != (t.size, 3):
        raise ConfigError(f"{name}: expected T >= 1 times and T forces (T,) or (T, 3), got {t.shape} and {f.shape}")
    if not (np.all(np.isfinite(t)) and t[0] >= 0 and np.all(np.diff(t) > 0)):
        raise ConfigError(f"{name}: expected finite times >= 0 s, strictly increasing")
    if not (np.all(np.isfinite(f)) and np.abs(f).max() <= MAX_TABLE_FORCE):
        raise ConfigError(f"{name}: expected finite forces of at most {MAX_TABLE_FORCE:g} N")
    _check_dt(dt, name)
    steps = int(t[-1] / dt) + 1
    if steps > MAX_TABLE_STEPS:
        raise ConfigError(f"{name}: {t[-1]:g} s is {steps} control steps; expected at most {MAX_TABLE_STEPS}")
    at = np.arange(steps) * dt
    if linear:
        table = np.stack([np.interp(at, t, f[:, c]) for c in range(3)], axis=1)
    else:
        table = f[np.clip(np.searchsorted(t, at + 1e-9 * dt, side="right") - 1, 0, t.size - 1)]
    # (the row's TABLE_ROW and TABLE_LENGTH are the env's to set: QuadrotorEnv.set_wind packs the tables)
    return WindSpec(name, int(wind_kernels.WIND_TABLE), _row({}), np.ascontiguousarray(table, np.float32))


def _check_dt(dt, name: str) -> None:
    if not (real_number(dt) and dt > 0):
        raise ConfigError(f"{name}: dt = {dt!r}: expected a positive control period in s")


def wind_function(fn, duration: float, dt: float, name: str = "function") -> WindSpec:
    """A wind from ``fn(t) -> force`` (N along +x, or a 3-vector in the world frame), evaluated at
    every control step of ``duration`` s."""
    _check_dt(dt, name)
    if not (real_number(duration) and duration > 0 and duration / dt <= MAX_TABLE_STEPS):
        raise ConfigError(f"{name}: duration = {duration!r}: expected positive s, at most {MAX_TABLE_STEPS} steps")
    at = np.arange(int(duration / dt) + 1) * dt
    return wind_series(at, np.array([fn(float(t)) for t in at], np.float64), dt, name)


def _read_series(path: str, spec: str) -> tuple[np.ndarray, np.ndarray]:
    """(times, forces) of a CSV or NPZ time series, or a one-line ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"--wind {spec!r}: no file {path!r}; expected a CSV or NPZ time series")
    try:
        if p.suffix.lower() == ".npz":
            with np.load(p, allow_pickle=False) as data:
                if "t" not in data or "force" not in data:
                    raise ValueError(f"arrays {sorted(data.files)}")
                return np.asarray(data["t"]), np.asarray(data["force"])
        rows = [line for line in p.read_text().splitlines() if line.strip() and not line.lstrip().startswith("#")]
        try:
            float(rows[0].split(",")[0])
        except (ValueError, IndexError):
            rows = rows[1:]  # a header line
        table = np.array([[float(c) for c in line.split(",")] for line in rows], np.float64)
        if table.ndim != 2 or table.shape[1] not in (2, 4):
            raise ValueError(f"{table.shape[1] if table.ndim == 2 else 'ragged'} columns")
    except (ValueError, OSError, UnicodeDecodeError) as err:
        raise ConfigError(
            f"--wind {spec!r}: {err}; expected CSV columns t,F or t,Fx,Fy,Fz (s, N) or NPZ arrays t and force"
        ) from None
    return table[:, 0], table[:, 1] if table.shape[1] == 2 else table[:, 1:]


def _schedule(arg: str, spec: str) -> tuple[np.ndarray, list]:
    """T=F,T=F,... with F a number or Fx/Fy/Fz: (times, forces)."""
    times, forces = [], []
    for item in arg.split(","):
        t, eq, f = item.partition("=")
        try:
            values = [float(c) for c in f.split("/")]
            times.append(float(t))
        except ValueError:
            values = []
        if not eq or len(values) not in (1, 3):
            raise ConfigError(f"--wind {spec!r}: expected T=F or T=Fx/Fy/Fz items (s, N) joined by commas")
        forces.append(values)
    if len({len(v) for v in forces}) != 1:
        raise ConfigError(f"--wind {spec!r}: expected every force as one number or every one as Fx/Fy/Fz")
    f = np.array(forces, np.float64)
    return np.array(times), f[:, 0] if f.shape[1] == 1 else f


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


def _row(values: dict) -> tuple[float, ...]:
    """A wind_param row from {first index (kernels/quadrotor/winds.py's layout names): a value or a vec3}."""
    row = np.zeros(wind_kernels.WIND_PARAM_WIDTH)
    for first, v in values.items():
        v = np.atleast_1d(np.asarray(v, np.float64))
        row[first : first + v.size] = v
    return tuple(float(v) for v in row)


def _unit(v: tuple[float, float, float], where: str) -> list[float]:
    n = float(np.linalg.norm(v))
    if n == 0:
        raise ConfigError(f"{where}: expected a non-zero direction")
    return [c / n for c in v]


def parse_wind(spec: str, winds: WindsConfig, dt: float | None = None) -> WindSpec:
    """Parse a wind spec against the scene's wind config (``dt``: the control period, for winds as data)."""
    name, _, arg = spec.partition(":")
    if name == "none" and not arg:
        return WindSpec(spec, int(wind_kernels.WIND_CONSTANT), _row({}))
    if name == "external" and not arg:
        return WindSpec(spec, int(wind_kernels.WIND_TABLE), _row({}), None, external=True)
    if name in ("file", "steps", "ramps") and arg:
        if dt is None:
            raise ConfigError(f"--wind {spec!r}: a wind given as data needs the control period (dt)")
        times, forces = _read_series(arg, spec) if name == "file" else _schedule(arg, spec)
        direction = winds.train.direction
        return dataclasses.replace(
            wind_series(times, forces, dt, f"--wind {spec!r}", direction, linear=name != "steps"), text=spec
        )
    # the training range: drawn per episode, re-drawn every N steps (train:N), or those draws joined linearly
    if name == "train" or (name == "train-ramp" and arg):
        t = winds.train
        direction = _unit(t.direction, "winds.train.direction")
        row = {
            wind_kernels.UNIFORM_LOW: t.low,
            wind_kernels.UNIFORM_HIGH: t.high,
            wind_kernels.UNIFORM_DIRECTION: direction,
        }
        if not arg:
            return WindSpec(spec, int(wind_kernels.WIND_UNIFORM_CONSTANT), _row(row))
        hold = _floats(arg, spec, (1,))[0]
        if hold < 1 or hold != int(hold):
            raise ConfigError(f"--wind {spec!r}: expected a whole number of control steps >= 1 after '{name}:'")
        kind = wind_kernels.WIND_UNIFORM_STEPS if name == "train" else wind_kernels.WIND_UNIFORM_RAMP
        return WindSpec(spec, int(kind), _row({**row, wind_kernels.UNIFORM_HOLD: hold}))
    if name == "constant" and arg:
        values = _floats(arg, spec, (1, 3))
        force = (
            values
            if len(values) == 3
            else [values[0] * c for c in _unit(winds.train.direction, "winds.train.direction")]
        )
        return WindSpec(spec, int(wind_kernels.WIND_CONSTANT), _row({wind_kernels.CONSTANT_FORCE: force}))
    if name == "alpha" and arg:
        (alpha,) = _floats(arg, spec, (1,))
        return WindSpec(
            spec,
            int(wind_kernels.WIND_CONSTANT),
            _row({wind_kernels.CONSTANT_FORCE: [alpha * c for c in winds.alpha_unit]}),
        )
    if name == "sinusoid" and not arg:
        s = winds.sinusoid
        return WindSpec(
            spec,
            int(wind_kernels.WIND_SINUSOID),
            _row(
                {
                    wind_kernels.SINUSOID_MEAN: s.mean,
                    wind_kernels.SINUSOID_AMPLITUDE: s.amplitude,
                    wind_kernels.SINUSOID_PERIOD: s.period,
                    wind_kernels.SINUSOID_HOLD: s.hold_steps,
                    wind_kernels.SINUSOID_PHASE: s.phase,
                    wind_kernels.SINUSOID_DIRECTION: _unit(s.direction, "winds.sinusoid.direction"),
                }
            ),
        )
    if name == "fan" and not arg:
        f = winds.fan
        direction = _unit(f.direction, "winds.fan.direction")
        row = {
            wind_kernels.FAN_ORIGIN: f.origin,
            wind_kernels.FAN_DIRECTION: direction,
            wind_kernels.FAN_V_MAX: f.v_max,
            wind_kernels.FAN_K_PERP: f.k_perp,
            wind_kernels.FAN_K_PARA: f.k_para,
            wind_kernels.FAN_RADIUS: f.radius,
            wind_kernels.FAN_SPREAD: math.tan(math.radians(f.spread_deg)),
            wind_kernels.FAN_FORCE_PER_SPEED: f.force_per_speed,
            wind_kernels.FAN_NOISE: f.noise_per_speed_ratio,
        }
        return WindSpec(spec, int(wind_kernels.WIND_FAN), _row(row))
    raise ConfigError(f"--wind {spec!r}: unknown wind; expected one of {SPEC_FORMS}")
