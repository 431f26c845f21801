"""The quadrotor's rollouts as time-sampled USD (usd-core) for usdview / Omniverse."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ...render import usd_curve, write_usd_stage
from .scene import VehicleConfig

if TYPE_CHECKING:
    from ...evaluate import Rollout


def write_usd(path: str | Path, rollout: Rollout, vehicle: VehicleConfig, max_vehicles: int = 64) -> Path:
    """One animated Xform per episode (body box + four rotor discs at the motor positions), each
    episode's path and the reference path as curves."""
    from pxr import Gf, UsdGeom

    def fill(stage) -> None:
        frames = rollout.states.shape[0]
        arm = vehicle.arm_length
        for e in range(min(rollout.states.shape[1], max_vehicles)):
            xf = UsdGeom.Xform.Define(stage, f"/World/quadrotor_{e:03d}")
            translate, orient = xf.AddTranslateOp(), xf.AddOrientOp()
            for k in range(frames):
                s = rollout.states[k, e]
                translate.Set(Gf.Vec3d(*map(float, s[:3])), k)
                orient.Set(Gf.Quatf(float(s[9]), float(s[6]), float(s[7]), float(s[8])), k)
            body = UsdGeom.Cube.Define(stage, f"/World/quadrotor_{e:03d}/body")
            body.AddScaleOp().Set(Gf.Vec3f(0.6 * arm, 0.6 * arm, 0.15 * arm))
            body.CreateSizeAttr(1.0)
            for m, r in enumerate(vehicle.motor_positions()):
                rotor = UsdGeom.Cylinder.Define(stage, f"/World/quadrotor_{e:03d}/rotor_{m}")
                rotor.AddTranslateOp().Set(Gf.Vec3d(float(r[0]), float(r[1]), 0.1 * arm))
                rotor.CreateRadiusAttr(0.45 * arm)
                rotor.CreateHeightAttr(0.02 * arm)
                rotor.CreateAxisAttr(UsdGeom.Tokens.z)
            usd_curve(stage, f"/World/path_{e:03d}", rollout.states[:, e, :3], (0.2, 0.4, 0.9))
        usd_curve(stage, "/World/reference", rollout.reference[:, 0], (0.9, 0.2, 0.2))

    return write_usd_stage(path, rollout, fill)
