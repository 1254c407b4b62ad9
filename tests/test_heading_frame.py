"""[design] xy_frame = "heading" (issue 25, item 3, the default): the x and y MPCs in the frame of the
present heading, where SPEC §2's x/y subsystems are exact at hover for a rigid body, the body's
turning cancelled (Design.decoupling) and their tilt box shrunk by the turn the yaw axis plans
(heading_shrink); the generated C and its Python twin in lockstep, and closed loops on the rigid
body and on MuJoCo."""
import dataclasses

import numpy as np
import pytest
from conftest import SCENARIOS, solver_config
from quadmpc.codegen import status as st
from quadmpc.codegen.config import AXES, ConfigError, load_config
from quadmpc.codegen.design import design, heading_shrink
from quadmpc.codegen.model import IDX, rotation
from quadmpc.firmware_sim.controllers import make_controller
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.loop.plant import make_plant
from quadmpc.firmware_sim.loop.runner import fly as fly_scenario
from quadmpc.firmware_sim.loop.scenario import ScenarioError, load_scenario
from quadmpc.firmware_sim.reference.linear import ReferenceController
from test_sil_parity import hostile_lockstep

HEADING = {"design": {"xy_frame": "heading"}}
SETTLE_S = 8.0          # issue 25's acceptance: every axis within 8 s
MAX_TILT = 0.0351       # rad, roll and pitch
# Turning in place, noise-free: the heading-frame x and y states stay at their targets, so their
# inputs are rounding (measured: 2e-16 in the twin, 1.2e-7 in the float C, whose positions of 2 m
# round at 1.2e-7 m). Filters not turned with the heading see a prior off by the position times the
# turn of a sample (about 0.1 m at the yaw's pace) and answer with inputs of 0.01 and more.
TURN_INPUT_MAX = 1e-5


def heading_design(profile=None, frame="heading"):
    return design(load_config(profile, overrides={"design": {"xy_frame": frame}}))


@pytest.fixture(scope="module")
def designs():
    """(profile, frame) -> design, each made once."""
    cache = {}

    def get(profile=None, frame="heading"):
        if (profile, frame) not in cache:
            cache[profile, frame] = heading_design(profile, frame)
        return cache[profile, frame]
    return get


@pytest.fixture(scope="module")
def flown(designs):
    """flown(scenario, plant, profile=None, frame="heading") -> (run, metrics) of the float C, each once."""
    cache = {}

    def get(name, plant, profile=None, frame="heading"):
        key = (name, plant, profile, frame)
        if key not in cache:
            d = designs(profile, frame)
            cache[key] = fly_scenario(name, make_controller("c", d, "float"), d, plant)
        return cache[key]
    return get


def test_xy_frame_is_checked_and_heading_by_default():
    assert load_config().xy_frame == "heading" and load_config().plant.model == "rigid"
    assert load_config(overrides={"design": {"xy_frame": "world"}}).xy_frame == "world"
    with pytest.raises(ConfigError, match=r"'design.xy_frame' = 'body'; allowed: 'world', 'heading'"):
        load_config(overrides={"design": {"xy_frame": "body"}})


def test_ramp_reference(tmp_path):
    # t1_all_yaw_turn: x, y, z step at t = 0, the yaw ramps through a full turn over 4 s
    sc = load_scenario("t1_all_yaw_turn")
    full = np.array([-2.0, -2.0, -2.0, 2 * np.pi])
    assert np.array_equal(sc.reference(0.0), [-2.0, -2.0, -2.0, 0.0])
    assert np.allclose(sc.reference(1.0), [-2.0, -2.0, -2.0, np.pi / 2])
    assert np.allclose(sc.reference(4.0), full) and np.allclose(sc.reference(9.0), full)
    path = tmp_path / "s.toml"       # one duration for all four
    path.write_text('name = "s"\nduration_s = 1.0\n[reference]\nkind = "ramp"\nramp_s = 2.0\npx = 1.0\nyaw_deg = 90.0\n')
    assert np.allclose(load_scenario(path).reference(1.0), [0.5, 0.0, 0.0, np.pi / 4])


LIST_ERROR = "'reference.ramp_s' must be a number > 0 or a list of 4 numbers >= 0"


@pytest.mark.parametrize("table, message", [
    ('kind = "ramp"\npx = 1.0', "'reference.ramp_s' is required"),
    ('kind = "ramp"\nramp_s = 0.0', "'reference.ramp_s' must be > 0"),
    ('kind = "ramp"\nramp_s = [1.0, 2.0]', LIST_ERROR),
    ('kind = "ramp"\nramp_s = [1.0, 2.0, -1.0, 0.0]', LIST_ERROR),
    ('kind = "ramp"\nramp_s = [0.0, 0.0, 0.0, 0.0]', LIST_ERROR),
    ('kind = "constant"\nramp_s = 2.0', "unknown key 'reference.ramp_s'"),
])
def test_ramp_reference_errors(tmp_path, table, message):
    path = tmp_path / "s.toml"
    path.write_text(f'name = "s"\nduration_s = 1.0\n[reference]\n{table}\n')
    with pytest.raises(ScenarioError, match=message):
        load_scenario(path)


# ---------------------------------------------------------------- the C and its twin, turning

@pytest.fixture(scope="module", params=["osqp", "active_set"])
def turning_lockstep(request):
    """Per solver: the twin flies t1_all and t1_all_yaw90 on the rigid body in the heading frame,
    both C builds get the same state and reference. Rows (python, double, float) per scenario."""
    d = design(solver_config(request.param, HEADING))
    c_double = CController(generated_dir(d.config, "double"))
    c_float = CController(generated_dir(d.config, "float"))
    out = {}
    for name in ("t1_all", "t1_all_yaw90"):
        sc = load_scenario(SCENARIOS / f"{name}.toml")
        py = ReferenceController(d)
        for ctl in (py, c_double, c_float):
            ctl.reset()
        plant = make_plant(dataclasses.replace(d.config.plant, model="rigid"), d.config.Ts)
        x = plant.initial_state(sc.x0_vector())
        rows = []
        for k in range(round(sc.duration_s / d.config.Ts)):
            ref = sc.reference(k * d.config.Ts)
            rp = py.step(x[:12], ref)
            rows.append((rp, c_double.step(x[:12], ref), c_float.step(x[:12], ref)))
            x = plant.step(x, rp.u, k * d.config.Ts)
        out[name] = rows
    return out


@pytest.mark.parametrize("name", ("t1_all", "t1_all_yaw90"))
def test_heading_double_build_equals_python(turning_lockstep, name):
    """As tests/test_sil_parity.py: rotor commands to 1e-6, identical statuses and iterations, the
    disturbance estimate to 1e-9; the float build within 1e-3 with the same statuses."""
    for rp, rd, rf in turning_lockstep[name]:
        assert np.abs(rp.u - rd.u).max() <= 1e-6 and np.abs(rp.v - rd.v).max() <= 1e-6
        assert list(rp.status) == list(rd.status) and list(rp.iterations) == list(rd.iterations)
        assert abs(rp.d_hat - rd.d_hat) <= 1e-9
        assert np.abs(rp.u - rf.u).max() <= 1e-3 and list(rp.status) == list(rf.status)


def test_heading_twin_and_c_on_every_branch():
    """The hostile lockstep of tests/test_sil_parity.py in the heading frame: a NaN px (x and y
    both bad: each mixes both), an implausible vz, a NaN yaw reference and an infinite yaw rate (the
    heading held at its last good value), references 60 m away: the double build gives the twin's
    inputs to 1e-6 with identical statuses, the float build within 1e-3. With OSQP
    (configs/osqp.toml): the active set's twin shrinks the tilt box with numpy's sine, which
    tests/test_sil_parity.py's hostile study explains."""
    d = heading_design("osqp")
    sc = dataclasses.replace(load_scenario(SCENARIOS / "t1_all.toml"), rotor_bias=-0.2)
    rows = hostile_lockstep(d, CController(generated_dir(d.config, "double")),
                            CController(generated_dir(d.config, "float")), sc, 50)
    for rp, rd, rf, _ in rows:
        assert list(rp.status) == list(rd.status) == list(rf.status)
        assert list(rp.iterations) == list(rd.iterations)
        assert np.abs(rp.v - rd.v).max() <= 1e-6 and np.abs(rp.u - rd.u).max() <= 1e-6
        assert np.abs(rp.u - rf.u).max() <= 1e-3
    status = np.array([rp.status for rp, *_ in rows])
    x, y = AXES.index("x"), AXES.index("y")
    assert (status[6:8, [x, y]] == st.BAD_INPUT).all()     # the NaN px: y is bad too
    assert (status[30, [x, y]] == st.SOLVED).all()          # the yaw rate inf: x and y fly on


@pytest.mark.parametrize("offset", (np.nan, 1.0))
def test_a_yaw_glitch_cannot_corrupt_x_and_y(designs, offset):
    """Mid-turn, the measured yaw 1 rad off for one sample (beyond the yaw filter's gate: x and y
    turn by its prediction) or NaN for three (the heading held at its last good value): x and y
    keep solving, their inputs within 1e-3 of the clean flight's with the glitch rejected and within
    0.1 with the heading held (0.2 rad behind after three samples at 0.35 rad/s; measured 0.05)."""
    d = designs()
    sc = load_scenario(SCENARIOS / "t1_all_yaw90.toml")
    c = CController(generated_dir(d.config, "float"))     # one library, one state: clean first
    plant = make_plant(dataclasses.replace(d.config.plant, model="rigid"), d.config.Ts)
    x = plant.initial_state(sc.x0_vector())
    c.reset()
    flight = []
    for k in range(20):
        ref = sc.reference(k * d.config.Ts)
        r = c.step(x[:12], ref)
        flight.append((x[:12].copy(), ref, r.v))
        x = plant.step(x, r.u, k * d.config.Ts)
    bad = (10, 11, 12) if np.isnan(offset) else (10,)
    c.reset()
    worst = 0.0
    for k, (xk, ref, v) in enumerate(flight):
        xm = xk.copy()
        if k in bad:
            xm[IDX["yaw"]] += offset
        r = c.step(xm, ref)
        if k in bad:
            assert r.status[AXES.index("x")] == st.SOLVED and r.status[AXES.index("y")] == st.SOLVED
        worst = max(worst, np.abs(r.v[:2] - v[:2]).max())
    assert worst <= (0.1 if np.isnan(offset) else 1e-3)


# ---------------------------------------------------------------- closed loops on real physics

def assert_settles(m):
    for axis in AXES:
        s = m["settling_time_s"][axis]
        assert s is not None and s <= SETTLE_S, (axis, m["settling_time_s"])
    assert max(m["max_abs_roll_rad"], m["max_abs_pitch_rad"]) <= MAX_TILT


TURNS = ("t1_all", "t1_all_yaw90", "t1_all_yaw180", "t1_all_yaw_turn")


@pytest.mark.parametrize("plant", ("rigid", "mujoco"))
@pytest.mark.parametrize("profile", (None, "flight"))
@pytest.mark.parametrize("name", TURNS)
def test_heading_frame_settles_at_any_heading(flown, plant, profile, name):
    """Issue 25's acceptance: the generated C (float; the default config, OSQP, and the flight
    profile, the active set) flies T1 all with a yaw step of 45, 90 and 180 deg and with the yaw
    ramping through a full turn in 4 s while x and y move: every axis within 8 s, roll and pitch
    within 0.0351 rad, on the rigid body and on MuJoCo (measured, both plants and profiles: x / y
    6.2 / 5.8, 6.6 / 6.4, 7.2 / 6.0, 5.6 / 5.8 s; tilt at most 0.0331; the turn's yaw 8.0 s)."""
    assert_settles(flown(name, plant, profile)[1])


@pytest.mark.parametrize("name", ("t1_all_yaw180", "t1_all_yaw_turn"))
def test_what_fast_turns_need(designs, name):
    """The two parts of the heading frame a fast turn needs, each removed from the twin (the C's
    lockstep twin, tests above): without the decoupling inputs the full turn leaves x and y
    unsettled or tilts beyond the bound (the tilt rates spin at Izz / Ixx of the yaw rate); without
    the shrunk tilt box the 180 deg turn tilts beyond it (measured 0.0365 and 0.0393 rad)."""
    d = designs()

    def fly(**patch):
        c = ReferenceController(d)
        for attr, value in patch.items():
            setattr(c, attr, value.__get__(c))
        return fly_scenario(name, c, d, "rigid")[1]

    no_decoupling = fly(decoupling=lambda self: np.zeros(4))
    no_shrink = fly(shrinks=lambda self, a: False)
    for m in (no_decoupling, no_shrink):
        with pytest.raises(AssertionError):
            assert_settles(m)


def test_decoupling_keeps_the_tilt_rate_in_the_world(designs):
    """Yawing at 1.5 rad/s with a roll rate of 0.05 rad/s, one sample of the rigid body: with the
    decoupling inputs (held over the sample, as the C applies them) the tilt rate (the body's x/y
    rate in the world) moves by under a fifth of what it moves without (measured 0.0034 against
    0.022 rad/s), where the x and y models hold it."""
    d = designs()
    plant = make_plant(d.config.plant, d.config.Ts)
    x = np.zeros(12)
    x[IDX["wz"]], x[IDX["wx"]] = 1.5, 0.05
    cx, cy = d.decoupling

    def tilt_rate(s):
        return (rotation(*s[3:6], "rigid") @ np.array([s[0], s[1], 0.0]))[:2]

    moved = []
    for on in (False, True):
        v = np.zeros(4)
        if on:
            v[AXES.index("x")] = cx * x[IDX["wz"]] * x[IDX["wx"]]
            v[AXES.index("y")] = cy * x[IDX["wz"]] * x[IDX["wy"]]
        s = plant.step(plant.initial_state(x), d.us + d.patterns.T @ v, 0.0)
        moved.append(np.linalg.norm(tilt_rate(s) - tilt_rate(x)))
    assert moved[1] < 0.2 * moved[0]


def test_the_tilt_box_shrinks_with_the_planned_turn():
    """heading_shrink: the box keeps all of itself without a turn, 1/sqrt(2) at 45 deg, all again
    at 90 deg (roll and pitch exchange); a box of that share turned by the angle stays inside the
    body's box, and a larger one does not."""
    turns = np.array([0.0, np.pi / 4, np.pi / 2, 2.0, -0.3])
    f = heading_shrink(turns)
    np.testing.assert_allclose(f[:3], [1.0, 1 / np.sqrt(2), 1.0], rtol=1e-12)
    corners = np.array([[1.0, 1.0, -1.0, -1.0], [1.0, -1.0, 1.0, -1.0]])
    for t, share in zip(turns, f):
        c, s = np.cos(t), np.sin(t)
        turned = np.array([[c, s], [-s, c]]) @ corners
        assert np.abs(share * turned).max() <= 1 + 1e-12 < np.abs(1.01 * share * turned).max()


def test_world_frame_does_not_settle_on_a_rigid_body(flown):
    """The same C in the world frame: x and y do not settle on the rigid body (measured: 0.70 /
    0.21 m off at 10 s), so the rotation is what makes t1_all settle."""
    m = flown("t1_all", "rigid", frame="world")[1]
    assert m["settling_time_s"]["x"] is None and m["settling_time_s"]["y"] is None
    assert m["final_error"]["x"] > 0.1


def test_a_turning_vehicle_does_not_kick_its_filters(flown):
    """Hover at (2, 2) m while the heading turns 90 deg: the x and y inputs stay at rounding level
    (TURN_INPUT_MAX) and the vehicle stays where it is."""
    run, m = flown("hover_turn90", "rigid")
    assert np.abs(run.v[:, :2]).max() <= TURN_INPUT_MAX
    assert np.abs(run.x[:, [IDX["px"], IDX["py"]]] - 2.0).max() <= 1e-5
    assert m["settling_time_s"]["yaw"] <= SETTLE_S
