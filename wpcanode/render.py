"""Look at a rollout: time-sampled USD (usd-core) for usdview/Omniverse and a PNG plot."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .evaluate import Rollout
from .fileio import atomic_write
from .scene import VehicleConfig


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


def write_png(path: str | Path, rollout: Rollout, title: str, final_window: float) -> Path:
    """Top view of every episode against the reference, position error over time, the three axes
    of episode 0 against its reference, and the wind force along x."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = rollout.time
    p, ref = rollout.states[:, :, :3], rollout.reference
    err = np.linalg.norm(p - ref, axis=-1)
    fig, ax = plt.subplots(2, 2, figsize=(11, 8.5))
    a = ax[0, 0]
    for e in range(p.shape[1]):
        a.plot(p[:, e, 0], p[:, e, 1], lw=0.8, alpha=0.8)
        a.plot(p[0, e, 0], p[0, e, 1], "k.", ms=4)
    a.plot(ref[:, 0, 0], ref[:, 0, 1], "r--", lw=1.5, label="reference")
    a.set(xlabel="x (m)", ylabel="y (m)", title="top view (dots: starts)", aspect="equal")
    a.legend(loc="upper right")
    a = ax[0, 1]
    a.plot(t, err, lw=0.8)
    a.axvspan(t[-1] - final_window, t[-1], color="0.9", label="RMSE window")
    a.set(xlabel="t (s)", ylabel="|p - p_ref| (m)", title="position error, every episode", yscale="log")
    a.legend(loc="upper right")
    a = ax[1, 0]
    for c, name in enumerate("xyz"):
        line = a.plot(t, p[:, 0, c], lw=1.2, label=name)[0]
        a.plot(t, ref[:, 0, c], "--", color=line.get_color(), lw=1.0)
    a.set(xlabel="t (s)", ylabel="position (m)", title="episode 0 (dashed: reference)")
    a.legend(loc="upper right")
    a = ax[1, 1]
    a.plot(t, rollout.wind[:, :, 0], lw=0.6)
    a.set(xlabel="t (s)", ylabel="F_x (N)", title="wind force along x, every episode")
    fig.suptitle(title)
    fig.tight_layout()

    def write(tmp: Path) -> None:
        fig.savefig(tmp, format="png", dpi=110)
        plt.close(fig)

    return atomic_write(path, write)
