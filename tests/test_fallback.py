"""The fallback is safe, not just defined: with an iteration cap so tight that many solves fail,
the governed LQR fallback keeps the tilt and rotor limits and the scenarios still settle."""
import numpy as np
import pytest

from codegen.config import load_config, uniform_caps
from codegen.controller import ReferenceController, fallback
from codegen.design import design
from firmware_sim.c_controller import CController, generated_dir
from firmware_sim.metrics import compute_metrics
from firmware_sim.runner import run_scenario
from firmware_sim.scenario import load_scenario
from conftest import SCENARIOS

CAP = 5          # ADMM iterations per axis: x/y transients need up to ~130, so these fail often
ANGLE_BOUND = 0.035 + 1e-4


@pytest.fixture(scope="module")
def tight():
    return design(load_config(overrides=uniform_caps(CAP)))


@pytest.mark.parametrize("kind", ["python", "c-float"])
@pytest.mark.parametrize("name", ["r1_x_pos", "t1_all", "p1_path"])
def test_constraints_hold_through_fallbacks(tight, kind, name):
    """Cap 5: at least some axis solves fail (so the fallback is exercised), yet roll/pitch stay
    within 0.035 + 1e-4 rad, rotors inside [0, 1.5], and step scenarios settle within 8 s."""
    ctl = ReferenceController(tight) if kind == "python" else CController(generated_dir(tight.config, "float"))
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    m = compute_metrics(run_scenario(sc, ctl, tight.config.plant, tight.config.Ts))
    assert m["status_counts"]["max_iter"] > 0
    assert m["max_abs_roll_rad"] <= ANGLE_BOUND and m["max_abs_pitch_rad"] <= ANGLE_BOUND
    assert 0.0 <= m["rotor_min"] and m["rotor_max"] <= 1.5
    if name != "p1_path":
        assert all(t is not None and t <= 8.0 for t in m["settling_time_s"].values())


def test_fallback_keeps_the_state_in_the_terminal_set(default_design):
    """From a state in Xf but with a target 30 m away, the governed error stays in Xf: the LQR
    law applied to it is admissible (input inside the box) at every step of 100 (linear model)."""
    ax = default_design.axes["x"]
    A, B = ax.sub.A, ax.sub.B
    x = np.zeros(4)
    xs = np.array([0.0, 0.0, 0.0, 30.0])
    for _ in range(100):
        v = fallback(default_design, ax, x, xs, 0.0)
        assert ax.input_lo <= v <= ax.input_hi
        x = A @ x + B[:, 0] * v
        assert abs(x[1]) <= 0.035 + 1e-9
    assert x[3] > 1.0          # and it does move towards the target
