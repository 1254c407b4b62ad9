"""The sampled nonlinear plants (seed and rigid body): accurate ZOH integration, exact hover, bias
then clipping; the rigid body's rotation, Euler rates, heading, motor lag and drag."""
import dataclasses

import numpy as np
import pytest
import scipy.linalg
from quadmpc.codegen.config import load_config
from quadmpc.codegen.model import (
    IDX,
    VEHICLE_MODELS,
    dynamics_casadi,
    dynamics_numpy,
    euler_angles,
    euler_rates,
    hover_input,
    linearize,
    merge,
    rotation,
    thrust_axis,
    trim,
)
from quadmpc.firmware_sim.loop.disturbances import Gust
from quadmpc.firmware_sim.loop.plant import Plant
from scipy.integrate import solve_ivp

TS = 0.2


@pytest.fixture(scope="module", params=VEHICLE_MODELS)
def plant_config(request):
    """[plant] with each Python model: the tests taking it hold for both."""
    return dataclasses.replace(load_config().plant, model=request.param)


def rigid(**changes):
    """The default [plant] flown as the rigid body, with `changes`."""
    return dataclasses.replace(load_config().plant, model="rigid", **changes)


def test_rk4_matches_adaptive_integration_over_one_sample(plant_config):
    # Tilted, spinning and moving, with unequal rotors: every term of the dynamics is active,
    # including the gyroscopic coupling. Measured error with 20 substeps: 7e-11 (10 substeps:
    # 1.2e-9, the h^4 rate), so 1e-9 leaves margin yet catches too few substeps or a wrong
    # stage weight; the reference itself is good to ~1e-12.
    x0 = np.array([0.8, -0.6, 1.2, 0.3, -0.25, 2.0, 0.5, -0.3, 0.2, 1.0, 2.0, 3.0])
    u = np.array([0.9, 0.5, 0.8, 0.6])
    f = dynamics_numpy(plant_config, plant_config.model)
    ref = solve_ivp(lambda t, x: f(x, u), (0.0, TS), x0, method="RK45", rtol=1e-10, atol=1e-12)
    x1 = Plant(plant_config, TS).step(x0, u)
    np.testing.assert_allclose(x1, ref.y[:, -1], rtol=0, atol=1e-9)


def test_hover_input_keeps_hover_exactly(plant_config):
    # At trim every derivative is exactly zero in floating point, so the state must not drift
    # by a single bit over many samples (any yaw is a trim).
    xs, us = trim(plant_config)
    plant = Plant(plant_config, TS)
    for yaw in (0.0, 0.7):
        x = xs.copy()
        x[5] = yaw
        start = x.copy()
        for _ in range(50):
            x = plant.step(x, us)
        np.testing.assert_array_equal(x, start)


def test_step_does_not_modify_its_arguments(plant_config):
    x = np.array([0.1, 0.0, 0.0, 0.05, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    u = np.full(4, 0.8)
    x_copy, u_copy = x.copy(), u.copy()
    Plant(plant_config, TS, rotor_bias=-0.1).step(x, u)
    np.testing.assert_array_equal(x, x_copy)
    np.testing.assert_array_equal(u, u_copy)


X_TILTED = np.array([0.2, -0.1, 0.3, 0.1, -0.05, 0.4, 0.3, -0.2, 0.1, 0.5, -0.5, 1.0])


def test_bias_is_added_to_every_rotor(plant_config):
    # Away from the limits a bias of -0.1 is the same as commanding 0.1 less on every rotor.
    cmd = np.array([0.7, 0.8, 0.9, 0.6])
    biased = Plant(plant_config, TS, rotor_bias=-0.1).step(X_TILTED, cmd)
    shifted = Plant(plant_config, TS).step(X_TILTED, cmd - 0.1)
    np.testing.assert_allclose(biased, shifted, rtol=0, atol=1e-14)


@pytest.mark.parametrize("bias, cmd, applied", [
    (+0.1, [1.5, 0.7, 0.7, 0.7], [1.5, 0.8, 0.8, 0.8]),   # 1.6 clipped to u_max on rotor 1 only
    (-0.1, [0.0, 0.7, 0.7, 0.7], [0.0, 0.6, 0.6, 0.6]),   # -0.1 clipped to u_min on rotor 1 only
])
def test_plant_clips_after_adding_the_bias(plant_config, bias, cmd, applied):
    # Through the dynamics: the biased plant must move exactly like an unbiased plant given the
    # clipped input. Clipping before the bias (or not at all) would give 1.6 or -0.1 on rotor 1,
    # a thrust and moment difference of 2.8 N that changes the state by far more than 1e-14.
    biased = Plant(plant_config, TS, rotor_bias=bias).step(X_TILTED, np.array(cmd))
    expected = Plant(plant_config, TS).step(X_TILTED, np.array(applied))
    np.testing.assert_allclose(biased, expected, rtol=0, atol=1e-14)
    # the same plant with limits out of the way shows the clipping mattered
    wide = dataclasses.replace(plant_config, u_min=-1.0, u_max=2.0)
    unclipped = Plant(wide, TS, rotor_bias=bias).step(X_TILTED, np.array(cmd))
    assert np.abs(unclipped - expected).max() > 1e-4


def test_both_models_linearize_to_the_same_model_at_hover():
    # SPEC §1: the design is the same with either plant. The rigid body's Jacobians at yaw 0 are
    # the seed model's; away from yaw 0 its tilt acts in the heading frame (the thrust turns with
    # the heading), the seed model's in the world frame.
    p = load_config().plant
    xs, us = trim(p)
    for seed, rigid_body in zip(linearize(p, xs, us, "seed"), linearize(p, xs, us, "rigid")):
        np.testing.assert_array_equal(rigid_body, seed)
    yaw = 0.7
    xs[IDX["yaw"]] = yaw
    A_seed, _ = linearize(p, xs, us, "seed")
    A_rigid, _ = linearize(p, xs, us, "rigid")
    tilt = np.ix_([IDX["vx"], IDX["vy"]], [IDX["pitch"], IDX["roll"]])
    Rz = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    np.testing.assert_allclose(A_seed[tilt], [[p.gravity, 0.0], [0.0, -p.gravity]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(A_rigid[tilt], Rz @ A_seed[tilt], rtol=0, atol=1e-15)


@pytest.mark.parametrize("model", VEHICLE_MODELS)
def test_the_thrust_axis_is_the_third_column_of_the_rotation(model):
    # the closed form the dynamics use against the product of the elementary rotations
    rng = np.random.default_rng(4)
    for roll, pitch, yaw in rng.uniform(-3.0, 3.0, (50, 3)):
        R = rotation(roll, pitch, yaw, model)
        np.testing.assert_allclose(R.T @ R, np.eye(3), rtol=0, atol=1e-15)
        np.testing.assert_allclose(thrust_axis(roll, pitch, yaw, model), R[:, 2], rtol=0, atol=1e-15)
    # SPEC §1's seed: R e_z = [sin b, -sin a cos b, cos a cos b], whatever the yaw
    np.testing.assert_allclose(rotation(0.3, 0.2, 1.0, "seed")[:, 2],
                               [np.sin(0.2), -np.sin(0.3) * np.cos(0.2), np.cos(0.3) * np.cos(0.2)], atol=1e-15)


def test_the_rigid_rotation_is_z_y_x_and_its_angles_invert_it():
    # body x forward, y left, z up: at yaw 90 deg body x points along world y and body y along
    # world -x; a positive roll tips body z towards body -y, which is then world +x
    np.testing.assert_allclose(rotation(0.0, 0.0, np.pi / 2, "rigid") @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rotation(0.1, 0.0, np.pi / 2, "rigid") @ [0, 0, 1],
                               [np.sin(0.1), 0.0, np.cos(0.1)], atol=1e-15)
    rng = np.random.default_rng(5)
    for angles in rng.uniform([-3.1, -1.5, -3.1], [3.1, 1.5, 3.1], (50, 3)):
        np.testing.assert_allclose(euler_angles(rotation(*angles, "rigid")), angles, rtol=0, atol=1e-12)


def test_the_euler_rates_turn_the_rotation_by_the_body_rates():
    # R' = R [w]x for body rates w: the angles advanced by W(theta) w dt give the rotation R
    # advanced by the body-frame rotation exp([w]x dt), to second order in dt
    rng = np.random.default_rng(6)
    dt = 1e-6
    for _ in range(20):
        angles, w = rng.uniform(-1.2, 1.2, 3), rng.normal(size=3)
        rates = np.array(euler_rates(w, angles[0], angles[1], "rigid"))
        turned = rotation(*(angles + dt * rates), "rigid")
        skew = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
        np.testing.assert_allclose(turned, rotation(*angles, "rigid") @ scipy.linalg.expm(skew * dt),
                                   rtol=0, atol=1e-11)
    np.testing.assert_array_equal(euler_rates(w, 0.4, 0.3, "seed"), w)     # the seed: theta' = w


def test_the_rigid_numpy_twin_matches_casadi():
    p = rigid()
    f, fc = dynamics_numpy(p, "rigid"), dynamics_casadi(p, "rigid")
    rng = np.random.default_rng(7)
    for _ in range(20):
        x, u = rng.normal(size=12), rng.uniform(0, 1.5, 4)
        np.testing.assert_allclose(f(x, u), np.array(fc(x, u)).ravel(), rtol=0, atol=1e-12)


def _fly(plant, x0, u, samples):
    """States (samples + 1, state_size) of `plant` from x0 (12,) under the held command u (4,)."""
    x = plant.initial_state(x0)
    xs = [x]
    for k in range(samples):
        x = plant.step(x, u, k * plant.Ts)
        xs.append(x)
    return np.array(xs)


@pytest.mark.parametrize("model, moves, still", [("rigid", "vy", "vx"), ("seed", "vx", "vy")])
def test_a_pitch_command_at_yaw_90_accelerates_along_the_heading(model, moves, still):
    # At yaw 90 deg body x is world y. The x subsystem's rotor pattern pitches the vehicle nose
    # down towards body x: the rigid body accelerates along world y; the seed model, whose thrust
    # ignores the yaw, along world x.
    p = dataclasses.replace(load_config().plant, model=model)
    x0 = np.zeros(12)
    x0[IDX["yaw"]] = np.pi / 2
    u = merge(p, {"x": 0.1, "y": 0.0, "z": 0.0, "yaw": 0.0})
    x = _fly(Plant(p, TS), x0, u, 5)[-1]
    assert x[IDX["pitch"]] > 0.01 and x[IDX[moves]] > 0.01
    assert abs(x[IDX[still]]) < 1e-15 * x[IDX[moves]] + 1e-18


def test_motor_lag_is_a_first_order_step_response():
    # From hover, every rotor's command steps by du at t = 0. The rotors follow as
    # du (1 - e^(-t/tau)), so the climb accelerates by c (1 - e^(-t/tau)) with c = 4 k_F du / m:
    # vz = c (t - tau (1 - e^(-t/tau))), pz = c (t^2/2 - tau t + tau^2 (1 - e^(-t/tau))).
    tau, du, Ts = 0.05, 0.1, 0.01
    p = rigid(motor_time_constant_s=tau)
    plant = Plant(p, Ts)
    assert plant.state_size == 16
    xs = _fly(plant, np.zeros(12), hover_input(p) + du, 40)
    t = Ts * np.arange(41)
    decay = np.exp(-t / tau)
    np.testing.assert_allclose(xs[:, 12:], hover_input(p) + du * (1 - decay)[:, None], rtol=0, atol=1e-14)
    # one time constant in: 1 - 1/e of the step
    assert (xs[5, 12] - hover_input(p)[0]) / du == pytest.approx(1 - np.exp(-1), abs=1e-12)
    c = 4 * p.k_F * du / p.mass
    np.testing.assert_allclose(xs[:, IDX["vz"]], c * (t - tau * (1 - decay)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(xs[:, IDX["pz"]], c * (t ** 2 / 2 - tau * t + tau ** 2 * (1 - decay)), rtol=0,
                               atol=1e-12)
    # without the lag the thrust is there at once: ahead by c tau at the end
    instant = _fly(Plant(rigid(), Ts), np.zeros(12), hover_input(p) + du, 40)
    assert instant[-1, IDX["vz"]] - xs[-1, IDX["vz"]] == pytest.approx(c * tau * (1 - decay[-1]), abs=1e-12)


HOVER_AT_YAW_90 = np.zeros(12)
HOVER_AT_YAW_90[IDX["yaw"]] = np.pi / 2


def test_linear_drag_acts_along_the_body_axes():
    # Level at yaw 90 deg, body x is world y: with linear drag c on body x only, a world-y
    # velocity decays as e^(-c t / m) and a world-x velocity (along body -y) keeps its speed.
    c = 2.0
    p = rigid(drag_linear=(c, 0.0, 0.0))
    x0 = HOVER_AT_YAW_90.copy()
    x0[IDX["vx"]], x0[IDX["vy"]] = 1.5, 2.0
    xs = _fly(Plant(p, TS), x0, np.full(4, hover_input(p)), 25)
    t = TS * np.arange(26)
    np.testing.assert_allclose(xs[:, IDX["vy"]], 2.0 * np.exp(-c * t / p.mass), rtol=1e-10)
    np.testing.assert_allclose(xs[:, IDX["vx"]], 1.5, rtol=0, atol=1e-12)
    np.testing.assert_allclose(xs[:, IDX["vz"]], 0.0, rtol=0, atol=1e-12)


def test_quadratic_drag_decelerates_as_one_over_time():
    # Quadratic drag c2 on body y only (world -x at yaw 90 deg): a speed v0 along it falls as
    # v0 / (1 + c2 v0 t / m).
    c2, v0 = 0.8, 3.0
    p = rigid(drag_quadratic=(0.0, c2, 0.0))
    x0 = HOVER_AT_YAW_90.copy()
    x0[IDX["vx"]] = -v0
    xs = _fly(Plant(p, TS), x0, np.full(4, hover_input(p)), 25)
    t = TS * np.arange(26)
    np.testing.assert_allclose(-xs[:, IDX["vx"]], v0 / (1 + c2 * v0 * t / p.mass), rtol=1e-9)
    np.testing.assert_allclose(xs[:, IDX["vy"]], 0.0, rtol=0, atol=1e-12)


def test_a_steady_push_against_drag_reaches_the_terminal_velocity():
    # A world-y gust F on the level vehicle at yaw 90 deg pushes along body x against
    # c1 v + c2 v^2: the speed settles at the positive root of c2 v^2 + c1 v - F.
    c1, c2, F = 0.5, 0.3, 4.0
    p = rigid(drag_linear=(c1, 9.0, 9.0), drag_quadratic=(c2, 9.0, 9.0))
    plant = Plant(p, TS, gusts=(Gust(t_s=0.0, duration_s=1e3, force=(0.0, F, 0.0)),))
    xs = _fly(plant, HOVER_AT_YAW_90, np.full(4, hover_input(p)), 300)   # 60 s: 17 time constants
    terminal = (-c1 + np.sqrt(c1 ** 2 + 4 * c2 * F)) / (2 * c2)
    assert xs[-1, IDX["vy"]] == pytest.approx(terminal, rel=1e-7)
    assert abs(xs[-1, IDX["vx"]]) < 1e-12 and abs(xs[-1, IDX["vz"]]) < 1e-12
