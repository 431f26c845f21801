"""The 3-D viewer: every world of an evaluation as it runs, in Rerun (https://rerun.io), to a recording
(``.rrd``, opened later with ``rerun FILE.rrd`` or Rerun's web viewer) or served live to a browser
(``serve``: a gRPC stream and Rerun's web viewer on loopback ports, nothing else needed on a headless
machine). Rerun is imported only when a viewer is made: evaluations without one cost nothing.

What it shows, on the timelines ``step`` (control steps) and ``time`` (seconds):
- ``world/scene/*``: the robot's still solids (floors, patches, obstacles; Robot.view.scene_shapes);
- ``world/bodies/*``: every world's robot (Robot.view.body_shapes), ``world/reference`` the references,
  ``world/context`` the context as arrows where the robot draws it so (the quadrotor's wind);
- for the picked world of a learned planner (``world``): ``plan/samples`` a fan of its sampled predicted
  paths coloured by cost (green: low, red: high), ``plan/chosen`` the plan it applied, ``plan/path`` where
  the robot has been; ``latent/z_tilde/i`` and ``latent/g_e/i`` the planner's latent against the privileged
  encoder's over time (Phase 2: z~ = h(history), the latent it infers; g(e): the one it should find).
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .core.config import ConfigError
from .robot import Robot, Shapes

__all__ = ["Viewer", "ViewerConfig", "cost_colours", "keep_serving", "parse_view", "read_recording"]

SERVE = re.compile(r"serve(?::(\d+))?$")


@dataclass(frozen=True)
class ViewerConfig:
    """Where the viewer goes (``target``: a .rrd path, or ``serve`` / ``serve:PORT`` for the web viewer on
    PORT, its stream on PORT + 1), which world's planner it draws (``world``), how many of its K samples
    (``samples``), every how many control steps it logs (``every``)."""

    target: str
    world: int = 0
    samples: int = 64
    every: int = 1

    def __post_init__(self):
        if not (SERVE.match(self.target) or self.target.endswith(".rrd")):
            raise ConfigError(f"--view {self.target!r}: expected a recording path ending in .rrd, or serve[:PORT]")
        for name, low in (("world", 0), ("samples", 0), ("every", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"--view-{name} {value!r}: expected an integer >= {low}")


def parse_view(target: str | None, world: int = 0, samples: int = 64, every: int = 1) -> ViewerConfig | None:
    """The CLI's --view options as a ViewerConfig (None: no viewer)."""
    return None if target is None else ViewerConfig(target, world, samples, every)


def blueprint():
    """The viewer's layout: the worlds and the plan in one 3-D view, the latent's dimensions over time beside it."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="worlds and plan", origin="/", contents=["/world/**", "/plan/**"]),
            rrb.Vertical(
                rrb.TimeSeriesView(name="z~ (planner)", origin="/latent/z_tilde"),
                rrb.TimeSeriesView(name="g(e) (privileged)", origin="/latent/g_e"),
            ),
            column_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def cost_colours(costs: np.ndarray) -> np.ndarray:
    """(N, 4) RGBA in [0, 1] of sample costs (N,) by rank, green (lowest) to red (highest) (matplotlib's RdYlGn_r),
    non-finite costs grey: the fan's colours in the viewer and in render.plot_sample_fan."""
    from matplotlib import colormaps

    finite = np.isfinite(costs)
    rank = np.argsort(np.argsort(np.where(finite, costs, np.inf))) / max(len(costs) - 1, 1)
    rgba = colormaps["RdYlGn_r"](rank)
    rgba[~finite] = (0.5, 0.5, 0.5, 1.0)
    return rgba


class Viewer:
    """A Rerun stream of one evaluation's E worlds (see the module docstring). ``frame`` logs the worlds at a
    control step; ``control`` wraps the controller's call to log the picked world's plan too (evaluate calls
    it in place of ``ctrl()``)."""

    def __init__(self, robot: Robot, scene, context, config: ViewerConfig, task: str, name: str = "wpcanode"):
        try:
            import rerun as rr
        except ImportError as exc:
            raise ConfigError(f"--view: expected the rerun-sdk package (pip install 'wpcanode[view]'): {exc}") from None

        self.rr, self.robot, self.scene, self.config = rr, robot, scene, config
        if isinstance(context, (list, tuple)):  # one context per episode: the scene drawn is world 0's
            context = context[0]
        self.context = context if isinstance(context, str) else getattr(context, "text", str(context))
        self.rec = rr.RecordingStream(f"wpcanode-{robot.name}", recording_id=name)
        self.url = None
        layout = blueprint()
        serve = SERVE.match(config.target)
        if serve:
            port = int(serve.group(1) or 9090)
            grpc = self.rec.serve_relay(grpc_port=port + 1, default_blueprint=layout)
            rr.serve_web_viewer(web_port=port, open_browser=False, connect_to=grpc)
            self.url = f"http://127.0.0.1:{port}/?url={grpc}"
        else:
            Path(config.target).parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(config.target, default_blueprint=layout)
        self.rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for name, shapes in robot.view.scene_shapes(scene, self.context, task).items():
            self._log_shapes(f"world/scene/{name}", shapes, static=True)
        self.trail: list[np.ndarray] = []

    # -- logging ------------------------------------------------------------------------------------
    def _log_shapes(self, path: str, s: Shapes, static: bool = False) -> None:
        rr = self.rr
        n = len(s.centers)
        half = np.broadcast_to(np.asarray(s.half_sizes, np.float32), (n, 3))
        colors = np.broadcast_to(np.asarray(s.colors, np.uint8), (n, 3))
        quats = None if s.quaternions is None else np.asarray(s.quaternions, np.float32)
        if s.kind == "box":
            item = rr.Boxes3D(centers=s.centers, half_sizes=half, quaternions=quats, colors=colors, fill_mode="solid")
        elif s.kind == "ellipsoid":
            item = rr.Ellipsoids3D(centers=s.centers, half_sizes=half, quaternions=quats, colors=colors,
                                   fill_mode="solid")  # fmt: skip
        elif s.kind == "cylinder":
            item = rr.Cylinders3D(centers=s.centers, radii=half[:, 0], lengths=2 * half[:, 2], quaternions=quats,
                                  colors=colors, fill_mode="solid")  # fmt: skip
        else:
            raise ConfigError(f"shapes {path!r}: kind {s.kind!r}; expected box, ellipsoid or cylinder")
        self.rec.log(path, item, static=static)

    def _time(self, k: int) -> None:
        self.rec.set_time("step", sequence=k)
        self.rec.set_time("time", duration=k * self.scene.dt)

    def frame(self, k: int, x: np.ndarray, reference: np.ndarray, e: np.ndarray, u: np.ndarray | None = None) -> None:
        """Every world at control step k: states x (E, nx), reference positions (E, npos), privileged e (E, ne), the
        action u (E, nu) applied from there (None: none, the episode's end)."""
        if k % self.config.every:
            return
        rr, view = self.rr, self.robot.view
        self._time(k)
        for name, shapes in view.body_shapes(self.scene, x, e, u).items():
            self._log_shapes(f"world/bodies/{name}", shapes)
        self.rec.log("world/reference", rr.Points3D(view.lift(self.scene, reference), radii=0.01, colors=(230, 50, 50)))
        arrows = view.context_arrows(self.scene, x, e)
        if arrows is not None:
            self.rec.log("world/context", rr.Arrows3D(origins=arrows[0], vectors=arrows[1], colors=(60, 160, 230)))

    def control(self, k: int, env, ctrl):
        """ctrl()'s action, and for a learned planner (planning.controllers.LearnedMPPI) the picked world's sample
        fan, chosen plan and latent logged at step k."""
        import warp as wp

        from .planning.controllers import LearnedMPPI

        w = self.config.world
        if not isinstance(ctrl, LearnedMPPI) or k % self.config.every or w >= env.num_worlds:
            return ctrl()
        warm_start = wp.to_torch(ctrl.planner.nominal)[w].clone()  # on the device: no host copy before the plan
        action = ctrl()
        rr, lift = self.rr, self.robot.view.lift
        position = ctrl.model.layout.block("position")
        self._time(k)
        if position is not None and self.config.samples:
            paths, costs, plan = ctrl.sample_fan(w, warm_start, self.config.samples)
            a, b = position
            colours = (255 * cost_colours(costs)[:, :3]).astype(np.uint8)
            self.rec.log(
                "plan/samples", rr.LineStrips3D(lift(self.scene, paths[..., a:b]), radii=0.002, colors=colours)
            )
            self.rec.log(
                "plan/chosen", rr.LineStrips3D([lift(self.scene, plan[:, a:b])], radii=0.005, colors=(40, 40, 230))
            )
            self.trail.append(lift(self.scene, plan[0, a:b]))
            self.rec.log("plan/path", rr.LineStrips3D([np.asarray(self.trail)], radii=0.003, colors=(120, 120, 120)))
        for i, v in enumerate(wp.to_torch(ctrl.z)[w].tolist()):
            self.rec.log(f"latent/z_tilde/{i}", rr.Scalars(v))
        if not ctrl.model.end_to_end:
            import torch

            with torch.inference_mode():  # the model and the env share the device
                g = ctrl.model.encode(wp.to_torch(env.privileged)[w]).tolist()
            for i, v in enumerate(g):
                self.rec.log(f"latent/g_e/{i}", rr.Scalars(v))
        return action

    def close(self) -> None:
        """Flush the stream (a recording is complete on disk after this; a served one keeps serving until the
        process ends)."""
        self.rec.flush()
        if SERVE.match(self.config.target):
            _SERVING.append(self)  # the stream (and its relay) lives as long as a reference to it
        else:
            self.rec.disconnect()


_SERVING: list[Viewer] = []  # served viewers whose evaluation finished: they serve until the process ends


def keep_serving() -> None:
    """Block until Ctrl-C while a finished evaluation's viewer is served (the CLI's --view serve)."""
    import time

    if not _SERVING:
        return
    print(f"the viewer keeps serving at {_SERVING[-1].url}: Ctrl-C to stop", file=sys.stderr, flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass


def read_recording(path: str | Path) -> dict[str, dict]:
    """A recording read back with Rerun's own reader: per entity path, its logged rows (static ones counted under
    ``static``) and the sorted ``step`` values it was logged at."""
    import rerun as rr

    entities: dict[str, dict] = {}
    for chunk in rr.chunk.RrdReader(path).stream():
        entry = entities.setdefault(chunk.entity_path, {"rows": 0, "static": 0, "steps": set()})
        if chunk.is_static:
            entry["static"] += chunk.num_rows
            continue
        entry["rows"] += chunk.num_rows
        batch = chunk.to_record_batch()
        if "step" in batch.schema.names:
            entry["steps"].update(int(v) for v in batch.column("step").to_pylist() if v is not None)
    for entry in entities.values():
        entry["steps"] = sorted(entry["steps"])
    return entities
