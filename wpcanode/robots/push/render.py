"""Pictures of pushing: the goal and the obstacle under a top view, the box's outline after each push
(matplotlib), and time-sampled USD (the table, the box, the goal, the obstacle)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...render import usd_curve, write_usd_stage

if TYPE_CHECKING:
    from ...evaluate import Rollout


def draw_table(ax, scene, obstacle: bool = True) -> None:
    """The goal, the obstacle (solid: the post; dashed: what the planner's barrier keeps the box centre
    out of) and the start, to scale."""
    from matplotlib.patches import Circle

    t = scene.task
    ax.plot(*t.goal, marker="*", ms=14, color="tab:red", zorder=5, label="goal")
    ax.plot(*t.start[:2], marker="s", ms=5, color="k", zorder=5)
    if obstacle:
        x, y, r = t.obstacle
        ax.add_patch(Circle((x, y), r, color="0.3", zorder=4))
        ax.add_patch(Circle((x, y), r + t.obstacle_clearance, fill=False, ls="--", ec="0.5", lw=0.8, zorder=4))
    pad = 0.2
    xs = [t.start[0], t.goal[0]]
    ys = [t.start[1], t.goal[1]]
    ax.set_xlim(min(xs) - pad, max(xs) + pad)
    ax.set_ylim(min(ys) - pad, max(ys) + pad)


def box_corners(scene, states: np.ndarray) -> np.ndarray:
    """(..., 5, 2) the closed outline of the box at states (..., 4) [x, y, cos, sin]."""
    a, b = scene.model.half_size[:2]
    local = np.array([[-a, -b], [a, -b], [a, b], [-a, b], [-a, -b]])
    h = states[..., 2:4] / np.maximum(np.linalg.norm(states[..., 2:4], axis=-1, keepdims=True), 1e-9)
    c, s = h[..., 0:1, None], h[..., 1:2, None]
    x = c[..., 0] * local[:, 0] - s[..., 0] * local[:, 1]
    y = s[..., 0] * local[:, 0] + c[..., 0] * local[:, 1]
    return np.stack([x, y], axis=-1) + states[..., None, :2]


def draw_boxes(ax, scene, states: np.ndarray, color, every: int = 3) -> None:
    """The box centre's path and its outline every ``every`` pushes (states (T, 4))."""
    ax.plot(states[:, 0], states[:, 1], color=color, lw=1.0)
    for k in range(0, len(states), every):
        corners = box_corners(scene, states[k])
        ax.plot(corners[:, 0], corners[:, 1], color=color, lw=0.6, alpha=0.25 + 0.75 * k / max(len(states) - 1, 1))


def write_usd(path: str | Path, rollout: Rollout, scene, across: float = 0.0, max_boxes: int = 64) -> Path:
    """The table, one animated box per episode (its weight inside at the privileged offset along the long axis and
    ``across`` m across it, the condition's) and its path, the goal and the obstacle."""
    from pxr import Gf, UsdGeom

    def fill(stage) -> None:
        frames = rollout.states.shape[0]
        m, t = scene.model, scene.task
        a, b, c = m.half_size
        table = UsdGeom.Cube.Define(stage, "/World/table")
        table.CreateSizeAttr(1.0)
        table.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, -0.005))
        table.AddScaleOp().Set(Gf.Vec3f(2.0, 2.0, 0.01))
        table.CreateDisplayColorAttr([Gf.Vec3f(0.55, 0.42, 0.3)])
        goal = UsdGeom.Cylinder.Define(stage, "/World/goal")
        goal.CreateRadiusAttr(0.01)
        goal.CreateHeightAttr(0.002)
        goal.AddTranslateOp().Set(Gf.Vec3d(t.goal[0], t.goal[1], 0.001))
        goal.CreateDisplayColorAttr([Gf.Vec3f(0.9, 0.2, 0.2)])
        post = UsdGeom.Cylinder.Define(stage, "/World/obstacle")
        post.CreateRadiusAttr(t.obstacle[2])
        post.CreateHeightAttr(0.1)
        post.AddTranslateOp().Set(Gf.Vec3d(t.obstacle[0], t.obstacle[1], 0.05))
        for e in range(min(rollout.states.shape[1], max_boxes)):
            xf = UsdGeom.Xform.Define(stage, f"/World/box_{e:03d}")
            translate, rotate = xf.AddTranslateOp(), xf.AddRotateZOp()
            weight = UsdGeom.Cube.Define(stage, f"/World/box_{e:03d}/weight")
            weight.CreateSizeAttr(1.0)
            offset = weight.AddTranslateOp()
            weight.AddScaleOp().Set(Gf.Vec3f(2 * m.weight_half_length, 0.04, 0.03))
            weight.CreateDisplayColorAttr([Gf.Vec3f(0.4, 0.4, 0.45)])
            for k in range(frames):
                s = rollout.states[k, e]
                translate.Set(Gf.Vec3d(float(s[0]), float(s[1]), c), k)
                rotate.Set(float(np.degrees(np.arctan2(s[3], s[2]))), k)
                offset.Set(Gf.Vec3d(float(rollout.privileged[k, e, 0]), across, 0.0), k)
            shell = UsdGeom.Cube.Define(stage, f"/World/box_{e:03d}/shell")
            shell.CreateSizeAttr(1.0)
            shell.AddScaleOp().Set(Gf.Vec3f(2 * a, 2 * b, 2 * c))
            shell.CreateDisplayColorAttr([Gf.Vec3f(0.8, 0.65, 0.4)])
            shell.CreateDisplayOpacityAttr([0.4])
            usd_curve(
                stage,
                f"/World/path_{e:03d}",
                np.c_[rollout.states[:, e, :2], np.full(frames, 0.002)],
                (0.2, 0.4, 0.9),
                0.004,
            )

    return write_usd_stage(path, rollout, fill)
