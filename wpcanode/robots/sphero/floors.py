"""The rolling robot's context: the floor under it. A spec (the CLI's --floor) names one:

- ``cloth`` or ``paper``: the whole table of one texture;
- ``train``: cloth or paper, drawn per episode (the paper's data: one texture at a time, no boundary crossing);
- a layout of the scene's [floor.layouts] (``layout1``, ``layout2``): paper patches on the cloth;
- ``mu:X``: the whole table of relative friction X (beyond the two textures);
- ``mu:LO-HI``: one uniform table per episode, its relative friction drawn from LO, LO + 0.05, ..., HI
  (data beyond the paper's two textures, so the encoder sees the frictions between them);
- ``LAYOUT:MU`` or ``LAYOUT:MU1,MU2,...``: a layout's patches with their own relative friction (one for
  all, or one per patch, in the layout's order) on the cloth;
- ``patches:BASE;X0,Y0,X1,Y1,MU;...``: any rectangles (m) of relative friction MU on a table of BASE.

The privileged e is the relative friction under the robot."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ...core.config import ConfigError

SPEC_FORMS = (
    "cloth, paper, train (cloth or paper per episode), a layout (layout1, layout2: paper patches on cloth), "
    "mu:X, mu:LO-HI, LAYOUT:MU[,MU...], patches:BASE;X0,Y0,X1,Y1,MU;..."
)
MAX_PATCHES = 64  # rectangles per floor
MU_STEP = 0.05  # the grid of mu:LO-HI
MU_MAX = 100.0  # the largest relative friction (100 x the cloth's: no floor has it; data are checked against it
# too); it bounds a mu:LO-HI spec to 2001 floors (each a row of the device table)


@dataclass(frozen=True)
class Floor:
    base: float  # relative friction outside the patches
    patches: tuple[
        tuple[float, float, float, float, float], ...
    ] = ()  # [x_min, y_min, x_max, y_max, relative friction]


@dataclass(frozen=True)
class FloorSpec:
    text: str
    floors: tuple[Floor, ...]  # what a world draws from at each reset (one: fixed)


def parse_floor(spec: str, scene) -> FloorSpec:
    f = scene.floor
    if spec == "cloth":
        return FloorSpec(spec, (Floor(f.cloth),))
    if spec == "paper":
        return FloorSpec(spec, (Floor(f.paper),))
    if spec == "train":
        return FloorSpec(spec, (Floor(f.cloth), Floor(f.paper)))
    if spec in f.layouts:
        return FloorSpec(spec, (Floor(f.cloth, tuple((*r, f.paper) for r in f.layouts[spec])),))
    name, _, arg = spec.partition(":")
    if name in f.layouts and arg:
        rects = f.layouts[name]
        mus = _frictions(arg.split(","), spec)
        if len(mus) not in (1, len(rects)):
            raise ConfigError(f"--floor {spec!r}: expected 1 or {len(rects)} relative frictions (the layout's patches)")
        mus = mus * len(rects) if len(mus) == 1 else mus
        return FloorSpec(spec, (Floor(f.cloth, tuple((*r, mu) for r, mu in zip(rects, mus))),))
    if name == "patches" and arg:
        base, *items = arg.split(";")
        try:
            rects = [tuple(float(v) for v in item.split(",")) for item in items]
        except ValueError:
            rects = [()]
        if not rects or len(rects) > MAX_PATCHES or any(len(r) != 5 for r in rects):
            raise ConfigError(
                f"--floor {spec!r}: expected patches:BASE;X0,Y0,X1,Y1,MU;... with 1 to {MAX_PATCHES} rectangles"
            )
        if not all(math.isfinite(v) for r in rects for v in r[:4]) or any(r[0] >= r[2] or r[1] >= r[3] for r in rects):
            raise ConfigError(f"--floor {spec!r}: expected each rectangle's X0 < X1 and Y0 < Y1 (finite, m)")
        base_mu, *mus = _frictions([base, *(r[4] for r in rects)], spec)
        return FloorSpec(spec, (Floor(base_mu, tuple((*r[:4], mu) for r, mu in zip(rects, mus))),))
    if name == "mu" and arg:
        try:
            lo, hi = (float(v) for v in arg.split("-")) if "-" in arg else (float(arg),) * 2
        except ValueError:
            lo = hi = math.nan
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi <= MU_MAX):
            raise ConfigError(
                f"--floor {spec!r}: expected mu:X or mu:LO-HI with relative frictions in (0, {MU_MAX:g}], e.g. "
                "mu:0.5 or mu:0.2-1.0"
            )
        n = int(round((hi - lo) / MU_STEP)) + 1
        return FloorSpec(spec, tuple(Floor(float(mu)) for mu in np.linspace(lo, hi, n)))
    layouts = ", ".join(f.layouts) or "none in the scene"
    raise ConfigError(f"--floor {spec!r}: unknown floor; expected cloth, paper, train, mu:X or a layout ({layouts})")


def _frictions(values_in: list[str | float], spec: str) -> list[float]:
    """Relative frictions from numbers or their texts, each in (0, MU_MAX], or a one-line ConfigError."""
    try:
        values = [float(v) for v in values_in]
    except ValueError:
        values = [math.nan]
    if not all(math.isfinite(v) and 0 < v <= MU_MAX for v in values):
        raise ConfigError(f"--floor {spec!r}: expected relative frictions in (0, {MU_MAX:g}]")
    return values


def floor_table(specs: list[FloorSpec]) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, int]]:
    """The device table of every floor the specs name: base (F,), patches (F, P, 5), patch counts (F,),
    and each spec's first row (its floors are consecutive)."""
    rows: list[Floor] = []
    first: dict[str, int] = {}
    for s in specs:
        if s.text not in first:
            first[s.text] = len(rows)
            rows.extend(s.floors)
    most = max(1, max(len(r.patches) for r in rows))
    patches = np.zeros((len(rows), most, 5), np.float32)
    for i, r in enumerate(rows):
        if r.patches:
            patches[i, : len(r.patches)] = r.patches
    return (
        np.array([r.base for r in rows], np.float32),
        patches,
        np.array([len(r.patches) for r in rows], np.int32),
        first,
    )
