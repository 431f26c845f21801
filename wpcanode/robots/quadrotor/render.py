"""The quadrotor's rollouts as time-sampled USD (usd-core) for usdview / Omniverse."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ...core.fileio import atomic_write
from .scene import VehicleConfig

if TYPE_CHECKING:
    from ...evaluate import Rollout


def write_usd(path: str | Path, rollout: Rollout, vehicle: VehicleConfig, max_vehicles: int = 64) -> Path:
    """One animated Xform per episode (body box + four rotor discs at the motor positions), each
    episode's path and the reference path as curves. Z up, metres, one time code per control step."""
    from pxr import Gf, Usd, UsdGeom

    def write(tmp: Path) -> None:
        # usd-core picks the file format from the extension: stage at a .usda name, then move.
        staging = tmp.with_suffix(".usda")
        stage = Usd.Stage.CreateNew(str(staging))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        frames = rollout.states.shape[0]
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(frames - 1)
        stage.SetTimeCodesPerSecond(1.0 / rollout.dt)
        root = UsdGeom.Xform.Define(stage, "/World")
        stage.SetDefaultPrim(root.GetPrim())
        arm = vehicle.arm_length
        motors = vehicle.motor_positions()
        n = min(rollout.states.shape[1], max_vehicles)
        for e in range(n):
            xf = UsdGeom.Xform.Define(stage, f"/World/quadrotor_{e:03d}")
            translate = xf.AddTranslateOp()
            orient = xf.AddOrientOp()
            for k in range(frames):
                s = rollout.states[k, e]
                translate.Set(Gf.Vec3d(*map(float, s[:3])), k)
                orient.Set(Gf.Quatf(float(s[9]), float(s[6]), float(s[7]), float(s[8])), k)
            body = UsdGeom.Cube.Define(stage, f"/World/quadrotor_{e:03d}/body")
            body.AddScaleOp().Set(Gf.Vec3f(0.6 * arm, 0.6 * arm, 0.15 * arm))
            body.CreateSizeAttr(1.0)
            for m, r in enumerate(motors):
                rotor = UsdGeom.Cylinder.Define(stage, f"/World/quadrotor_{e:03d}/rotor_{m}")
                rotor.AddTranslateOp().Set(Gf.Vec3d(float(r[0]), float(r[1]), 0.1 * arm))
                rotor.CreateRadiusAttr(0.45 * arm)
                rotor.CreateHeightAttr(0.02 * arm)
                rotor.CreateAxisAttr(UsdGeom.Tokens.z)
            path = UsdGeom.BasisCurves.Define(stage, f"/World/path_{e:03d}")
            _set_curve(path, rollout.states[:, e, :3], (0.2, 0.4, 0.9))
        ref = UsdGeom.BasisCurves.Define(stage, "/World/reference")
        _set_curve(ref, rollout.reference[:, 0], (0.9, 0.2, 0.2))
        stage.GetRootLayer().Save()
        staging.replace(tmp)

    def _set_curve(curve, points: np.ndarray, color) -> None:
        from pxr import Gf, Vt

        curve.CreateTypeAttr("linear")
        curve.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in points]))
        curve.CreateCurveVertexCountsAttr([len(points)])
        curve.CreateWidthsAttr([0.005])
        curve.CreateDisplayColorAttr([Gf.Vec3f(*color)])

    return atomic_write(path, write)
