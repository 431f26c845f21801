"""Pictures of the rolling robot: its floor under a top view (matplotlib) and time-sampled USD."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...render import usd_curve, write_usd_stage
from .floors import parse_floor

if TYPE_CHECKING:
    from ...evaluate import Rollout

CLOTH, PAPER = "#2e7d4f", "#f3efe2"


def draw_floor(ax, scene, context: str) -> None:
    """The table (cloth) and the context's paper patches, to scale."""
    from matplotlib.patches import Rectangle

    f = scene.floor
    floor = parse_floor(context, scene).floors[0]
    uniform = PAPER if context == "paper" else CLOTH
    ax.add_patch(
        Rectangle(
            (-f.length / 2, -f.width / 2),
            f.length,
            f.width,
            facecolor=uniform,
            alpha=0.25,
            edgecolor="k",
            lw=1.5,
            zorder=0,
        )
    )
    for x0, y0, x1, y1, _mu in floor.patches:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, facecolor=PAPER, edgecolor="0.5", lw=0.8, zorder=0.5))
    ax.set_xlim(-f.length / 2 - 0.05, f.length / 2 + 0.05)
    ax.set_ylim(-f.width / 2 - 0.05, f.width / 2 + 0.05)


def write_usd(path: str | Path, rollout: Rollout, scene, context: str = "cloth", max_robots: int = 64) -> Path:
    """The table, its paper patches, one animated sphere per episode (a cube on the side it drives
    towards) and its path, the reference."""
    from pxr import Gf, UsdGeom

    def fill(stage) -> None:
        frames = rollout.states.shape[0]
        f, radius = scene.floor, scene.sphero.radius
        table = UsdGeom.Cube.Define(stage, "/World/table")
        table.CreateSizeAttr(1.0)
        table.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, -0.005))
        table.AddScaleOp().Set(Gf.Vec3f(f.length, f.width, 0.01))
        table.CreateDisplayColorAttr([Gf.Vec3f(0.18, 0.49, 0.31)])
        for k, (x0, y0, x1, y1, _mu) in enumerate(parse_floor(context, scene).floors[0].patches):
            patch = UsdGeom.Cube.Define(stage, f"/World/paper_{k}")
            patch.CreateSizeAttr(1.0)
            patch.AddTranslateOp().Set(Gf.Vec3d((x0 + x1) / 2, (y0 + y1) / 2, 0.0005))
            patch.AddScaleOp().Set(Gf.Vec3f(x1 - x0, y1 - y0, 0.001))
            patch.CreateDisplayColorAttr([Gf.Vec3f(0.95, 0.94, 0.89)])
        for e in range(min(rollout.states.shape[1], max_robots)):
            xf = UsdGeom.Xform.Define(stage, f"/World/sphero_{e:03d}")
            translate, rotate = xf.AddTranslateOp(), xf.AddRotateZOp()
            for k in range(frames):
                s = rollout.states[k, e]
                translate.Set(Gf.Vec3d(float(s[0]), float(s[1]), radius), k)
                rotate.Set(float(np.degrees(np.arctan2(s[3], s[2]))), k)
            UsdGeom.Sphere.Define(stage, f"/World/sphero_{e:03d}/shell").CreateRadiusAttr(radius)
            nose = UsdGeom.Cube.Define(stage, f"/World/sphero_{e:03d}/heading")
            nose.CreateSizeAttr(1.0)
            nose.AddTranslateOp().Set(Gf.Vec3d(radius, 0.0, 0.0))
            nose.AddScaleOp().Set(Gf.Vec3f(0.3 * radius, 0.3 * radius, 0.3 * radius))
            usd_curve(
                stage,
                f"/World/path_{e:03d}",
                np.c_[rollout.states[:, e, :2], np.full(frames, 0.002)],
                (0.2, 0.4, 0.9),
                0.004,
            )
        usd_curve(
            stage,
            "/World/reference",
            np.c_[rollout.reference[:, 0, :2], np.full(frames, 0.003)],
            (0.9, 0.2, 0.2),
            0.004,
        )

    return write_usd_stage(path, rollout, fill)
