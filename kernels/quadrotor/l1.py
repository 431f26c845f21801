"""DATT's L1 adaptive estimate of the wind (Huang et al., DATT, 2023; shared/REFERENCE.md sec. 3):
a velocity predictor driven by gravity, the commanded thrust and the current estimate, and a
piecewise-constant adaptation law that turns the predictor's error into the disturbance, low-pass
filtered. Per world, after every control step of length dt, with v the measured velocity and
f = R(q) [0, 0, T / m] the commanded thrust's acceleration:

    a_hat = g + f - d_t + A (v_hat - v);   v_hat += a_hat dt
    d_t = e^{A dt} (v_hat - v) / Phi,  Phi = (e^{A dt} - 1) / A
    d_hat = -(1 - alpha) d_t + alpha d_hat

d_hat (m/s^2) estimates the disturbance acceleration (the wind force over the mass); A < 0 and
alpha in [0, 1) are the estimator's gain and filter (DATT's simulation: A = -0.01, alpha = 0.99)."""

import warp as wp

from .world import QuadrotorParams

wp.set_module_options({"enable_backward": False})


@wp.kernel
def l1_reset(
    # Data in:
    mask: wp.array(dtype=wp.int32),
    x: wp.array2d(dtype=float),
    # Data out:
    v_hat_out: wp.array(dtype=wp.vec3),
    d_t_out: wp.array(dtype=wp.vec3),
    d_hat_out: wp.array(dtype=wp.vec3),
):
    """The predictor at the measured velocity, no disturbance, for the worlds in ``mask``."""
    e = wp.tid()
    if mask[e] != 0:
        v_hat_out[e] = wp.vec3(x[e, 3], x[e, 4], x[e, 5])
        d_t_out[e] = wp.vec3(0.0)
        d_hat_out[e] = wp.vec3(0.0)


@wp.kernel
def l1_update(
    # Model:
    params: wp.array(dtype=QuadrotorParams),
    vehicle: wp.array(dtype=wp.int32),
    gain: float,  # A, 1/s (< 0)
    alpha: float,
    dt: float,
    # Data in:
    x: wp.array2d(dtype=float),  # (E, 13) the state after the step: [p, v, q xyzw, w]
    command: wp.array(dtype=wp.vec4),  # (E,) the command applied over the step: [T, wx, wy, wz]
    # Data in/out:
    v_hat: wp.array(dtype=wp.vec3),
    d_t: wp.array(dtype=wp.vec3),
    d_hat: wp.array(dtype=wp.vec3),
):
    e = wp.tid()
    prm = params[vehicle[e]]
    v = wp.vec3(x[e, 3], x[e, 4], x[e, 5])
    q = wp.quat(x[e, 6], x[e, 7], x[e, 8], x[e, 9])
    f = wp.quat_rotate(q, wp.vec3(0.0, 0.0, command[e][0] / prm.mass))
    g = wp.vec3(0.0, 0.0, -prm.gravity)
    a_hat = g + f - d_t[e] + gain * (v_hat[e] - v)
    vh = v_hat[e] + a_hat * dt
    decay = wp.exp(gain * dt)
    phi = (decay - 1.0) / gain
    dt_new = (decay / phi) * (vh - v)
    v_hat[e] = vh
    d_t[e] = dt_new
    d_hat[e] = -(1.0 - alpha) * dt_new + alpha * d_hat[e]
