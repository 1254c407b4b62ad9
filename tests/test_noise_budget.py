"""The noise budget (codegen.noise_budget) against a simulation of the same linear loop built from
the controller's own pieces: the axis estimator's innovation / update / predict, the target map
and the LQR law, fed white sensor noise. The budget's stationary sigmas must match the simulated
spread: 60 000 samples of a loop whose slowest pole is about 0.92 give each sigma to about 1.5 %
(its correlation time is about a dozen samples), so 5 % fails a wrong term but not the sampling.
"""
import numpy as np
import pytest
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.noise_budget import noise_budget, noise_level, sensor_shares

STEPS, BURN_IN, TOLERANCE = 60_000, 500, 0.05


def simulate(ax, sigma: np.ndarray, multiple: float, level: int, input_noise: float, seed: int = 3):
    """(true state (STEPS, n), error of the state the MPC solves from (STEPS, n), input v (STEPS,))."""
    rng = np.random.default_rng(seed)
    A, B, K, est = ax.sub.A, ax.sub.B[:, 0], ax.K[0], ax.estimator
    n = A.shape[0]
    x, prior = np.zeros(n), np.zeros(n + 1)
    xs_log, err_log, v_log = np.empty((STEPS, n)), np.empty((STEPS, n)), np.empty(STEPS)
    for k in range(STEPS):
        y = x + multiple * sigma * rng.standard_normal(n)
        if est is None:
            x0, d_hat = y, 0.0
        else:
            xa = est.update(prior, est.innovation(prior, est.Ca[:, :n] @ y), level)
            x0, d_hat = (xa[:n] if est.kind == "kalman" else y), xa[n]
        xs, us, _ = ax.target(0.0, d_hat)
        v = us + K @ (x0 - xs)
        xs_log[k], err_log[k], v_log[k] = x, x0 - x, v
        if est is not None:
            prior = est.predict(xa, v)
        x = A @ x + B * (v + input_noise * rng.standard_normal())
    return xs_log[BURN_IN:], err_log[BURN_IN:], v_log[BURN_IN:]


CASES = [
    # (config overrides, axis, noise multiple, input noise): the flight profile's x at 10x on the
    # noise level's gain, z at nominal noise with an input noise; the observer build (x from the
    # measurement, z from the pole-placement observer's d_hat)
    ("flight", {}, "y", 10.0, 0.0),
    ("flight", {}, "z", 1.0, 0.01),
    ("osqp", {"estimator": {"kind": "observer"}}, "x", 3.0, 0.0),
    ("osqp", {"estimator": {"kind": "observer"}}, "z", 1.0, 0.0),
]


@pytest.mark.parametrize("config, overrides, axis, multiple, input_noise", CASES)
def test_budget_is_the_simulated_spread(config, overrides, axis, multiple, input_noise):
    cfg = load_config(config, overrides=overrides)
    ax = design(cfg).axes[axis]
    sigma = np.array([cfg.sensors.sigma(s) for s in ax.sub.states])
    b = noise_budget(ax, sigma, multiple, input_noise=input_noise)
    x, e, v = simulate(ax, sigma, multiple, b.level, input_noise)
    assert b.spectral_radius < 1.0
    np.testing.assert_allclose(b.state_sigma, x.std(axis=0), rtol=TOLERANCE)
    np.testing.assert_allclose(b.estimate_sigma, e.std(axis=0), rtol=TOLERANCE)
    assert b.input_sigma == pytest.approx(v.std(), rel=TOLERANCE)


def test_noise_level_is_the_design_below_the_multiple():
    """x and y hold a gain per noise level (2^j times [sensors]); z and yaw have none."""
    d = design(load_config("flight"))
    x, z = d.axes["x"], d.axes["z"]
    k = x.estimator.rate_levels
    assert [noise_level(x, m) for m in (1.0, 1.9, 2.0, 10.0, 16.0, 100.0)] == [0, 0, k + 1, k + 3, k + 4, k + 4]
    assert noise_level(z, 10.0) == 0


def test_ten_times_the_noise_moves_the_tilt_to_its_bound():
    """The numbers of docs/campaigns.md ("The loop's own spread"), to their printed digits: the flight
    profile's y loop spreads the true roll by 0.0037 rad at the nominal noise and, on noise level
    3's gain, by 0.0323 rad at ten times it, against the QP's angle bound of 0.0324; the angle
    sensor alone accounts for 0.021 rad of it, and the velocity and position estimates are off by
    0.075 m/s and 0.051 m, px and py spread by 0.274 m."""
    cfg = load_config("flight")
    ax = design(cfg).axes["y"]
    sigma = np.array([cfg.sensors.sigma(s) for s in ax.sub.states])
    j = ax.sub.states.index("roll")
    assert ax.state_max[j] - ax.state_margin[j] == pytest.approx(0.0324, abs=5e-5)
    assert noise_budget(ax, sigma, 1.0).state_sigma[j] == pytest.approx(0.0037, abs=5e-5)
    b = noise_budget(ax, sigma, 10.0)
    assert b.level == ax.estimator.rate_levels + 3
    assert b.state_sigma[j] == pytest.approx(0.0323, abs=5e-5)
    assert b.estimate_sigma[2:] == pytest.approx([0.075, 0.051], abs=5e-4)
    assert b.state_sigma[3] == pytest.approx(0.274, abs=5e-4)
    x = design(cfg).axes["x"]
    assert noise_budget(x, sigma, 10.0).state_sigma[3] == pytest.approx(0.274, abs=5e-4)
    angle_only = np.where(np.arange(len(sigma)) == j, sigma, 0.0)
    assert noise_budget(ax, angle_only, 10.0).state_sigma[j] == pytest.approx(0.021, abs=5e-4)


def test_the_position_wander_is_the_attitude_sensors():
    """The numbers of docs/campaigns.md ("Where the wander comes from"): at ten times the noise, the flight
    profile's px variance is 35 % the rate gyro's noise, 46 % the angle's, 16 % the velocity's and
    2 % the position's. Every axis' shares, at 1x and at 10x, sum to 1 (the loop is linear and the
    sensors independent; a sensor's budget at another gain than the whole noise holds would not)."""
    cfg = load_config("flight")
    d = design(cfg)
    for ax in d.axes.values():
        sigma = np.array([cfg.sensors.sigma(s) for s in ax.sub.states])
        for m in (1.0, 10.0):
            np.testing.assert_allclose(sensor_shares(ax, sigma, m).sum(axis=0), 1.0, rtol=1e-9)
    x = d.axes["x"]
    shares = sensor_shares(x, np.array([cfg.sensors.sigma(s) for s in x.sub.states]), 10.0)[:, x.sub.output]
    assert np.round(100 * shares) == pytest.approx([35, 46, 16, 2])


def test_at_10_hz_the_loop_spreads_less():
    """The numbers of docs/campaigns.md ("Why the sample rate"): configs/flight_10hz.toml at ten times the noise spreads px
    by sigma 0.210 m (0.274 at 5 Hz: twice the samples a second) and the pitch by 0.0249 rad, against
    the QP's angle bound of 0.0330 (the 10 Hz filter's tighter posterior takes less margin)."""
    cfg = load_config("flight_10hz")
    ax = design(cfg).axes["x"]
    sigma = np.array([cfg.sensors.sigma(s) for s in ax.sub.states])
    b = noise_budget(ax, sigma, 10.0)
    assert b.level == ax.estimator.rate_levels + 3
    assert b.state_sigma[3] == pytest.approx(0.210, abs=5e-4)
    assert b.state_sigma[1] == pytest.approx(0.0249, abs=5e-5)
    assert ax.state_max[1] - ax.state_margin[1] == pytest.approx(0.0330, abs=5e-5)
