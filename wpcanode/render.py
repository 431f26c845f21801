"""Look at a rollout of any robot: a PNG of the episodes (top view, error over time, the first
episode's axes, the privileged information), an animated GIF of a few episodes from above, the
robot's own time-sampled USD (``Robot.view.write_usd``), and the results as text (a metric's
"mean ± std", a table of evaluations)."""

from __future__ import annotations

from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

import numpy as np

from .core.fileio import atomic_write
from .evaluate import Rollout

__all__ = [
    "describe_metric",
    "format_metric",
    "plot_rollout",
    "plot_sample_fan",
    "print_table",
    "pyplot",
    "save_png",
    "usd_curve",
    "write_animation",
    "write_png",
    "write_usd_stage",
]


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig, path: str | Path, dpi: int = 100) -> Path:
    """Write the figure as a PNG atomically and close it."""
    import matplotlib.pyplot as plt

    def write(tmp: Path) -> None:
        fig.savefig(tmp, format="png", dpi=dpi)
        plt.close(fig)

    return atomic_write(path, write)


def write_png(
    path: str | Path, rollout: Rollout, title: str, robot, scene, context: str, window_s: float | None = None
) -> Path:
    """Top view of every episode against the reference (over what the robot draws of its scene),
    position error over time (``window_s``: the metric's final window shaded), the position axes of
    episode 0 against its reference, and the first privileged component of every episode."""
    plt = pyplot()
    t = rollout.time
    n = rollout.reference.shape[2]
    p, ref = rollout.states[:, :, :n], rollout.reference
    err = np.linalg.norm(p - ref, axis=-1)
    fig, ax = plt.subplots(2, 2, figsize=(11, 8.5))
    a = ax[0, 0]
    robot.view.draw_scene(a, scene, context)
    for e in range(p.shape[1]):
        a.plot(p[:, e, 0], p[:, e, 1], lw=0.8, alpha=0.8)
        a.plot(p[0, e, 0], p[0, e, 1], "k.", ms=4)
    a.plot(ref[:, 0, 0], ref[:, 0, 1], "r--", lw=1.5, label="reference")
    a.set(xlabel="x (m)", ylabel="y (m)", title="top view (dots: starts)", aspect="equal")
    a.legend(loc="upper right")
    a = ax[0, 1]
    a.plot(t, err, lw=0.8)
    if window_s:
        a.axvspan(t[-1] - window_s, t[-1], color="0.9", label="metric window")
        a.legend(loc="upper right")
    a.set(xlabel="t (s)", ylabel="|p - p_ref| (m)", title="position error, every episode", yscale="log")
    a = ax[1, 0]
    for c, name in enumerate("xyz"[:n]):
        line = a.plot(t, p[:, 0, c], lw=1.2, label=name)[0]
        a.plot(t, ref[:, 0, c], "--", color=line.get_color(), lw=1.0)
    a.set(xlabel="t (s)", ylabel="position (m)", title="episode 0 (dashed: reference)")
    a.legend(loc="upper right")
    a = ax[1, 1]
    a.plot(t, rollout.privileged[:, :, 0], lw=0.6)
    a.set(
        xlabel="t (s)",
        ylabel=robot.layout.privileged[0],
        title=f"privileged {robot.layout.privileged[0]}, every episode",
    )
    fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path, dpi=110)


def write_animation(
    path: str | Path,
    rollout: Rollout,
    robot,
    scene,
    context: str,
    title: str = "",
    episodes: int = 4,
    max_frames: int = 120,
    seconds: float | None = None,
) -> Path:
    """An animation of the first ``episodes`` episodes from above: every robot's position with its
    heading arrow and trail, the reference point, over what the robot draws of its scene. At most
    ``max_frames`` frames, played in ``seconds`` (default: real time). ``path`` ending in .mp4: an
    H.264 video (PyAV), else an animated GIF."""
    from matplotlib.animation import FuncAnimation, PillowWriter

    plt = pyplot()
    frames_total, e = rollout.states.shape[0], min(episodes, rollout.states.shape[1])
    stride = max(1, int(np.ceil(frames_total / max_frames)))
    index = np.arange(0, frames_total, stride)
    p, ref = rollout.states[:, :e, :2], rollout.reference[:, :e, :2]
    heading = robot.view.heading(rollout.states[:, :e])
    fig, ax = plt.subplots(figsize=(6, 5))
    robot.view.draw_scene(ax, scene, context)
    lo = np.minimum(p.reshape(-1, 2).min(0), ref.reshape(-1, 2).min(0))
    hi = np.maximum(p.reshape(-1, 2).max(0), ref.reshape(-1, 2).max(0))
    pad = 0.1 * max(float(np.max(hi - lo)), 0.1)
    ax.set(
        xlim=(lo[0] - pad, hi[0] + pad), ylim=(lo[1] - pad, hi[1] + pad), aspect="equal", xlabel="x (m)", ylabel="y (m)"
    )
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    trails = [ax.plot([], [], lw=1.0, color=colors[i % len(colors)])[0] for i in range(e)]
    bodies = [ax.plot([], [], "o", ms=7, color=colors[i % len(colors)])[0] for i in range(e)]
    targets = ax.plot([], [], "rx", ms=8, label="reference")[0]
    arrow_len = 0.06 * float(np.max(hi - lo) + 2 * pad)
    arrows = ax.quiver(
        p[0, :, 0],
        p[0, :, 1],
        heading[0, :, 0],
        heading[0, :, 1],
        color=colors[:e] if e <= len(colors) else None,
        angles="xy",
        scale_units="xy",
        scale=1.0 / arrow_len,
        width=0.006,
    )
    label = ax.set_title("")
    ax.legend(loc="upper right")

    def draw(k: int):
        f = index[k]
        for i in range(e):
            trails[i].set_data(p[: f + 1, i, 0], p[: f + 1, i, 1])
            bodies[i].set_data([p[f, i, 0]], [p[f, i, 1]])
        targets.set_data(ref[f, :, 0], ref[f, :, 1])
        arrows.set_offsets(p[f])
        arrows.set_UVC(heading[f, :, 0], heading[f, :, 1])
        label.set_text(f"{title}  t = {f * rollout.dt:4.1f} s" if title else f"t = {f * rollout.dt:4.1f} s")
        return (*trails, *bodies, targets, arrows, label)

    fps = len(index) / seconds if seconds else 1.0 / (rollout.dt * stride)
    anim = FuncAnimation(fig, draw, frames=len(index), blit=False)

    def write(tmp: Path) -> None:
        if Path(path).suffix.lower() == ".mp4":
            _write_mp4(tmp, fig, draw, len(index), fps)
            plt.close(fig)
            return
        staging = tmp.with_suffix(".gif")  # Pillow picks the format from the extension
        anim.save(str(staging), writer=PillowWriter(fps=max(1.0, min(fps, 30.0))))
        plt.close(fig)
        staging.replace(tmp)

    return atomic_write(path, write)


def _write_mp4(path: Path, fig, draw: Callable, frames: int, fps: float) -> None:
    """The figure's ``frames`` (``draw(k)`` sets frame k) as an H.264 MP4 at ``fps`` (its exact duration)."""
    import av

    fig.canvas.draw()
    width, height = fig.canvas.get_width_height(physical=True)
    rate = Fraction(fps).limit_denominator(1000)
    with av.open(str(path), mode="w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=rate)
        stream.width, stream.height, stream.pix_fmt = width - width % 2, height - height % 2, "yuv420p"
        for k in range(frames):
            draw(k)
            fig.canvas.draw()
            image = np.asarray(fig.canvas.buffer_rgba())[: stream.height, : stream.width, :3]
            container.mux(stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")))
        container.mux(stream.encode())


def plot_sample_fan(
    path,
    paths: np.ndarray,
    costs: np.ndarray,
    plan: np.ndarray,
    reference: np.ndarray,
    dt: float,
    title: str,
    robot,
    scene,
    context: str,
) -> Path:
    """One MPPI call's sampled predicted paths (F, H + 1, 3) coloured by cost rank (green low, red high) with the
    chosen plan (H + 1, 3) and the horizon's reference positions (H, 3): from above (over the robot's scene), and
    each path's distance to the reference along the horizon."""
    plt = pyplot()
    fig, (top, gap) = plt.subplots(1, 2, figsize=(11, 4.6))
    robot.view.draw_scene(top, scene, context)
    from .viewer import cost_colours

    colours = cost_colours(costs)
    order = np.argsort(np.where(np.isfinite(costs), costs, np.inf))[::-1]  # the best drawn last, on top
    t = np.arange(plan.shape[0]) * dt
    for i in order:
        top.plot(paths[i, :, 0], paths[i, :, 1], color=colours[i], lw=0.6, alpha=0.7)
        gap.plot(t[1:], np.linalg.norm(paths[i, 1:] - reference, axis=-1), color=colours[i], lw=0.6, alpha=0.7)
    for ax, xs, ys in ((top, plan[:, 0], plan[:, 1]), (gap, t[1:], np.linalg.norm(plan[1:] - reference, axis=-1))):
        ax.plot(xs, ys, color="tab:blue", lw=2.2, label="chosen plan")
    top.plot(reference[:, 0], reference[:, 1], "k.", ms=3, label="reference (horizon)")
    top.plot(*plan[0, :2], "ko", ms=6, label="state")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.legend(loc="best", fontsize=8)
    gap.set_xlabel("time along the horizon (s)")
    gap.set_ylabel("distance to the reference (m)")
    sm = plt.cm.ScalarMappable(cmap="RdYlGn_r")
    fig.colorbar(sm, ax=gap, label="cost rank (0: lowest)")
    fig.suptitle(title)
    fig.tight_layout()
    return save_png(fig, path)


def write_usd_stage(path: str | Path, rollout: Rollout, fill: Callable) -> Path:
    """A time-sampled USD stage at ``path`` (Z up, metres, one time code per control step, the default
    prim /World), written atomically; ``fill(stage)`` adds the robot's prims (usd-core)."""
    from pxr import Usd, UsdGeom

    def write(tmp: Path) -> None:
        staging = tmp.with_suffix(".usda")  # usd-core picks the file format from the extension
        stage = Usd.Stage.CreateNew(str(staging))
        UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
        UsdGeom.SetStageMetersPerUnit(stage, 1.0)
        stage.SetStartTimeCode(0)
        stage.SetEndTimeCode(rollout.states.shape[0] - 1)
        stage.SetTimeCodesPerSecond(1.0 / rollout.dt)
        stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
        fill(stage)
        stage.GetRootLayer().Save()
        staging.replace(tmp)

    return atomic_write(path, write)


def usd_curve(stage, prim_path: str, points: np.ndarray, color, width: float = 0.005) -> None:
    """A linear BasisCurves prim through ``points`` (n, 3)."""
    from pxr import Gf, UsdGeom, Vt

    curve = UsdGeom.BasisCurves.Define(stage, prim_path)
    curve.CreateTypeAttr("linear")
    curve.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, p)) for p in points]))
    curve.CreateCurveVertexCountsAttr([len(points)])
    curve.CreateWidthsAttr([width])
    curve.CreateDisplayColorAttr([Gf.Vec3f(*color)])


def format_metric(result: dict, metric: str | None = None) -> str:
    """'mean ± std' of a result's metric (default its headline one), with the failed episodes."""
    metric = metric or result["metric"]
    failed = result["failed_episodes"]
    text = f"{result[f'{metric}_mean_m']:.4f} ± {result[f'{metric}_std_m']:.4f}"
    return text + (f"  ({failed} of {result['episodes']} failed)" if failed else "")


def describe_metric(result: dict) -> str:
    """The headline metric in words: 'RMSE over the final 1 s', 'min goal distance', ..."""
    name = result["metric"]
    if name == "rmse":
        return f"RMSE over the final {result['final_window_s']:g} s" if result.get("final_window_s") else "RMSE"
    return name.replace("_", " ")


def plot_rollout(path, rollout, result: dict, robot, scene) -> None:
    """The PNG of a recorded evaluation, titled with its condition and metric."""
    condition = f"{result['controller']}, {result['task']}, {robot.cli.context_flag} {result['context']}"
    title = f"{condition}: {describe_metric(result)} {format_metric(result)} m"
    write_png(path, rollout, title, robot, scene, result["context"], result.get("final_window_s"))


def print_table(results: list[dict], columns: list[tuple[str, str]], context_title: str = "context") -> None:
    """One row per result: label, task, context, then 'mean ± std' of each (title, metric) column and
    the failed episodes."""
    task_width = max(8, max(len(r["task"]) for r in results) + 2)
    widths = [24] + [20] * (len(columns) - 1)
    print(
        f"{'model':<12}{'task':<{task_width}}{context_title:<14}"
        + "".join(f"{t:<{w}}" for (t, _), w in zip(columns, widths))
        + f"{'failed':>8}"
    )
    for r in results:
        cells = "".join(
            f"{r[f'{m}_mean_m']:.4f} ± {r[f'{m}_std_m']:.4f}".ljust(w) for (_, m), w in zip(columns, widths)
        )
        label = r.get("label", r["controller"])
        print(f"{label:<12}{r['task']:<{task_width}}{r['context']:<14}{cells}{r['failed_episodes']:>4}/{r['episodes']}")
