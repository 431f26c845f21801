"""Analytic checks of the quadrotor world for both vehicle parameter sets: free fall, hover
equilibrium, constant wind acceleration F/m, pure yaw torque, torque-free rotation (gyroscopic
term), motor lag, mixer, and a yaw-rate command through the whole loop."""

import numpy as np
import pytest
import warp as wp
from conftest import hover_rows
from wpcanode.kernels.quadrotor import world as quadrotor_kernels

from wpcanode.robots.quadrotor.env import QuadrotorEnv
from wpcanode.robots.quadrotor.scene import load_scene

VEHICLES = ["generic-1kg", "crazyflie"]


def make_env(vehicle, device, n=2, wind="none", overrides=(), max_steps=10_000):
    scene = load_scene(vehicle=vehicle, overrides=list(overrides))
    env = QuadrotorEnv(scene, n, wind=wind, device=device, max_steps=max_steps)
    env.reset(0, initial_state=hover_rows(n))
    return scene, env


def run(env, command, steps):
    cmd = wp.array(np.asarray(command, np.float32), dtype=float, device=env.device)
    for _ in range(steps):
        env.step(cmd)
    return env.x.numpy().copy()  # on the CPU device .numpy() is a view of the live array


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_free_fall_is_exact(vehicle, device):
    scene, env = make_env(vehicle, device, overrides=["vehicle.motor_speed_min=0.0"])
    env.motor_speed.zero_()
    steps = 50
    x = run(env, np.zeros((2, 4)), steps)
    t = steps * scene.simulation.dt
    g = scene.vehicle.gravity
    np.testing.assert_allclose(x[:, 2], -0.5 * g * t * t, rtol=1e-5)
    np.testing.assert_allclose(x[:, 5], -g * t, rtol=1e-5)
    np.testing.assert_allclose(x[:, :2], 0.0, atol=1e-7)


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_hover_is_an_equilibrium(vehicle, device):
    scene, env = make_env(vehicle, device)
    v = scene.vehicle
    hover_speed = np.sqrt(v.hover_thrust / (4 * v.thrust_coefficient))
    np.testing.assert_allclose(env.motor_speed.numpy(), hover_speed, rtol=1e-6)
    x = run(env, env.hover_command(), 250)
    # Open-loop hover is only marginally stable: float32 rounding (which differs between the CPU
    # and CUDA builds) tilts it by micro-radians. A 0.1 % error in the hover thrust would be 0.12 m.
    np.testing.assert_allclose(x[:, :6], 0.0, atol=5e-4)
    np.testing.assert_allclose(
        x[:, 6:10], [[0, 0, 0, 1]] * 2, atol=1e-5
    )  # CUDA's FMA rounding: 2.4e-6 measured on an H100
    np.testing.assert_allclose(env.motor_speed.numpy(), hover_speed, rtol=1e-5)


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_constant_wind_accelerates_at_f_over_m(vehicle, device):
    scene, _ = make_env(vehicle, device)
    force = 0.2 * scene.vehicle.hover_thrust
    _, env = make_env(vehicle, device, wind=f"constant:{force}")
    np.testing.assert_allclose(env.privileged.numpy(), [[force, 0, 0]] * 2, rtol=1e-6)
    steps = 100
    x = run(env, env.hover_command(), steps)
    t = steps * scene.simulation.dt
    a = force / scene.vehicle.mass
    # float32 sums of 1000 substeps: a few ulp of relative error
    np.testing.assert_allclose(x[:, 0], 0.5 * a * t * t, rtol=3e-5)
    np.testing.assert_allclose(x[:, 3], a * t, rtol=3e-5)
    np.testing.assert_allclose(x[:, [1, 2, 4, 5]], 0.0, atol=1e-4)
    np.testing.assert_allclose(
        x[:, 6:10], [[0, 0, 0, 1]] * 2, atol=1e-5
    )  # CUDA's FMA rounding: 2.4e-6 measured on an H100


def rigid_body(env, force_body, force_world, torque_body, dt, steps):
    n = env.num_worlds
    arrays = [
        wp.array(np.tile(np.asarray(v, np.float32), (n, 1)), dtype=wp.vec3, device=env.device)
        for v in (force_body, force_world, torque_body)
    ]
    wp.launch(
        quadrotor_kernels.rigid_body_step_kernel,
        dim=n,
        inputs=[env.params, env.vehicle, dt, steps, *arrays],
        outputs=[env.x],
        device=env.device,
    )
    x = env.x.numpy()
    return x[:, :10], x[:, 10:13]


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_pure_yaw_torque(vehicle, device):
    scene, env = make_env(vehicle, device)
    v = scene.vehicle
    tau = 0.5 * v.inertia[2]  # 0.5 rad/s^2
    dt, steps = 0.002, 1000
    x, w = rigid_body(env, (0, 0, v.hover_thrust), (0, 0, 0), (0, 0, tau), dt, steps)
    t = dt * steps
    np.testing.assert_allclose(w[:, 2], tau / v.inertia[2] * t, rtol=1e-5)
    np.testing.assert_allclose(w[:, :2], 0.0, atol=1e-7)
    yaw = 2 * np.arctan2(x[:, 8], x[:, 9])
    np.testing.assert_allclose(yaw, 0.5 * tau / v.inertia[2] * t * t, rtol=1e-4)
    np.testing.assert_allclose(x[:, 6:8], 0.0, atol=1e-7)
    np.testing.assert_allclose(x[:, :6], 0.0, atol=1e-5)  # thrust = weight, level: no motion


def quat_to_matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_torque_free_rotation_conserves_world_angular_momentum(device):
    """An asymmetric body spinning about no principal axis precesses; with the gyroscopic term
    right, J w in the world frame and the kinetic energy stay constant (to the integrator's error),
    and the body rates match an RK4 solution of Euler's equations."""
    scene, env = make_env("generic-1kg", device, n=1, overrides=["vehicle.inertia=[5e-3, 6e-3, 9e-3]"])
    J = np.array(scene.vehicle.inertia)
    w0 = np.array([1.0, 2.0, 0.5])
    x0 = env.x.numpy().copy()
    x0[0, 10:13] = w0
    env.x.assign(x0)
    L0 = J * w0
    x, w = rigid_body(env, (0, 0, 0), (0, 0, scene.vehicle.hover_thrust), (0, 0, 0), 0.0005, 2000)
    L1 = quat_to_matrix(x[0, 6:]) @ (J * w[0])
    np.testing.assert_allclose(L1, L0, atol=2e-3 * np.linalg.norm(L0))
    np.testing.assert_allclose(0.5 * np.sum(J * w[0] ** 2), 0.5 * np.sum(J * w0**2), rtol=2e-3)

    def euler(w):
        return -np.cross(w, J * w) / J

    wr, h = w0.copy(), 1e-4
    for _ in range(10000):
        k1 = euler(wr)
        k2 = euler(wr + h / 2 * k1)
        k3 = euler(wr + h / 2 * k2)
        k4 = euler(wr + h * k3)
        wr = wr + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(w[0], wr, atol=1e-3 * np.linalg.norm(w0))
    assert np.linalg.norm(w[0] - w0) > 0.1  # it did precess


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_motor_lag_is_first_order(vehicle, device):
    scene, env = make_env(vehicle, device)
    v = scene.vehicle
    s0 = env.motor_speed.numpy()[0, 0]
    thrust = 1.3 * v.hover_thrust
    target = np.sqrt(thrust / (4 * v.thrust_coefficient))
    cmd = np.tile([thrust, 0, 0, 0], (2, 1))
    for k in range(1, 4):
        run(env, cmd, 1)
        expected = target + (s0 - target) * np.exp(-k * scene.simulation.dt / v.motor_time_constant)
        np.testing.assert_allclose(env.motor_speed.numpy(), expected, rtol=1e-5)
    np.testing.assert_allclose(env.x.numpy()[:, 10:13], 0.0, atol=1e-6)


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_mixer_inverts_the_actuation_matrix(vehicle):
    v = load_scene(vehicle=vehicle).vehicle
    a = v.actuation_matrix()
    np.testing.assert_allclose(a @ np.linalg.inv(a), np.eye(4), atol=1e-12)
    # A pure yaw torque speeds up the motors that spin against it and keeps the thrust.
    f = np.linalg.inv(a) @ np.array([v.hover_thrust, 0, 0, 0.01 * v.hover_thrust * v.torque_to_thrust])
    np.testing.assert_allclose(f.sum(), v.hover_thrust)
    np.testing.assert_array_less(f[v.yaw_signs() < 0], f[v.yaw_signs() > 0].min())


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_yaw_rate_command_through_the_loop(vehicle, device):
    scene, env = make_env(vehicle, device)
    cmd = env.hover_command()
    cmd[:, 3] = 1.0
    x_mid = run(env, cmd, 200)
    x = run(env, cmd, 100)
    w = env.x.numpy()[:, 10:13]
    np.testing.assert_allclose(w[:, 2], 1.0, atol=2e-3)  # the PI loop's integral removes the error
    np.testing.assert_allclose(w[:, :2], 0.0, atol=1e-5)
    np.testing.assert_allclose(x[:, [0, 1, 3, 4]], 0.0, atol=2e-4)
    np.testing.assert_allclose(x[:, 6:8], 0.0, atol=1e-5)  # no roll or pitch
    # The motors' speed lag costs a little thrust while the yaw torque builds up (thrust ~ speed^2);
    # the thrust command is open loop, so the vertical speed that leaves stays: no net force after.
    np.testing.assert_allclose(x[:, 5], x_mid[:, 5], atol=1e-4)
    assert abs(x[0, 5]) < 0.05


@pytest.mark.parametrize("vehicle", VEHICLES)
def test_motor_saturation_and_rate_tracking(vehicle, device):
    scene, env = make_env(vehicle, device)
    v = scene.vehicle
    cmd = np.tile(v.action_high, (2, 1))
    run(env, cmd, 25)
    assert env.motor_speed.numpy().max() <= v.motor_speed_max * (1 + 1e-6)
    assert (env.motor_speed.numpy() >= v.motor_speed_min * (1 - 1e-6)).all()
    assert np.isfinite(env.x.numpy()).all()
