"""Behaviours of one step that the closed loops of SPEC §5 never need, pinned on the Python twin and
on the generated C (float as flown, double for exactness): yaw gives way before a rotor clips, the
yaw reference is taken modulo 2π, bad input applies the trim input, and the step's return value."""
import math

import numpy as np
import pytest
from conftest import bad_together
from quadmpc.codegen import status as st
from quadmpc.codegen.config import AXES
from quadmpc.codegen.model import IDX
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.reference.linear import ReferenceController

KINDS = ("python", "c-float", "c-double")
# agreement of quantities the step computes in its real type: float rounding of O(1) values
TOL = {"python": 1e-12, "c-float": 1e-6, "c-double": 1e-12}


@pytest.fixture(scope="module", params=KINDS)
def kind(request):
    return request.param


@pytest.fixture
def ctl(default_design, kind):
    c = (ReferenceController(default_design) if kind == "python"
         else CController(generated_dir(default_design.config, kind.split("-")[1])))
    c.reset()
    return c


def split(d, u):
    """The axis inputs the rotor commands carry: v_a = split_a . (u - us) (orthogonal patterns)."""
    return np.array([d.axes[a].split @ (u - d.us) for a in AXES])


def test_yaw_gives_way_before_a_rotor_clips(ctl, default_design, kind):
    """Pitched back (-0.02 rad) at rest, towards (1 m, 0, 2 m, 1 rad): every axis solves at its
    box edge (x +0.3, z +0.3, yaw -0.2), so rotor 3 would get 1.5009. The merge scales yaw back
    until that rotor sits exactly on 1.5: the rotors still carry x, y and z exactly, yaw at a factor
    0.996 (0 < scale < 1); no rotor is clipped (clipping rotor 3 would change the x and z inputs it
    carries)."""
    d = default_design
    x = np.zeros(12)
    x[IDX["pitch"]] = -0.02
    r = ctl.step(x, np.array([1.0, 0.0, 2.0, 1.0]))
    assert list(r.status) == [st.SOLVED] * 4
    base = d.us + r.v[:3] @ d.patterns[:3]
    assert base.max() <= d.config.plant.u_max and (base + r.v[3] * d.patterns[3]).max() > 1.5 + 5e-4
    carried = split(d, r.u)
    assert np.abs(carried[:3] - r.v[:3]).max() <= TOL[kind]
    scale = carried[3] / r.v[3]
    assert 0.99 < scale < 1.0 - 1e-4
    assert r.u.max() == pytest.approx(1.5, abs=TOL[kind])


@pytest.mark.parametrize("y0, ref, small", [(-179.0, 179.0, -2.0), (179.0, -179.0, 2.0), (170.0, -530.0, 20.0)])
def test_yaw_reference_is_taken_modulo_2pi(ctl, default_design, kind, y0, ref, small):
    """A reference across ±π (and one 2 turns away) is the short turn: the yaw input equals, to the
    real type's rounding, that of a fresh controller turning 0 -> the same small angle, well inside
    the box (a 358° turn would saturate it)."""
    deg = math.pi / 180.0
    x = np.zeros(12)
    x[IDX["yaw"]] = y0 * deg
    v = ctl.step(x, np.array([0.0, 0.0, 0.0, ref * deg])).v[3]
    ctl.reset()
    v_small = ctl.step(np.zeros(12), np.array([0.0, 0.0, 0.0, small * deg])).v[3]
    assert abs(v - v_small) <= 1e3 * TOL[kind] * max(1.0, abs(v_small))
    assert np.sign(v) == -np.sign(small) and abs(v) < default_design.axes["yaw"].input_hi - 1e-3


@pytest.mark.parametrize("axis, state", [(0, "px"), (1, "roll"), (2, "vz"), (3, "wz")])
def test_bad_input_applies_the_trim_input(ctl, default_design, kind, axis, state):
    """A NaN in an axis' state: that axis applies its last good target input (the trim input,
    -d_hat clamped to d_max: the input that held the biased hover; the Python twin's us_last, fed
    the same steps), with 0 iterations (x and y both, in the heading frame); the estimate is kept
    when z is the bad axis; the other axes solve."""
    twin = ReferenceController(default_design)
    x = np.zeros(12)
    x[IDX["pz"]] = -0.05
    for _ in range(10):
        last = ctl.step(x, np.zeros(4))
        twin.step(x, np.zeros(4))
    trim = twin.us_last[AXES[axis]]
    assert twin.us_last["z"] != 0.0
    bad = x.copy()
    bad[IDX[state]] = np.nan
    r = ctl.step(bad, np.zeros(4))
    bad_axes = [AXES.index(a) for a in bad_together(default_design, AXES[axis])]
    assert all(r.status[a] == st.BAD_INPUT and r.iterations[a] == 0 for a in bad_axes)
    assert all(r.status[a] == st.SOLVED for a in range(4) if a not in bad_axes)
    assert abs(r.v[axis] - trim) <= TOL[kind]
    if axis == 2:
        assert r.d_hat == last.d_hat


@pytest.mark.parametrize("bad_axes, far_axes", [((), ()), ((0,), ()), ((2, 3), ()), ((), (1,)), ((3,), (0,))])
def test_step_returns_the_status_of_the_first_axis_that_did_not_solve(default_design, bad_axes, far_axes):
    """quad_mpc_step returns 0 when every axis solved, else the status of the first axis (x, y, z,
    yaw) that did not: bad input on some axes, a reference 60 m away (infeasible) on others."""
    c = CController(generated_dir(default_design.config, "double"))
    c.reset()
    x, ref = np.zeros(12), np.zeros(4)
    for a in bad_axes:
        x[default_design.axes[AXES[a]].sub.index[0]] = np.nan
    for a in far_axes:
        ref[a] = 60.0
    r = c.step(x, ref)
    first = next((int(s) for s in r.status if s != st.SOLVED), st.SOLVED)
    assert c.returned == first
    assert (first != st.SOLVED) == bool(bad_axes or far_axes)


def test_unreachable_target_falls_back_in_c_as_in_python():
    """With position bounds on x (|px| <= 5 m, a config option), a reference of 8 m has a target
    outside the state constraints: Python and the C (double) both report TARGET_UNREACHABLE on x
    with 0 iterations and apply the same fallback input (to 1e-9), the other axes solving; a
    reference inside the bounds solves."""
    from quadmpc.codegen.config import load_config
    from quadmpc.codegen.design import design

    inf = math.inf
    d = design(load_config(overrides={"axes": {"x": {"state_min": [-inf, -0.035, -inf, -5.0],
                                                      "state_max": [inf, 0.035, inf, 5.0]}}}))
    py, c = ReferenceController(d), CController(generated_dir(d.config, "double"))
    for ref, status in (([8.0, 0, 0, 0], st.TARGET_UNREACHABLE), ([0.5, 0, 0, 0], st.SOLVED)):
        py.reset()
        c.reset()
        x = np.zeros(12)
        rp, rc = py.step(x, np.array(ref)), c.step(x, np.array(ref))
        assert rp.status[0] == status and list(rp.status) == list(rc.status)
        assert list(rp.status[1:]) == [st.SOLVED] * 3
        assert list(rp.iterations) == list(rc.iterations) and (rp.iterations[0] == 0) == (status != st.SOLVED)
        assert np.abs(rp.v - rc.v).max() <= 1e-9


def test_observer_starts_from_the_first_measurement(ctl, default_design, kind):
    """The z observer is initialized from the first good measurement (vz, pz) with d_hat = 0: from
    pz = 2 m, vz = 0.5 m/s the first step's innovation is zero, so d_hat stays exactly 0, and the
    next steps follow the Python twin's estimate."""
    x = np.zeros(12)
    x[IDX["pz"]], x[IDX["vz"]] = 2.0, 0.5
    twin = ReferenceController(default_design)
    twin.reset()
    r, rt = ctl.step(x, np.zeros(4)), twin.step(x, np.zeros(4))
    assert r.d_hat == 0.0 and rt.d_hat == 0.0
    x[IDX["pz"]] = 2.05
    for _ in range(3):
        r, rt = ctl.step(x, np.zeros(4)), twin.step(x, np.zeros(4))
        assert abs(r.d_hat - rt.d_hat) <= 1e3 * TOL[kind] and r.d_hat != 0.0


def test_bad_input_before_any_good_step_applies_hover(ctl, kind):
    """Bad input on the very first step: the axis has no target input yet and applies 0 (hover on
    that axis; a bad px takes y along in the heading frame); the estimate is 0."""
    x = np.zeros(12)
    x[IDX["px"]] = np.nan
    x[IDX["vz"]] = np.inf
    r = ctl.step(x, np.zeros(4))
    assert list(r.status) == [st.BAD_INPUT, st.BAD_INPUT, st.BAD_INPUT, st.SOLVED]
    assert r.v[0] == r.v[1] == r.v[2] == 0.0 and r.d_hat == 0.0


def test_plausibility_limits_are_inclusive(ctl, default_design, kind):
    """config [limits]: a state or reference exactly at its limit is plausible (the axis answers
    with a solver status, not BAD_INPUT); a hair beyond it is rejected."""
    lim = default_design.config.limits
    for value, bad in ((lim.max_abs_position, False), (lim.max_abs_position * (1 + 1e-6), True)):
        ctl.reset()
        r = ctl.step(np.zeros(12), np.array([0.0, -value, 0.0, 0.0]))
        assert (r.status[1] == st.BAD_INPUT) == bad, (value, r.status)
        ctl.reset()
        x = np.zeros(12)
        x[IDX["vx"]] = value / lim.max_abs_position * lim.max_abs_velocity
        r = ctl.step(x, np.zeros(4))
        assert (r.status[0] == st.BAD_INPUT) == bad, (value, r.status)
