"""SPEC §5 on the nonlinear plant, for the Python reference controller and the generated C (float).

Tolerances: settling within 8 s (SPEC); roll/pitch within 0.035 + 1e-4 rad (SPEC: solver tolerance
may exceed the 2° bound by that much); rotor limits held by the axis inputs themselves (inside their
boxes to conftest.INPUT_TOL, merged without any clipping), not by the clip the merge applies last.
"""

import numpy as np
import pytest
from conftest import SCENARIOS, limits_held_by_the_controller
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.model import IDX
from quadmpc.firmware_sim.loop.metrics import compute_metrics
from quadmpc.firmware_sim.loop.runner import run_scenario
from quadmpc.firmware_sim.loop.scenario import MPC_PATH_CORNERS, load_scenario
from quadmpc.firmware_sim.reference.linear import ReferenceController

CONTROLLERS = ("python", "c-float")
ANGLE_BOUND = 0.035 + 1e-4
R1 = [f"r1_{a}_{s}" for a in ("x", "y", "z", "yaw") for s in ("pos", "neg")]
T1 = ["t1_x", "t1_y", "t1_z", "t1_yaw", "t1_all"]
MOVING = {"r1_x": ["x"], "r1_y": ["y"], "r1_z": ["z"], "r1_yaw": ["yaw"], "t1_x": ["x"], "t1_y": ["y"],
          "t1_z": ["z"], "t1_yaw": ["yaw"], "t1_all": ["x", "y", "z", "yaw"]}


MERGE_TOL = 1e-6    # rotor commands against the merged axis inputs: float rounding, measured 7.8e-8
# Axis steps per scenario that may fall back: measured at most 2 (the first steps of a 2 m x/y move,
# whose soft-pitch QP needs more than the 200 iterations of the cap), 0 on z and yaw.
UNSOLVED = 2


def constraints_hold(d, run, m):
    limits_held_by_the_controller(d, run, MERGE_TOL)
    return m["max_abs_roll_rad"] <= ANGLE_BOUND and m["max_abs_pitch_rad"] <= ANGLE_BOUND


@pytest.mark.parametrize("controller", CONTROLLERS)
@pytest.mark.parametrize("name", R1 + T1)
def test_regulation_and_tracking_settle_within_8s(fly, default_design, controller, name):
    """R1/T1: every moving axis settles within 8 s, every axis ends settled, constraints hold, and
    at most UNSOLVED axis steps fall back (the fallback is a safety net, not the controller)."""
    run, m = fly(controller, name)
    for axis in MOVING[name.rsplit("_", 1)[0] if name.startswith("r1") else name]:
        t = m["settling_time_s"][axis]
        assert t is not None and t <= 8.0, f"{axis} settles at {t}"
    assert all(v is not None for v in m["settling_time_s"].values())
    assert constraints_hold(default_design, run, m)
    assert 4 * m["steps"] - m["status_counts"]["solved"] <= UNSOLVED


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_seed_report_settling_times_are_met(fly, controller):
    """The seed report reached 6 s for x, y and 5 s for z, yaw in regulation; we do at least as well."""
    for name, axis, bound in [("r1_x_neg", "x", 6.0), ("r1_y_neg", "y", 6.0), ("r1_z_neg", "z", 5.0),
                              ("r1_yaw_neg", "yaw", 5.0)]:
        assert fly(controller, name)[1]["settling_time_s"][axis] <= bound


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_path_reaches_every_corner(fly, default_design, controller):
    """P1: the quad passes within 20 cm of every corner of the "MPC" path, constraints hold.

    The reference moves on after 1.7-3.4 s per corner (arc-length timing), and with tilt <= 2° the
    acceleration is <= 0.34 m/s^2, so a corner 0.5 m away cannot be reached exactly in that time:
    the quad cuts corners by ~10-15 cm. 20 cm still tells a drawn letter from a smeared one
    (segments are 0.5-1 m long)."""
    run, m = fly(controller, "p1_path")
    xy = run.x[:, [IDX["px"], IDX["py"]]]
    dist = np.array([np.min(np.linalg.norm(xy - c, axis=1)) for c in MPC_PATH_CORNERS[1:-1]])
    assert dist.max() < 0.2, dist
    # The last corner becomes the reference 1 m away, 2.6 s before the run ends at 200 samples:
    # the quad must have covered most of that last metre.
    assert np.linalg.norm(xy[-1] - MPC_PATH_CORNERS[-1]) < 0.25
    assert constraints_hold(default_design, run, m)
    assert 4 * m["steps"] - m["status_counts"]["solved"] <= UNSOLVED
    # docs/linear_mpc.md: on P1 the z and yaw QPs always solve in one iteration (the shifted warm start is optimal)
    assert (run.iterations[:, 2:] == 1).all()


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_offset_free_z_on_a_step(fly, default_design, controller):
    """D1 on T1: with a -0.1 rotor bias z settles with abs(offset) < 1 mm when the estimator is on,
    and keeps a large offset (> 1 cm) when it is off, so the estimator is what removes it."""
    _, on = fly(controller, "d1_t1_z")
    _, off = fly(controller, "d1_t1_z_noest")
    assert on["final_error"]["z"] < 1e-3
    assert on["settling_time_s"]["z"] is not None and on["settling_time_s"]["z"] <= 8.0
    assert off["final_error"]["z"] > 1e-2 and off["settling_time_s"]["z"] is None     # docs/linear_mpc.md: never
    run, all_on = fly(controller, "d1_t1_all")
    assert all_on["final_error"]["z"] < 1e-3 and constraints_hold(default_design, run, all_on)


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_offset_free_z_on_the_path(fly, controller):
    """D1 on P1: the z error with bias and estimator stays within 1 mm of the z error of the same
    controller without bias, once the estimator has converged (measured: 1.04e-3 at t = 8 s, within
    1 mm from 10 s on, with [estimator] disturbance_sigma = 0.001). Without the estimator the bias
    costs centimetres."""
    biased, _ = fly(controller, "d1_path")
    clean, _ = fly(controller, "p1_path")
    noest, _ = fly(controller, "d1_path_noest")
    z, r = IDX["pz"], 2
    e_biased = biased.x[:, z] - biased.ref[:, r]
    e_clean = clean.x[:, z] - clean.ref[:, r]
    after = biased.t >= 10.0
    assert np.abs(e_biased - e_clean)[after].max() < 1e-3
    assert np.abs((noest.x[:, z] - noest.ref[:, r]) - e_clean)[after].min() > 1e-2


@pytest.fixture(scope="module", params=("flight", "flight_osqp", "osqp_host"))
def flight_design(request):
    return design(load_config(request.param))


@pytest.mark.parametrize("name", R1 + T1 + ["p1_path", "d1_t1_z", "d1_t1_all"])
def test_flight_profile_meets_spec(flight_design, name):
    """The flight profiles, configs/flight.toml (the active-set solver, default responses) and
    configs/flight_osqp.toml (OSQP, iteration caps that fit 50 Hz on the target, reference
    governor) and configs/osqp_host.toml (OSQP without a governor, host caps; at configs/osqp.toml's
    eps 1e-4 and duality-gap check x/y moves fall back): SPEC §5 still holds — every axis settled within 8 s on R1/T1, constraints hold, D1's z
    offset under 1 mm — and at most UNSOLVED axis steps fall back."""
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    run = run_scenario(sc, ReferenceController(flight_design), flight_design.config.plant, flight_design.config.Ts)
    m = compute_metrics(run)
    assert constraints_hold(flight_design, run, m)
    assert (run.status != 0).sum() <= UNSOLVED
    if name != "p1_path":
        assert all(t is not None and t <= 8.0 for t in m["settling_time_s"].values())
    if name.startswith("d1"):
        assert m["final_error"]["z"] < 1e-3


@pytest.mark.parametrize("name", ["r1_x_pos", "r1_y_neg", "t1_all"])
def test_osqp_without_a_governor_in_c(name):
    """configs/osqp_host.toml in the generated C (float): OSQP without a governor solves every axis
    step of an x/y move and SPEC §5 holds. Its residuals are checked at 1e-2, so ADMM's first input
    leaves the box by up to 3e-3 (measured); the applied input is projected onto it, so the axis
    inputs stay inside to INPUT_TOL and the rotors get their merge unclipped."""
    from quadmpc.firmware_sim.host.linear import CController, generated_dir
    d = design(load_config("osqp_host"))
    run = run_scenario(load_scenario(SCENARIOS / f"{name}.toml"), CController(generated_dir(d.config, "float")),
                       d.config.plant, d.config.Ts)
    m = compute_metrics(run)
    assert constraints_hold(d, run, m)
    assert (run.status != 0).sum() == 0
    assert all(t is not None and t <= 8.0 for t in m["settling_time_s"].values())
