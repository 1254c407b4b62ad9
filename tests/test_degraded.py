"""Degraded sensing (config [degraded]; codegen.design, the C step and its twin): from the x/y
filters' noise level `noise_level` on, the axis QP bounds roll and pitch by max_abs_angle instead of
the nominal box; the rows, their matrices and the terminal set are the nominal QP's.

Scenario: the flight profile (configs/flight.toml: noise level 3, 0.07 rad), t1_all with SPEC §7's
ten times the nominal noise on every sensor (the level the x/y filters then hold: 8x, noise level 3).
"""
import dataclasses

import numpy as np
import pytest
from quadmpc.codegen.config import ConfigError, load_config
from quadmpc.codegen.design import design
from quadmpc.firmware_sim.loop.campaign import fly_record, load_campaign, run_final_error
from test_rate_adaptation import TEN_X, assert_c_equals_twin, lockstep


@pytest.fixture(scope="module")
def flight():
    return design(load_config("flight"))


@pytest.mark.parametrize("overrides, names", [
    ({"degraded": {"noise_level": 5}}, ("'degraded.noise_level' = 5", "[0, 4]")),     # flight: 4 noise levels
    ({"degraded": {"noise_level": 3.5}}, ("'degraded.noise_level'", "integer")),
    ({"degraded": {"max_abs_angle": 0.0}}, ("'degraded.max_abs_angle' = 0.0", "(0.0, 0.5]")),
    ({"degraded": {"hold_level": 0}}, ("'degraded.hold_level' = 0", "[1, 3]")),     # on: 1 up to noise_level
    ({"degraded": {"hold_level": 4}}, ("'degraded.hold_level' = 4", "[1, 3]")),
    ({"degraded": {"noise_level": 0, "hold_level": -1}}, ("'degraded.hold_level' = -1", "[0, inf]")),
    ({"estimator": {"kind": "observer", "noise_levels": 4}}, ("'degraded.noise_level' = 3", "'estimator.kind'")),
])
def test_bad_config_names_the_key_and_what_is_allowed(overrides, names):
    with pytest.raises(ConfigError) as exc:
        load_config("flight", overrides=overrides)
    for name in names:
        assert name in str(exc.value)


def test_a_bound_below_the_nominal_one_is_refused():
    """The degraded bound widens the angle box; one inside it is a config error naming the key."""
    with pytest.raises(ConfigError, match=r"'degraded.max_abs_angle' = 0.02 must be at least"):
        design(load_config("flight", overrides={"degraded": {"max_abs_angle": 0.02}}))


def test_only_the_angle_rows_widen(flight):
    """x and y carry a degraded QP with the nominal one's matrices; the rows whose bounds move are
    the soft angle rows of x_1..x_{N-1} (two per stage), each looser at every parameter, by the
    widening (0.07 - 0.035 rad) in the row's scaling. z and yaw (no noise levels), and OSQP's
    config ([degraded] off), have none."""
    rng = np.random.default_rng(0)
    for a in ("x", "y"):
        ax = flight.axes[a]
        q, g = ax.active_set, ax.degraded
        assert ax.degraded_level == ax.estimator.rate_levels + 3
        for f in ("G", "M", "E", "rinv", "zc"):
            assert np.array_equal(getattr(q, f), getattr(g, f)), f
        state = ax.qp.rows["state"]
        moved = np.flatnonzero((q.el != g.el) | (q.eu != g.eu))
        assert len(moved) == 2 * (ax.N - 1) and state.start <= moved.min() and moved.max() < state.stop
        for t in rng.normal(scale=0.1, size=(20, q.nt)):
            (l0, u0), (l1, u1) = q.bounds(t), g.bounds(t)
            assert np.all(l1 <= l0) and np.all(u1 >= u0)
        # each moved row has one finite side, moved by the widening in the row's scaling (y = S lam)
        lower = np.isfinite(q.el[moved])
        assert np.all(lower != np.isfinite(q.eu[moved]))
        shift = np.empty(len(moved))
        shift[lower] = q.el[moved][lower] - g.el[moved][lower]
        shift[~lower] = g.eu[moved][~lower] - q.eu[moved][~lower]
        np.testing.assert_allclose(shift / q.row_scale[moved], 0.07 - 0.035, rtol=1e-9)
    assert flight.axes["z"].degraded is None and flight.axes["yaw"].degraded is None
    assert all(ax.degraded is None for ax in design(load_config("osqp")).axes.values())


def held(ax, levels) -> list[bool]:
    """Per step, whether the QP was the degraded one while the level was below the entry level
    (the hysteresis holding it), from the levels the twin's filter took."""
    now, out = False, []
    for lv in levels:
        now = ax.degraded_now(lv, now)
        out.append(now and lv < ax.degraded_level)
    return out


@pytest.fixture(scope="module", params=["flight", "flight_osqp"])
def either(request):
    """The flight profile with either QP solver: the active set, or OSQP (configs/flight_osqp.toml),
    whose degraded QP is the nominal one with the wider angle rows' bound constants."""
    return design(load_config(request.param))


def test_ten_times_the_noise_flies_the_wider_bound_and_the_c_takes_the_twins_steps(either):
    """At 10x noise x and y hold noise level 3 after the first second, so they solve the degraded
    QP, and keep it through the dips to level 2 (hold_level, on both axes in this draw): the twin
    with [degraded] off takes other steps (the wider bound changes its decisions), and the C double
    build takes the twin's steps (status, iterations, axis inputs to 1e-6), with either solver."""
    flight = either
    rows = lockstep(flight, TEN_X)
    for a in ("x", "y"):
        ax = flight.axes[a]
        assert ax.degraded_hold == ax.degraded_level - 1
        assert sum(lv[a] >= ax.degraded_level for _, _, lv in rows) >= 25, a
        assert sum(held(ax, [lv[a] for _, _, lv in rows])) >= 1, a
    assert_c_equals_twin(rows)
    tree = flight.config.effective
    off = lockstep(design(load_config(overrides={**tree, "degraded": {**tree["degraded"], "noise_level": 0}})), TEN_X)
    assert max(np.abs(r.v - o.v).max() for (r, _, _), (o, _, _) in zip(rows, off)) > 0.01


@pytest.mark.parametrize("seed", [1, 3, 5])
def test_the_float_build_solves_the_wider_qps_as_the_exact_twin(flight, seed):
    """The C float build (the one that flies) on the same 10x measurements, three draws: x and y on
    the degraded QP for most of the run, every status as the double twin's and every axis input
    within 1e-5 of it (float rounding; the issue's float parity asks 1e-3)."""
    rows = lockstep(flight, dataclasses.replace(TEN_X, seed=seed), real="float")
    for k, (rp, rc, _) in enumerate(rows):
        assert list(rp.status) == list(rc.status), k
        assert np.abs(rp.v - rc.v).max() <= 1e-5, k
    assert sum(lv["x"] >= flight.axes["x"].degraded_level for _, _, lv in rows) >= 25


def test_the_wider_bound_holds_through_a_dip_of_the_noise_level():
    """Run 713 of t1_noise10x_c (10x noise, the campaign's dispersions; the generated C float, the
    rigid body): once at noise level 3, the filters dip to level 2 for a few samples at a time.
    Held at the wider bound (hold_level 2) the run ends 0.86 m off (measured); back at the nominal
    bound at every dip (hold_level 3) it ends beyond 1 m (1.20 m, measured): each dip takes away
    the tilt that braking needs. (The only run of the 1000 that the hysteresis saves: 996 against
    995 held up.)"""
    c = load_campaign("t1_noise10x_c")
    assert run_final_error(fly_record(c, 713)["metrics"]) <= 0.9
    sharp = dataclasses.replace(c, config=load_config("flight", overrides={"degraded": {"hold_level": 3}}))
    assert run_final_error(fly_record(sharp, 713)["metrics"]) > 1.0


def test_the_10_hz_profile_flies_the_twins_steps_at_ten_times_the_noise():
    """configs/flight_10hz.toml (Ts = 0.1, the x/y governor, z/yaw caps 15), 5 s of t1_all at 10x
    noise: x and y reach noise level 3 and fly the degraded QP, and the C double build takes the
    twin's steps (status, iterations, axis inputs to 1e-6) through the governor, the level
    adaptation and the hysteresis."""
    d = design(load_config("flight_10hz"))
    rows = lockstep(d, TEN_X)
    for a in ("x", "y"):
        assert sum(lv[a] >= d.axes[a].degraded_level for _, _, lv in rows) >= 20, a
    assert_c_equals_twin(rows)
