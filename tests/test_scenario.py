"""Scenario files and the references they produce, pinned to SPEC §5."""
import math
import re

import numpy as np
import pytest
from quadmpc.codegen.model import IDX
from quadmpc.codegen.resources import SCENARIOS
from quadmpc.firmware_sim.loop.scenario import (
    MPC_PATH_CORNERS,
    ScenarioError,
    load_scenario,
    path_reference,
    path_switch_times,
)

DEG45 = math.radians(45.0)
TF = 40.0
PATH_LENGTH = 10.5 + math.sqrt(2.0)    # halved corners: twelve axis-aligned segments + two diagonals

# file stem -> (nonzero x0 entries, constant reference or None for the path, rotor bias, estimator on:
# every scenario but the D1 ones that ask it off)
EXPECTED = {
    "r1_x_pos": ({"px": 2.0}, (0, 0, 0, 0), 0.0, True),
    "r1_x_neg": ({"px": -2.0}, (0, 0, 0, 0), 0.0, True),
    "r1_y_pos": ({"py": 2.0}, (0, 0, 0, 0), 0.0, True),
    "r1_y_neg": ({"py": -2.0}, (0, 0, 0, 0), 0.0, True),
    "r1_z_pos": ({"pz": 2.0}, (0, 0, 0, 0), 0.0, True),
    "r1_z_neg": ({"pz": -2.0}, (0, 0, 0, 0), 0.0, True),
    "r1_yaw_pos": ({"yaw": DEG45}, (0, 0, 0, 0), 0.0, True),
    "r1_yaw_neg": ({"yaw": -DEG45}, (0, 0, 0, 0), 0.0, True),
    "t1_x": ({}, (-2, 0, 0, 0), 0.0, True),
    "t1_y": ({}, (0, -2, 0, 0), 0.0, True),
    "t1_z": ({}, (0, 0, -2, 0), 0.0, True),
    "t1_yaw": ({}, (0, 0, 0, DEG45), 0.0, True),
    "t1_all": ({}, (-2, -2, -2, DEG45), 0.0, True),
    "p1_path": ({}, None, 0.0, True),
    "d1_t1_z": ({}, (0, 0, -2, 0), -0.1, True),
    "d1_t1_z_noest": ({}, (0, 0, -2, 0), -0.1, False),
    "d1_t1_all": ({}, (-2, -2, -2, DEG45), -0.1, True),
    "d1_path": ({}, None, -0.1, True),
    "d1_path_noest": ({}, None, -0.1, False),
    # N1 (NMPC): T1's px step, the diagonal step (px and py together) and P1, from rest
    "n1_x": ({}, (-2, 0, 0, 0), 0.0, True),
    "n1_diag": ({}, (-2, -2, 0, 0), 0.0, True),
    "n1_path": ({}, None, 0.0, True),
}


def test_scenario_folder_holds_the_spec_scenarios():
    """Every SPEC §5 scenario has its file, and every scenario the commands fly is one of them."""
    from quadmpc.firmware_sim.loop.scenario import DEMO_SCENARIOS, NMPC_SCENARIOS
    assert set(EXPECTED) <= {p.stem for p in SCENARIOS.glob("*.toml")}
    assert set(DEMO_SCENARIOS) | set(NMPC_SCENARIOS) <= set(EXPECTED)


@pytest.mark.parametrize("stem", sorted(EXPECTED))
def test_scenario_file_matches_spec(stem):
    x0_entries, const_ref, bias, estimator_on = EXPECTED[stem]
    sc = load_scenario(SCENARIOS / f"{stem}.toml")
    assert sc.name == stem
    assert sc.duration_s == (TF if const_ref is None else 10.0)
    x0 = np.zeros(12)
    for name, value in x0_entries.items():
        x0[IDX[name]] = value
    np.testing.assert_allclose(sc.x0_vector(), x0, rtol=0, atol=1e-15)
    assert sc.rotor_bias == bias
    assert sc.estimator_enabled is estimator_on
    if const_ref is None:
        np.testing.assert_array_equal(sc.reference(0.0), [0.0, 1.0, 0.0, 0.0])
    else:
        for t in (0.0, 3.0, 10.0):
            np.testing.assert_allclose(sc.reference(t), const_ref, rtol=0, atol=1e-15)


@pytest.fixture(scope="module")
def path():
    return load_scenario(SCENARIOS / "p1_path.toml")


def test_path_corners_are_the_spec_list_halved():
    assert MPC_PATH_CORNERS.shape == (15, 2)
    np.testing.assert_array_equal(MPC_PATH_CORNERS[[0, 1, 5, 11, 14]],
                                  [[0, 0], [0, 1], [1.5, 0], [3.5, 0], [3.5, 1]])


def test_path_starts_at_the_second_corner(path):
    # SPEC §5: at t = 0 the reference is already (0, 2) halved.
    np.testing.assert_array_equal(path.reference(0.0), [0.0, 1.0, 0.0, 0.0])


def test_path_switches_when_the_arc_length_clock_reaches_each_corner(path):
    # Corner 1 at (0, 1) is 1 m from the start: reached at Tf * 1 / S.
    t1 = TF * 1.0 / PATH_LENGTH
    times = path_switch_times(MPC_PATH_CORNERS, TF)
    assert times[0] == 0.0 and times[-1] == pytest.approx(TF, abs=1e-12)
    assert times[1] == pytest.approx(t1, abs=1e-12)
    np.testing.assert_array_equal(path.reference(t1 - 1e-9)[:2], [0.0, 1.0])
    np.testing.assert_array_equal(path.reference(t1 + 1e-9)[:2], [0.5, 0.5])


def test_path_visits_every_corner_in_order_on_the_200_control_samples(path):
    # At Ts = 0.2 every segment lasts at least Tf * 0.5 / S = 1.7 s, so no corner is skipped.
    refs = np.array([path.reference(0.2 * k) for k in range(200)])
    changes = np.flatnonzero(np.any(np.diff(refs[:, :2], axis=0) != 0, axis=1)) + 1
    visited = refs[np.concatenate(([0], changes)), :2]
    np.testing.assert_array_equal(visited, MPC_PATH_CORNERS[1:])


def test_path_climbs_linearly_to_one_metre_with_zero_yaw(path):
    for t in (0.0, 10.0, 20.0, 39.8):
        assert path.reference(t)[2] == pytest.approx(t / TF, abs=1e-15)
        assert path.reference(t)[3] == 0.0
    assert path.reference(TF)[2] == 1.0


def test_path_holds_the_last_corner_after_tf(path):
    for t in (TF, TF + 0.2, TF + 100.0):
        np.testing.assert_array_equal(path.reference(t), [3.5, 1.0, 1.0, 0.0])


def test_zero_length_segment_is_skipped_without_breaking_the_clock():
    # A repeated corner has an empty interval; the others keep their arc-length times.
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    np.testing.assert_array_equal(path_switch_times(corners, 2.0), [0.0, 1.0, 1.0, 2.0])
    np.testing.assert_array_equal(path_reference(0.999, corners, 2.0)[:2], [1.0, 0.0])
    np.testing.assert_array_equal(path_reference(1.0, corners, 2.0)[:2], [1.0, 1.0])
    # repeated first corner: at t = 0 the reference is already the first distinct next corner
    start = np.array([[0.0, 0.0], [0.0, 0.0], [2.0, 0.0]])
    np.testing.assert_array_equal(path_reference(0.0, start, 2.0)[:2], [2.0, 0.0])


def test_tf_is_optional_and_defaults_to_40_s(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('name = "s"\nduration_s = 5.0\n[reference]\nkind = "mpc_path"\n')
    assert load_scenario(f).reference(20.0)[2] == pytest.approx(0.5, abs=1e-15)


def test_angles_in_degrees_and_defaults(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('name = "s"\nduration_s = 1\nrotor_bias = 0.05\n'
                 '[x0]\nroll_deg = 10\npitch = -0.1\nvz = 1\n[reference]\nkind = "constant"\npz = 1\n')
    sc = load_scenario(f)
    x0 = sc.x0_vector()
    assert x0[IDX["roll"]] == pytest.approx(math.radians(10.0), abs=1e-15)
    assert x0[IDX["pitch"]] == -0.1 and x0[IDX["vz"]] == 1.0
    np.testing.assert_array_equal(sc.reference(0.0), [0.0, 0.0, 1.0, 0.0])
    assert sc.estimator_enabled    # by default


BASE = 'name = "s"\nduration_s = 10.0\n'
CONST = '[reference]\nkind = "constant"\n'


@pytest.mark.parametrize("text, message", [
    (BASE + 'colour = "red"\n' + CONST, "'colour'"),
    (BASE + CONST + "px = 1\nyaw = 0.5\n", "'reference.yaw'"),
    (BASE + '[reference]\nkind = "mpc_path"\npx = 1\n', "'reference.px'"),
    (BASE + '[reference]\nkind = "circle"\n', "'reference.kind'"),
    (BASE + "[reference]\npx = 1\n", "'reference.kind'"),
    (BASE + '[reference]\nkind = "mpc_path"\ntf_s = 0\n', "'reference.tf_s'"),
    (BASE + CONST + 'pz = "high"\n', "'reference.pz'"),
    (BASE + "[x0]\nyaw = 0.1\nyaw_deg = 5\n" + CONST, "'x0.yaw'"),
    (BASE + "[x0]\nvz_deg = 5\n" + CONST, "'x0.vz_deg'"),
    (BASE + "[x0]\npx = true\n" + CONST, "'x0.px'"),
    (BASE + "x0 = 3\n" + CONST, "'x0'"),
    ('name = "s"\nduration_s = 0\n' + CONST, "'duration_s'"),
    ('name = "s"\nduration_s = "10"\n' + CONST, "'duration_s'"),
    ('name = "s"\n' + CONST, "'duration_s'"),
    ('name = 3\nduration_s = 10\n' + CONST, "'name'"),
    (BASE, "'reference'"),
    (BASE + 'estimator = "maybe"\n' + CONST, "'estimator'"),
    (BASE + "estimator = true\n" + CONST, "'estimator'"),
    (BASE + 'rotor_bias = "none"\n' + CONST, "'rotor_bias'"),
    (BASE + "rotor_bias = nan\n" + CONST, "'rotor_bias'"),
    ("name = \n", "not valid TOML"),
])
def test_bad_scenario_raises_scenario_error_naming_the_field(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario(f)


def test_scenario_error_is_a_value_error():
    assert issubclass(ScenarioError, ValueError)


@pytest.mark.parametrize("text, allowed", [
    (BASE + '[reference]\nkind = "circle"\n', "constant, mpc_path"),
    (BASE + 'estimator = "maybe"\n' + CONST, "allowed: on, off"),
    (BASE + 'estimator = "auto"\n' + CONST,
     "'estimator' = 'auto' (on only with a rotor_bias: gone, a controller cannot know the bias); allowed: on, off"),
    (BASE + CONST + "yaw = 0.5\n", "kind, px, py, pz, yaw_deg"),
])
def test_scenario_error_says_what_is_allowed(tmp_path, text, allowed):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ScenarioError, match=re.escape(allowed)):
        load_scenario(f)
