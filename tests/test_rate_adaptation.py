"""The estimator's noise adaptation ([estimator] rate_levels, noise_levels; codegen/estimator.py):
the gain follows the gyro's noise, or every sensor's on x and y, the generated C takes the twin's
steps, and the nominal level is left alone.

Scenario: t1_all on the flight profile (configs/flight.toml), the plant's state measured with SPEC
§7's nominal noise, ten times that, or with its rates at the stress level (0.2 rad/s, 40x the
designed sigma).
"""
import dataclasses

import numpy as np
import pytest
from conftest import SCENARIOS
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.loop.campaign import fly_record, load_campaign, run_final_error
from quadmpc.firmware_sim.loop.plant import Plant
from quadmpc.firmware_sim.loop.scenario import load_scenario
from quadmpc.firmware_sim.loop.sensors import Noise, measurement_error
from quadmpc.firmware_sim.reference.linear import ReferenceController

NOMINAL = Noise(rate=0.005, angle=0.003, velocity=0.02, position=0.01)     # SPEC §7


@pytest.fixture(scope="module")
def flight():
    return design(load_config("flight"))


def lockstep(d, noise: Noise, steps: int = 50, real: str = "double"):
    """The twin flies t1_all with the measured state noisy (`noise`, as a scenario's [noise]);
    the C build of `real` gets the same measurements. Rows: (twin result, C result, twin levels per axis)."""
    sc = load_scenario(SCENARIOS / "t1_all.toml")
    py, c = ReferenceController(d), CController(generated_dir(d.config, real))
    py.reset()
    c.reset()
    plant, x = Plant(d.config.plant, d.config.Ts), sc.x0_vector()
    err = measurement_error(noise, (), d.config.Ts, steps)
    rows = []
    for k in range(steps):
        ref = sc.reference(k * d.config.Ts)
        xm = x + err[k]
        rp, rc = py.step(xm, ref), c.step(xm, ref)
        rows.append((rp, rc, dict(py.level)))
        x = plant.step(x, rp.u)
    return rows


def test_noisy_gyro_raises_the_level_and_the_c_takes_the_twins_steps(flight):
    """Rates at 0.2 rad/s: x, y and yaw move to a gain for a noisier gyro within 2 s and fly the
    top levels (the predicted rate innovation at level 5 is 0.11 rad/s, the measured noise 0.2);
    the C double build has the twin's statuses, iterations and axis inputs (1e-6) at every step,
    so it chose the same levels."""
    rows = lockstep(flight, dataclasses.replace(NOMINAL, rate=0.2, seed=3))
    for a in ("x", "y", "yaw"):
        assert min(k for k, (_, _, lv) in enumerate(rows) if lv[a] >= 4) <= 10, a
        assert np.median([lv[a] for _, _, lv in rows[10:]]) >= 5, a
    assert all(lv["z"] == 0 for _, _, lv in rows)
    assert_c_equals_twin(rows)


def test_a_noisy_gyro_is_not_taken_for_a_noisy_vehicle():
    """Run 428 of t1_rate_noise_c (0.2 rad/s on the gyro, the campaign's dispersions): near the
    reference the angle, velocity and position innovations briefly run above the first noise
    level's prediction while the rate's level is at 5, more than GYRO_ALONE above it. The gyro is the
    noisy sensor, so x keeps its rate level: the run ends within 0.15 m (measured 0.05 m; taking
    the noise level, whose gain believes a gyro only 2x noisier than designed, it ended 0.37 m off
    after a tilt of 0.097 rad) and the tilt stays within 0.045 rad, in the generated C."""
    r = fly_record(load_campaign("t1_rate_noise_c"), 428)
    assert run_final_error(r["metrics"]) <= 0.15
    assert max(r["metrics"]["max_abs_roll_rad"], r["metrics"]["max_abs_pitch_rad"]) <= 0.045


def assert_c_equals_twin(rows):
    for rp, rc, _ in rows:
        assert list(rp.status) == list(rc.status) and list(rp.iterations) == list(rc.iterations)
        assert np.abs(rp.v - rc.v).max() <= 1e-6


def attitude_errors(d, noise: Noise, seeds=range(1, 11), steps: int = 50) -> tuple[np.ndarray, float]:
    """The twin flies t1_all with `noise` drawn from each seed: the rms over x and y of its rate and
    angle estimate errors (2,) after the first second, and the rms of the true tilt (roll, pitch)."""
    sc = load_scenario(SCENARIOS / "t1_all.toml")
    errors, tilt = [], []
    for seed in seeds:
        py = ReferenceController(d)
        plant, x = Plant(d.config.plant, d.config.Ts), sc.x0_vector()
        err = measurement_error(dataclasses.replace(noise, seed=seed), (), d.config.Ts, steps)
        for k in range(steps):
            r = py.step(x + err[k], sc.reference(k * d.config.Ts))
            if k >= 5:
                for a in ("x", "y"):
                    errors.append(py.xhat[a][:2] - x[list(d.axes[a].sub.index)[:2]])
                tilt.extend(x[3:5])
            x = plant.step(x, r.u)
    return np.sqrt(np.mean(np.square(errors), axis=0)), float(np.sqrt(np.mean(np.square(tilt))))


TEN_X = Noise(seed=3, rate=0.05, angle=0.03, velocity=0.2, position=0.1)


def test_every_sensor_noisy_takes_the_noise_levels_on_x_and_y(flight):
    """Ten times the nominal noise on every sensor: the angles are no better than the gyro, so x
    and y fly a noise level (a gain for every sensor noisier) after the first second, mostly the
    one for 8x (10x lies between 8 and 16), where yaw, without noise levels, adapts its rate level;
    the C double build takes the twin's steps."""
    rows = lockstep(flight, TEN_X)
    k = flight.axes["x"].estimator.rate_levels
    for a in ("x", "y"):
        assert all(lv[a] > k for _, _, lv in rows[5:]), a
        assert np.median([lv[a] for _, _, lv in rows[5:]]) == k + 3, a
    assert np.median([lv["yaw"] for _, _, lv in rows[5:]]) >= 2
    assert_c_equals_twin(rows)


def test_the_noise_levels_estimate_the_attitude_better_and_tilt_less():
    """The same 10x noise, ten draws: with the noise levels the x/y rate and angle estimates are
    off by less than with the nominal gain alone (noise_levels = 0), and the vehicle tilts less
    (measured rms: rate 0.012 against 0.020 rad/s, angle 0.011 against 0.015 rad, true roll and
    pitch 0.030 against 0.038 rad): bounds at 0.75, 0.85 and 0.9 of the nominal gain's. Both with
    the nominal angle bound ([degraded] off, which needs the noise levels), so the gains alone
    differ."""
    nominal_bound = {"degraded": {"noise_level": 0}}
    levels = design(load_config("flight", overrides=nominal_bound))
    without = design(load_config("flight", overrides={**nominal_bound, "estimator": {"noise_levels": 0}}))
    (rate, angle), tilt = attitude_errors(levels, TEN_X)
    (rate0, angle0), tilt0 = attitude_errors(without, TEN_X)
    assert rate <= 0.75 * rate0 and angle <= 0.85 * angle0 and tilt <= 0.9 * tilt0


def test_nominal_noise_keeps_the_nominal_gain(flight):
    """SPEC §7's nominal noise on the mismatch-free plant: the gyro is as designed, every update
    of every axis uses the nominal gain (level 0) after the first second (the start transient of
    T1's step may briefly lift it)."""
    rows = lockstep(flight, dataclasses.replace(NOMINAL, seed=3))
    assert all(lv[a] == 0 for _, _, lv in rows[5:] for a in lv)


@pytest.mark.parametrize("in_flight", [False, True])
def test_power_up_starts_the_rate_at_rest_a_handover_believes_it(flight, in_flight):
    """One gyro sample of 0.4 rad/s on every axis (2 sigma of the rate-noise stress) as the first
    measurement, the vehicle otherwise at hover. At power-up (reset()) the x, y and yaw estimates
    start with the rate at rest (z has no rate state and starts from its measurement); restarted in
    flight (a handover, reset(in_flight=True)) every state is the measurement. The C double build
    gives the twin's axis inputs either way (1e-9), and the two starts command different torques."""
    x = np.zeros(12)
    x[:3] = 0.4
    ref = np.zeros(4)
    py, c = ReferenceController(flight), CController(generated_dir(flight.config, "double"))
    py.reset(in_flight=in_flight)
    c.reset(in_flight=in_flight)
    rp, rc = py.step(x, ref), c.step(x, ref)
    for a in ("x", "y", "yaw"):
        assert py.xhat[a][0] == (0.4 if in_flight else 0.0), a
    assert np.abs(rp.v - rc.v).max() <= 1e-9
    other = ReferenceController(flight)
    other.reset(in_flight=not in_flight)
    assert np.abs(other.step(x, ref).v[[0, 1, 3]] - rp.v[[0, 1, 3]]).min() > 0.01
