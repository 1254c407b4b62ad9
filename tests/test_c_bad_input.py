"""Bad input through the C API (float build, as flown): every call answers with a status and a
finite command inside the rotor limits, rejected calls leave the observer alone, and good input
brings every axis back to solved."""
import json
import math
import shutil

import numpy as np
import pytest
from conftest import INPUT_TOL, axis_boxes, bad_together, merged, solver_config
from quadmpc.codegen import status as st
from quadmpc.codegen.config import AXES, load_config
from quadmpc.codegen.model import IDX
from quadmpc.codegen.pin import manifest_files
from quadmpc.firmware_sim.host.linear import CController, generated_dir

HOVER = np.zeros(12)
REF0 = np.zeros(4)
REF_AXIS = {0: "x", 1: "y", 2: "z", 3: "yaw"}
STATE_AXIS = {"wy": 0, "pitch": 0, "vx": 0, "px": 0, "wx": 1, "roll": 1, "vy": 1, "py": 1,
              "vz": 2, "pz": 2, "wz": 3, "yaw": 3}


@pytest.fixture(params=["osqp", "active_set"])
def ctl(request):
    """The float build with either QP solver ([qp] solver): the same API, the same answers to bad input."""
    c = CController(generated_dir(solver_config(request.param), "float"))
    c.reset()
    return c


_DESIGN = {}


@pytest.fixture(autouse=True)
def _design(default_design):
    _DESIGN["d"] = default_design


def bad_with(axis: int) -> list:
    """The axes bad input of `axis` makes bad (conftest.bad_together: x and y together in the
    heading frame, the default)."""
    return [AXES.index(a) for a in bad_together(_DESIGN["d"], AXES[axis])]


def safe(r):
    """A safe answer, asserted on what the step computed: finite axis inputs inside their boxes
    (conftest.INPUT_TOL, OSQP's residual; the float active set's compensated first input: measured
    1.2e-8 beyond its box at most, far states and their recovery), rotor commands finite and equal to their unclipped merge (float rounding),
    so inside [0, 1.5] without the final clip."""
    d = _DESIGN["d"]
    lo, hi = axis_boxes(d)
    return bool(np.all(np.isfinite(r.v)) and np.all(r.v >= lo - INPUT_TOL) and np.all(r.v <= hi + INPUT_TOL)
                and np.all(np.isfinite(r.u)) and np.abs(r.u - merged(d, r.v)).max() <= 1e-6
                and np.all(r.u >= 0.0) and np.all(r.u <= 1.5))


def biased_warmup(ctl, steps=10):
    """Drive the observer away from zero: a state that keeps pz below its reference."""
    x = HOVER.copy()
    x[IDX["pz"]] = -0.05
    for _ in range(steps):
        r = ctl.step(x, REF0)
    assert abs(r.d_hat) > 1e-4
    return r.d_hat


def recover(ctl, calls=30):
    for _ in range(calls):
        r = ctl.step(HOVER, REF0)
        assert safe(r)
    return r


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("state", sorted(IDX, key=IDX.get))
def test_non_finite_state_entry(ctl, bad, state):
    """NaN/±Inf in one state: that axis reports BAD_INPUT (x and y together: in the heading frame,
    the default, each mixes both), the others still solve, the command is safe, d_hat is untouched
    when the z axis is the bad one; then recovery."""
    d0 = biased_warmup(ctl)
    x = HOVER.copy()
    x[IDX[state]] = bad
    r = ctl.step(x, REF0)
    axis = STATE_AXIS[state]
    assert safe(r)
    assert all(r.status[a] == st.BAD_INPUT for a in bad_with(axis))
    assert all(r.status[a] != st.BAD_INPUT for a in range(4) if a not in bad_with(axis))
    if axis == 2:
        assert r.d_hat == d0
    assert list(recover(ctl).status) == [st.SOLVED] * 4


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf, 1e6, -1e6])
@pytest.mark.parametrize("entry", range(4))
def test_bad_reference_entry(ctl, bad, entry):
    """A non-finite or absurd (1e6 m / rad) reference entry is rejected on its axis (and on its
    x / y partner, in the heading frame), never on z or yaw for an x / y entry."""
    d0 = biased_warmup(ctl)
    ref = REF0.copy()
    ref[entry] = bad
    r = ctl.step(HOVER, ref)
    assert safe(r) and all(r.status[a] == st.BAD_INPUT for a in bad_with(entry))
    assert all(r.status[a] != st.BAD_INPUT for a in range(4) if a not in bad_with(entry))
    if entry == 2:
        assert r.d_hat == d0
    assert list(recover(ctl).status) == [st.SOLVED] * 4


@pytest.mark.parametrize("state, value", [("px", 50.0), ("py", -50.0), ("pz", 50.0), ("roll", 1.0),
                                          ("pitch", -1.0), ("yaw", 30.0), ("vx", 10.0), ("wz", 5.0)])
def test_state_far_outside_the_feasible_set(ctl, state, value):
    """Finite but infeasible (e.g. 50 m from the target, 1 rad roll): a non-solved status on that
    axis with the saturated-LQR fallback, a safe command, and recovery once back near hover.
    (Yaw and z have no state constraints: a far yaw is just a turn, which must solve.)"""
    x = HOVER.copy()
    x[IDX[state]] = value
    ctl.reset(in_flight=True)                # a vehicle flying in that state: its rate believed
    r = ctl.step(x, REF0)
    assert safe(r)
    axis = STATE_AXIS[state]
    if state in ("yaw",):
        assert r.status[axis] == st.SOLVED
    elif state in ("px", "py", "pz", "roll", "pitch", "vx", "wz"):
        # the float active set may also give up with SOLVER_ERROR (measured: roll 1 rad, 77 iterations)
        assert r.status[axis] in (st.PRIMAL_INFEASIBLE, st.MAX_ITER, st.SOLVER_ERROR)
    assert list(recover(ctl).status) == [st.SOLVED] * 4


def test_alternating_bad_and_good_calls(ctl):
    """Bad, good, bad, good ...: never an undefined answer; d_hat only moves on good z input."""
    rng = np.random.default_rng(1)
    biased_warmup(ctl)
    last_d = None
    for k in range(200):
        x = HOVER + rng.normal(scale=0.01, size=12)
        ref = REF0.copy()
        bad = k % 2 == 0
        if bad:
            choice = rng.integers(4)
            if choice == 0:
                x[rng.integers(12)] = math.nan
            elif choice == 1:
                ref[rng.integers(4)] = math.inf
            elif choice == 2:
                x[IDX["pz"]] = -math.inf
            else:
                ref[2] = 1e6
        r = ctl.step(x, ref)
        assert safe(r)
        assert all(s in st.NAMES for s in r.status)
        z_bad = not (np.isfinite(x[IDX["pz"]]) and np.isfinite(x[IDX["vz"]]) and abs(ref[2]) < 1e3)
        if z_bad and last_d is not None:
            assert r.d_hat == last_d
        last_d = r.d_hat
    assert list(recover(ctl).status) == [st.SOLVED] * 4


def test_far_but_plausible_reference_flies_the_fallback_towards_it(ctl, default_design):
    """A reference 50 m away is plausible but unreachable within the horizon: the x axis reports
    no solve (the QP is infeasible: OSQP certifies it, or, with the soft angle bounds, reaches
    its cap first) and applies the saturated LQR with its position error clamped, i.e. it
    accelerates towards the target without exceeding the input box."""
    r = ctl.step(HOVER, np.array([50.0, 0, 0, 0]))
    assert r.status[0] in (st.PRIMAL_INFEASIBLE, st.MAX_ITER) and safe(r)
    v_x = (r.u[2] - r.u[0]) / 2
    assert 0 < v_x <= default_design.axes["x"].input_hi + 1e-6


def test_a_failed_bound_update_is_a_solver_error(tmp_path):
    """osqp_update_data_vec refuses bounds with l > u and leaves the old ones in place (and OSQP's
    last status). A copy of the generated C that passes l and u swapped makes every update fail:
    every axis must then report SOLVER_ERROR and apply its fallback, never a step solved on the
    stale bounds of the previous call."""
    folder = tmp_path / "swapped"
    shutil.copytree(generated_dir(solver_config("osqp"), "float"), folder)
    source = folder / "quad_mpc.c"
    call = "osqp_update_data_vec(ax->solver, NULL, qp_l, qp_u)"
    assert call in source.read_text()
    source.write_text(source.read_text().replace(call, "osqp_update_data_vec(ax->solver, NULL, qp_u, qp_l)"))
    manifest = json.loads((folder / "manifest.json").read_text())
    (folder / "manifest.json").unlink()
    manifest["files"] = manifest_files(folder)    # the build checks the copy against its manifest
    (folder / "manifest.json").write_text(json.dumps(manifest))
    ctl = CController(folder)
    for _ in range(3):
        r = ctl.step(HOVER, REF0)
        assert safe(r)
        assert list(r.status) == [st.SOLVER_ERROR] * 4
        assert list(r.iterations) == [0] * 4
