"""The rti NMPC's EKF ([nmpc] estimator = "ekf", issue 27 item 1): offset-free under a rotor bias,
quiet under SPEC §7's nominal noise, deaf to a glitch, safe on hostile input.

Every flight is the rti C (float, as flown, the NMPC alone: quad_nmpc_step and its own fallback) on
the rigid-body plant with [nmpc] model = "rigid" (the model the loop flies; "seed" never settles
t1_all there). N = 20: the properties are the estimator's, which does not depend on the horizon.
"""
import dataclasses

import numpy as np
import pytest
from quadmpc.codegen import status as st
from quadmpc.codegen.config import ConfigError, load_config
from quadmpc.codegen.emit_nmpc import generate_nmpc
from quadmpc.firmware_sim.host.nmpc import NmpcC
from quadmpc.firmware_sim.loop.metrics import compute_metrics
from quadmpc.firmware_sim.loop.plant import Plant
from quadmpc.firmware_sim.loop.runner import run_scenario
from quadmpc.firmware_sim.loop.scenario import load_scenario, parse_noise

N = 20
PZ = 11
NOMINAL_NOISE = {"seed": 1, "rate": 0.005, "angle": 0.003, "velocity": 0.02, "position": 0.01}


def _config(estimator):
    return load_config(overrides={"nmpc": {"estimator": estimator, "model": "rigid"}})


@pytest.fixture(scope="module")
def controllers():
    """controllers(estimator) -> NmpcC, built once per module."""
    built = {}

    def get(estimator):
        if estimator not in built:
            built[estimator] = NmpcC(_config(estimator), "rti", "float", N, handover=False)
        return built[estimator]

    return get


class Recorder:
    """The controller, recording the EKF's estimate and rejection count after every step."""

    def __init__(self, ctl):
        self.ctl, self.estimates, self.rejected = ctl, [], []

    def reset(self):
        self.ctl.reset()

    def set_estimator(self, enabled):
        self.ctl.set_estimator(enabled)

    def step(self, x, ref):
        result = self.ctl.step(x, ref)
        s, rejected = self.ctl.estimate()
        self.estimates.append(s)
        self.rejected.append(rejected)
        return result


def _fly(ctl, scenario):
    cfg = _config("none")
    run = run_scenario(scenario, ctl, cfg.plant, cfg.Ts)
    return run, compute_metrics(run)


def _final_error(run):
    return np.abs(run.ref[-1, :3] - run.x[-1, 9:12])


@pytest.mark.parametrize("disturbance", ["rotor_bias", "rotor_gain"])
def test_ekf_removes_the_offset_the_measured_state_leaves(controllers, disturbance):
    """Scenario: d1_t1_all (t1_all, every rotor biased by -0.1), or t1_all with the rotor gains
    [0.9, 1.0, 0.95, 1.05] (a thrust and moment error the model does not know), 10 s.
    Property: with estimator = "ekf" every final position error is below 1 cm; with "none" some is
    above 1 cm (the bias is 11 N of missing thrust: measured 0.34 m low in z). Both are asserted, so
    the test fails if the EKF does nothing. Measured with the EKF: 0.3 mm under the bias."""
    if disturbance == "rotor_bias":
        sc = load_scenario("d1_t1_all")
    else:
        t1 = load_scenario("t1_all")
        sc = dataclasses.replace(t1, mismatch=dataclasses.replace(t1.mismatch, rotor_gain=(0.9, 1.0, 0.95, 1.05)))
    with_ekf, _ = _fly(controllers("ekf"), sc)
    without, _ = _fly(controllers("none"), sc)
    assert _final_error(with_ekf).max() < 0.01, _final_error(with_ekf)
    assert _final_error(without).max() > 0.01, _final_error(without)
    assert np.all(with_ekf.status == st.SOLVED)


def test_ekf_under_nominal_noise_keeps_the_tilt_and_settles(controllers):
    """Scenario: d1_t1_all with SPEC §7's nominal sensor noise (seed 1), 20 s (the noise walks the
    position by a few cm, measured with either estimator: 10 s is not enough to see it settle).
    Property: the true tilt stays within 0.01 rad of the noise-free flight's largest (measured
    0.144 against 0.151 at N = 20: the tilt is the move's, the noise adds nothing visible), every axis
    settles (SPEC §5's band) and the final position error is within SPEC §7's 0.1 m (measured 19 mm);
    every step solves."""
    clean, _ = _fly(controllers("ekf"), load_scenario("d1_t1_all"))
    noisy_sc = dataclasses.replace(load_scenario("d1_t1_all"), duration_s=20.0, noise=parse_noise(NOMINAL_NOISE))
    noisy, m = _fly(controllers("ekf"), noisy_sc)
    tilt = np.abs(noisy.x[:, 3:5]).max()
    assert tilt <= np.abs(clean.x[:, 3:5]).max() + 0.01, tilt
    assert all(t is not None for t in m["settling_time_s"].values()), m["settling_time_s"]
    assert _final_error(noisy).max() <= 0.1, _final_error(noisy)
    assert np.all(noisy.status == st.SOLVED)


@pytest.mark.parametrize("name", ["t1_all_glitch5", "t1_all_glitch20", "t1_all_glitch60"])
def test_ekf_rejects_a_glitch(controllers, name):
    """Scenario: t1_all with the measured z off by +5, +20 or +60 m for one sample at 5 s (SPEC §7).
    Property: the EKF rejects that measurement (its count says so on exactly that step), its z
    estimate never leaves the true z by more than 1 cm (a 5 m glitch taken would move it by
    metres; the gate, 40 sigma of the innovation, is about 0.4 m), and the flight ends within 1 cm."""
    rec = Recorder(controllers("ekf"))
    run, _ = _fly(rec, load_scenario(name))
    glitched = np.flatnonzero(np.abs(run.x_meas[:, PZ] - run.x[:, PZ]) > 1.0)
    assert len(glitched) == 1
    assert np.flatnonzero(rec.rejected).tolist() == glitched.tolist(), rec.rejected
    s = np.array(rec.estimates)
    assert np.abs(s[:, PZ] - run.x[:, PZ]).max() < 0.01
    assert _final_error(run).max() < 0.01


def _estimate_errors(ctl, noise):
    """RMS errors of the estimated angles (roll, pitch), velocities and positions over t1_all with
    `noise` (SPEC §7's nominal noise times a factor)."""
    rec = Recorder(ctl)
    run, _ = _fly(rec, dataclasses.replace(load_scenario("t1_all"), noise=parse_noise(noise)))
    e = np.array(rec.estimates)[:, :12] - run.x
    return np.array([np.sqrt((e[:, rows] ** 2).mean()) for rows in (slice(3, 5), slice(6, 9), slice(9, 12))])


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_ekf_adapts_to_ten_times_the_noise_and_not_to_the_nominal(controllers, seed):
    """Scenario: t1_all with ten times SPEC §7's nominal noise on every sensor, then with the
    nominal noise, the EKF with the default settings (designed for the nominal noise) adapting
    (max_noise_scale 100) and not (1). Property: at ten times the noise the adapting filter's
    velocity estimate is better by a tenth or more (measured 0.76-0.83 of the fixed filter's RMS
    error over seeds 1-3; a filter that left the gyro's variance alone did worse than the fixed one)
    and its angles and positions are no worse; at the nominal noise it is within 20 % of the fixed
    filter on every group (measured 0.99-1.11)."""
    fixed = NmpcC(load_config(overrides={"nmpc": {"estimator": "ekf", "model": "rigid", "ekf": {"max_noise_scale": 1.0}}}),
                  "rti", "float", N, handover=False)
    ten = dict(NOMINAL_NOISE, seed=seed, **{k: 10 * v for k, v in NOMINAL_NOISE.items() if k != "seed"})
    adapting, held = _estimate_errors(controllers("ekf"), ten), _estimate_errors(fixed, ten)
    assert adapting[1] <= 0.9 * held[1], (adapting, held)
    assert np.all(adapting <= 1.05 * held), (adapting, held)
    nominal = dict(NOMINAL_NOISE, seed=seed)
    adapting, held = _estimate_errors(controllers("ekf"), nominal), _estimate_errors(fixed, nominal)
    assert np.all(adapting <= 1.2 * held), (adapting, held)


def _safe(u):
    return bool(np.all(np.isfinite(u)) and np.all(u >= 0.0) and np.all(u <= 1.5))


def test_hostile_measurements_never_give_nan_or_a_command_outside_the_limits(controllers):
    """Scenario: a 2 m step in x from hover at the origin, flown on the rigid-body plant; the
    measurement has a NaN, +inf or -inf in each entry in turn (36 steps), then every entry NaN for
    12 steps, then it is good again.
    Property: every command is finite and within [0, 1.5]; the estimate stays finite; a single bad
    entry is rejected (1 of 12) and the step still solves from the estimate; every entry bad leaves
    the filter predicting (12 of 12 rejected, no re-initialisation from NaN); good measurements
    solve again at once. From init, an all-NaN measurement has no estimate to plan from:
    QUAD_NMPC_BAD_INPUT and hover."""
    cfg = _config("ekf")
    plant = Plant(cfg.plant, cfg.Ts)
    c = controllers("ekf")
    c.reset()
    bad = np.full(12, np.nan)
    r = c.step(bad, np.zeros(4))
    assert np.all(r.status == st.BAD_INPUT) and _safe(r.u) and c.estimate()[1] == -1
    x, ref = np.zeros(12), np.array([-2.0, 0.0, 0.0, 0.0])
    r = c.step(x, ref)
    assert np.all(r.status == st.SOLVED)
    for i in range(12):
        for value in (np.nan, np.inf, -np.inf):
            x = plant.step(x, r.u)
            r = c.step(np.where(np.arange(12) == i, value, x), ref)
            s, rejected = c.estimate()
            assert _safe(r.u) and np.all(np.isfinite(s)) and rejected == 1, (i, value, r, rejected)
            assert np.all(r.status == st.SOLVED), (i, value, r)
    for _ in range(12):
        x = plant.step(x, r.u)
        r = c.step(bad, ref)
        s, rejected = c.estimate()
        assert _safe(r.u) and np.all(np.isfinite(s)) and rejected == 12
    r = c.step(plant.step(x, r.u), ref)
    assert np.all(r.status == st.SOLVED) and _safe(r.u)


@pytest.mark.parametrize("key, value", [("estimator", "kalman"), ("ekf.rate_sigma", 0.0), ("ekf.position_sigma", -1.0),
                                        ("ekf.input_sigma", float("nan")), ("ekf.disturbance_sigma", "0.1"),
                                        ("ekf.initial_disturbance_sigma", 0.0), ("ekf.gate_sigmas", 1.0),
                                        ("ekf.reinit_after", 0), ("ekf.reinit_after", 2.5),
                                        ("ekf.noise_forgetting", 0.0), ("ekf.noise_forgetting", 1.5),
                                        ("ekf.max_noise_scale", 0.5)])
def test_bad_ekf_settings_are_config_errors_naming_the_key(key, value):
    """A bad [nmpc] estimator or [nmpc.ekf] value (estimator off or on) is a ConfigError naming it."""
    tree = {"nmpc": {}}
    node = tree["nmpc"]
    *path, leaf = key.split(".")
    for part in path:
        node = node.setdefault(part, {})
    node[leaf] = value
    with pytest.raises(ConfigError, match=f"nmpc.{key}"):
        load_config(overrides=tree)


def test_estimator_off_keeps_the_config_hash_and_on_changes_it(tmp_path):
    """estimator = "none" (the default) generates nothing of the EKF, so its keys do not enter the
    config hash (the pinned generated trees stay as they were: generated/manifest.json's hash); on,
    the hash changes, and the sqp C, which has no EKF, is refused."""
    assert load_config().hash == "653f880c4c300070"
    assert load_config(overrides={"nmpc": {"ekf": {"gate_sigmas": 10.0}}}).hash == load_config().hash
    assert load_config(overrides={"nmpc": {"estimator": "ekf"}}).hash != load_config().hash
    with pytest.raises(ConfigError, match="nmpc.estimator"):
        generate_nmpc(load_config(overrides={"nmpc": {"estimator": "ekf"}}), tmp_path / "sqp", solver="sqp", N=5)


def test_ekf_with_one_sample_of_delay_in_the_flight_controller():
    """Scenario: t1_all_delay (the rotors get each command one sample late) with every rotor biased
    by -0.1, [design] delay_steps = 1, flown by the flight controller (quad_flight_step: the linear
    MPCs take over whenever the NMPC does not solve, and quad_nmpc_applied tells the EKF what they sent).
    Property: the EKF predicts with the command the rotors actually held (the one before the last),
    so the flight ends offset-free: every final position error below 1 cm (measured 0.5 mm; 0.71 m in
    z with estimator = "none"), every NMPC step solved, the rotor commands within their limits."""
    cfg = load_config(overrides={"nmpc": {"estimator": "ekf", "model": "rigid"}, "design": {"delay_steps": 1}})
    ctl = NmpcC(cfg, "rti", "float", N, handover=True)
    run = run_scenario(dataclasses.replace(load_scenario("t1_all_delay"), rotor_bias=-0.1), ctl, cfg.plant, cfg.Ts)
    assert _final_error(run).max() < 0.01, _final_error(run)
    assert np.all(run.status == st.SOLVED) and _safe(run.u)
