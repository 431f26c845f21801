"""The quadrotor scene: strict keys, types and ranges with one-line errors, overrides, the [mppi] table."""

import pytest

from wpcanode.core.config import ConfigError
from wpcanode.robots.quadrotor.scene import load_scene


def test_default_scene_and_vehicles():
    s = load_scene()
    assert s.vehicle.name == "generic-1kg" and s.vehicle.mass == 1.0
    assert s.episode_steps == 250
    assert load_scene(vehicle="crazyflie").vehicle.mass == pytest.approx(0.032)


@pytest.mark.parametrize(
    "override, match",
    [
        (["vehicle.mass=-1.0"], r"generic-1kg.toml.mass = -1.0: expected a positive number"),
        (["vehicle.mas=1.0"], r"generic-1kg.toml.mas: unknown key; expected one of name, mass"),
        (["simulation.substeps=0"], r"quadrotor.toml.simulation.substeps = 0: expected a positive number"),
        (["simulation.substeps=2.5"], r"simulation.substeps: expected an integer"),
        (["task.centre=[0, 0]"], r"task.centre: expected a list of 3 values, got 2"),
        (["simulation.sub_steps=3"], r"simulation.sub_steps: unknown key"),
        (["task.duration=5.01"], r"task.duration = 5.01: expected a whole number of control steps"),
        (["simulation.dt=1.5"], r"task.final_window = 1.0 s, task.duration = 5.0 s: expected both at least one"),
        (["vehicle.mass=1e-300"], r"mass: expected a finite number that float32 holds"),
        (["vehicle.inertia=[1e39, 1e-3, 1e-3]"], r"inertia\[0\]: expected a finite number that float32 holds"),
        (["vehicle.motor_spin=['cw', 'cw', 'cw', 'up']"], r"motor_spin = 'up': expected 'cw' or 'ccw'"),
        (
            ["vehicle.action_high=[40.0, 10.0, 10.0, 3.0]"],
            r"action_high\[0\] = 40.0: expected at most the motors' total 25.000 N",
        ),
        (["collect.thrust_ratio=[0.5, 3.0]"], r"collect.thrust_ratio / rate_max give actions"),
        (["pid.velocity_kp=nan"], r"pid.velocity_kp: expected a list"),
        (["nonsense"], r"--set 'nonsense': expected key=value"),
    ],
)
def test_bad_values_name_the_field(override, match):
    with pytest.raises(ConfigError, match=match) as err:
        load_scene(overrides=override)
    assert "\n" not in str(err.value)


def test_unknown_scene_or_vehicle():
    with pytest.raises(
        ConfigError, match="no such quadrotor scene; expected a .toml path or one of obstacles, quadrotor"
    ):
        load_scene("quadcopter")
    with pytest.raises(
        ConfigError, match="no such quadrotor vehicle; expected a .toml path or one of crazyflie, generic-1kg"
    ):
        load_scene(vehicle="hexa")


def test_scene_file_from_a_path(tmp_path):
    from wpcanode.robot import scenes_dir

    text = (scenes_dir("quadrotor") / "quadrotor.toml").read_text().replace("substeps = 10", "substeps = 20")
    path = tmp_path / "mine.toml"
    path.write_text(text)
    assert load_scene(str(path)).simulation.substeps == 20
    path.write_text(text + "\n[extra]\nx = 1\n")
    with pytest.raises(ConfigError, match=r"mine.toml.extra: unknown key"):
        load_scene(str(path))
    path.write_text("name = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_scene(str(path))


def test_overrides_reach_the_scene_and_vehicle():
    s = load_scene(overrides=["simulation.substeps=20", "vehicle.mass=1.2", "winds.sinusoid.mean=2.0"])
    assert s.simulation.substeps == 20 and s.vehicle.mass == 1.2 and s.winds.sinusoid.mean == 2.0


def test_mppi_table_is_one_planner_config_with_task_overrides():
    """The [mppi] table: the cost weights beside the settings (so --set reaches them), the noise from the
    vehicle's hover thrust, and per-task overrides for one kind of planner only."""
    s = load_scene(overrides=["mppi.w_position=3.0", "mppi.num_samples=64"], vehicle="crazyflie")
    m = s.mppi
    assert m.num_samples == 64 and m.cost == {"w_position": 3.0, "w_attitude": 0.05, "w_velocity": 0.0}
    assert m.noise_sigma[0] == pytest.approx(0.25 * s.vehicle.hover_thrust) and m.noise_sigma[1:] == (0.7, 0.7, 0.7)
    assert m.for_task("circle", learned=True).cost["w_velocity"] == 0.5
    assert m.for_task("circle", learned=False).cost["w_velocity"] == 0.0 and m.for_task("goal", learned=False) is m
    goal = m.for_task("goal", learned=True)  # the learned planners' own attitude weight; the temperature rule
    assert (goal.ess_scale, goal.ess_exponent, goal.cost["w_attitude"], goal.cost["w_position"]) == (1.0, 0.5, 0.5, 3.0)
    assert m.for_task("circle", learned=True).ess_scale == 0.15 and m.for_task("circle", learned=False).ess_scale == 1.0
    integral = [m.for_task(t, learned).integral_gain for t in ("goal", "circle") for learned in (True, False)]
    assert integral == [0.005, 0.0, 0.01, 0.0]  # integral action for the learned planners alone
    over = load_scene(overrides=["mppi.tasks.goal.horizon=30", "mppi.tasks.goal.oracle.w_attitude=0.2"]).mppi
    assert (
        over.for_task("goal", learned=True).horizon == 30
        and over.for_task("goal", learned=True).cost["w_attitude"] == 0.5
    )
    assert over.for_task("goal", learned=False).cost["w_attitude"] == 0.2 and over.for_task("goal", False).horizon == 30


@pytest.mark.parametrize(
    "override, match",
    [
        (["mppi.tasks.hover.w_velocity=1.0"], r"mppi.tasks.hover: unknown task; expected one of goal, circle"),
        (
            ["mppi.tasks.circle.learned.w_speed=1.0"],
            r"mppi.tasks.circle.w_speed: unknown key; expected an \[mppi\] setting or one of the cost weights",
        ),
        (["mppi.tasks.circle.learned.horizon=0"], r"mppi.tasks.circle.horizon = 0: expected a positive number"),
        (["mppi.thrust_sigma_ratio=-1"], r"mppi.thrust_sigma_ratio = -1: expected a positive number"),
        (["mppi.rate_sigma=[0.7]"], r"mppi.rate_sigma = \[0.7\]: expected a list of 3 numbers"),
        (["mppi.noise_correlation=1.0"], r"noise_correlation = 1.0: expected a number in \[0, 1\), 1 excluded"),
        (["mppi.rollouts=gpu"], r"rollouts = 'gpu': expected auto, warp or torch"),
    ],
)
def test_bad_mppi_values_name_the_field(override, match):
    with pytest.raises(ConfigError, match=match) as err:
        load_scene(overrides=override)
    assert "\n" not in str(err.value)
