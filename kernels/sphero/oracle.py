"""The rolling robot's part of the oracle rollouts (kernels/oracle.py): a rollout copies world e's true
pose and velocity and drives the sampled actions with the world's own control step (no camera noise),
the relative friction under the robot now held over the horizon (what a Phase 1 model with privileged
e_k knows); the cost is the learned model's (kernels/sphero/cost.py rolling_cost)."""

import warp as wp

from ..oracle import oracle_rollout_kernel
from .cost import rolling_cost
from .world import SpheroParams, control_step

wp.set_module_options({"enable_backward": False})


@wp.struct
class OracleModel:
    prm: SpheroParams
    floor_base: wp.array(dtype=float)
    floor_patch: wp.array3d(dtype=float)
    floor_patches: wp.array(dtype=wp.int32)
    world_floor: wp.array(dtype=wp.int32)


@wp.struct
class OracleWorlds:
    pose: wp.array(dtype=wp.vec3)
    velocity: wp.array(dtype=wp.vec2)
    privileged: wp.array2d(dtype=float)


@wp.struct
class RolloutState:
    p: wp.vec2
    v: wp.vec2
    heading: float
    mu: float  # the relative friction held


@wp.func
def start(model: OracleModel, worlds: OracleWorlds, e: int) -> RolloutState:
    s = RolloutState()
    pose = worlds.pose[e]
    s.p = wp.vec2(pose[0], pose[1])
    s.heading = pose[2]
    s.v = worlds.velocity[e]
    s.mu = worlds.privileged[e, 0]
    return s


@wp.func
def advance(model: OracleModel, worlds: OracleWorlds, s: RolloutState, u: wp.vec2, e: int, h: int) -> RolloutState:
    m = model
    p, v, heading = control_step(
        m.prm, m.floor_base, m.floor_patch, m.floor_patches, m.world_floor[e], u, s.p, s.v, s.heading, s.mu
    )
    out = RolloutState()
    out.p = p
    out.v = v
    out.heading = heading
    out.mu = s.mu
    return out


@wp.func
def state_cost(
    s: RolloutState,
    reference: wp.array3d(dtype=float),
    e: int,
    h: int,
    weights: wp.array(dtype=float),
    obstacles: wp.array2d(dtype=float),
) -> float:
    return rolling_cost(s.p, wp.vec2(wp.cos(s.heading), wp.sin(s.heading)), s.v, reference, e, h, weights, obstacles)


oracle_rollout = oracle_rollout_kernel(2, OracleModel, OracleWorlds, start, advance, state_cost)
