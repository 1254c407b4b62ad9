"""The generated C against the Python reference controller, and both against the exact QP optimum.

Lockstep: the Python controller flies the scenario; at every sample the C controllers receive the
same state and reference (each keeps its own warm starts and observer, fed its own command).
"""
import dataclasses

import daqp
import numpy as np
import pytest
from conftest import SCENARIOS, solver_config
from quadmpc.codegen import status as st
from quadmpc.codegen.config import AXES, load_config, uniform_caps
from quadmpc.codegen.design import design
from quadmpc.codegen.model import IDX
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.loop.plant import Plant
from quadmpc.firmware_sim.loop.scenario import load_scenario
from quadmpc.firmware_sim.reference.linear import ReferenceController

SCENARIOS_CHECKED = ("p1_path", "d1_path", "d1_t1_all")


def bounds(qp, theta, shrink=None):
    """(q, l, u) of the axis QP at parameters theta, its state box shrunk by `shrink` (the x and y
    QPs' shares of a turning heading, ReferenceController.shrink; None: not shrunk)."""
    q, l, u = qp.vectors(theta[:qp.n], theta[qp.n:2 * qp.n], theta[-1])
    if shrink is not None:
        dl, du = qp.shrunk_state_rows(shrink)
        l, u = l + dl, u + du
    return q, l, u


def exact_solution(qp, theta, shrink=None):
    """The exact optimum of the axis QP for parameters theta (DAQP, dual active set)."""
    q, l, u = bounds(qp, theta, shrink)
    x, _, flag, _ = daqp.solve(qp.P, q, qp.A, np.minimum(u, 1e30), np.maximum(l, -1e30),
                               np.zeros(qp.nc, dtype=np.int32), primal_tol=1e-10)
    assert flag == 1
    return np.array(x)


def exact_first_input(qp, theta, shrink=None):
    """v_0 at the exact optimum of the axis QP for parameters theta."""
    return qp.first_input(theta, exact_solution(qp, theta, shrink))


def state_rows_bind(qp, theta, shrink=None) -> bool:
    """Whether a state-box row (the soft pitch/roll bound) is active at the exact optimum."""
    z = exact_solution(qp, theta, shrink)
    _, l, u = bounds(qp, theta, shrink)
    rows = slice(qp.rows["state"].start, qp.rows["state"].stop)
    Az = qp.A[rows] @ z
    return bool(np.any(np.isclose(Az, u[rows], atol=1e-7) | np.isclose(Az, l[rows], atol=1e-7)))


def start(d, scenario, controllers):
    """Reset the controllers for `scenario`; returns its plant and initial state."""
    for ctl in controllers:
        ctl.reset()
        ctl.set_estimator(scenario.estimator_enabled)
    return Plant(d.config.plant, d.config.Ts, rotor_bias=scenario.rotor_bias), scenario.x0_vector()




def cap(ax, solver: str) -> int:
    """The iteration cap of an axis design under its config's solver."""
    return ax.active_set.max_iter if solver == "active_set" else ax.max_iter


@pytest.fixture(scope="module", params=["osqp", "active_set"])
def lockstep(request):
    """Per solver ([qp] solver), the rows of every checked scenario: (Python, C double, C float,
    error of the Python's first input against the exact optimum per solved axis, a state row binds)."""
    d = design(solver_config(request.param))
    c_double = CController(generated_dir(d.config, "double"))
    c_float = CController(generated_dir(d.config, "float"))
    out = {}
    for name in SCENARIOS_CHECKED:
        sc = load_scenario(SCENARIOS / f"{name}.toml")
        py = ReferenceController(d)
        plant, x = start(d, sc, (py, c_double, c_float))
        rows = []
        for k in range(round(sc.duration_s / d.config.Ts)):
            ref = sc.reference(k * d.config.Ts)
            rp = py.step(x, ref)
            solved = [a for a, s in zip(AXES, rp.status) if s == 0]
            shrink = {a: py.shrink if py.shrinks(a) else None for a in AXES}
            err = {a: abs(py.last_v[a] - exact_first_input(d.axes[a].qp, py.last_theta[a], shrink[a])) for a in solved}
            binds = any(state_rows_bind(d.axes[a].qp, py.last_theta[a], shrink[a]) for a in solved if a in ("x", "y"))
            rows.append((rp, c_double.step(x, ref), c_float.step(x, ref), err, binds))
            x = plant.step(x, rp.u)
        out[name] = rows
    out["solver"] = request.param
    return out


@pytest.mark.parametrize("name", SCENARIOS_CHECKED)
def test_double_build_equals_python(lockstep, name):
    """Same data, settings and warm starts: rotor commands agree to 1e-6 at every step, statuses
    and iteration counts are identical, and so is the disturbance estimate (to 1e-9)."""
    for rp, rd, *_ in lockstep[name]:
        assert np.abs(rp.u - rd.u).max() <= 1e-6
        assert list(rp.status) == list(rd.status)
        assert list(rp.iterations) == list(rd.iterations)
        assert abs(rp.d_hat - rd.d_hat) <= 1e-9


@pytest.mark.parametrize("name", SCENARIOS_CHECKED)
def test_float_build_stays_close(lockstep, name):
    """Single precision: rotor commands within 1e-3 of the double-precision reference at every step,
    and the same status on every axis."""
    worst = max(np.abs(rp.u - rf.u).max() for rp, _, rf, *_ in lockstep[name])
    assert worst <= 1e-3
    for rp, _, rf, *_ in lockstep[name]:
        assert list(rp.status) == list(rf.status)


def test_parity_covers_binding_constraints_and_the_observer(lockstep):
    """The checked steps include solves where the pitch/roll bound binds (a state-box row active at
    the exact optimum of the x or y QP) and a converged, non-zero disturbance estimate."""
    rows = lockstep["d1_path"]
    assert sum(binds for *_, binds in rows) >= 10
    assert abs(rows[-1][0].d_hat + 0.1) < 1e-3


@pytest.mark.parametrize("name", ("p1_path", "d1_path"))
def test_first_input_is_accurate(lockstep, name):
    """Parity is not accuracy: against the exact optimum of the same QP, the applied first input is
    within p95 <= 1e-3 and max <= 2e-2 (subsystem input units) over every solved axis step; with the
    active-set solver, which is exact, within 1e-9, and every axis solves every step."""
    errs = np.array([e for _, _, _, err, _ in lockstep[name] for e in err.values()])
    assert len(errs) > 700
    assert np.percentile(errs, 95) <= 1e-3
    assert errs.max() <= 2e-2
    if lockstep["solver"] == "active_set":
        assert errs.max() <= 1e-9
        assert all((rp.status == 0).all() for rp, *_ in lockstep[name])


@pytest.mark.parametrize("profile", ("flight", "flight_osqp"))
@pytest.mark.parametrize("name", ("t1_all", "r1_yaw_neg"))
def test_flight_double_build_equals_python(profile, name):
    """The flight profiles, configs/flight.toml (the active-set solver at its flight caps) and
    configs/flight_osqp.toml (OSQP, the reference governor and tight caps): the double build still
    gives the Python controller's rotor commands to 1e-6, with identical statuses and iterations,
    each within its axis' cap."""
    d = design(load_config(profile))
    sc = load_scenario(SCENARIOS / f"{name}.toml")
    py, c = ReferenceController(d), CController(generated_dir(d.config, "double"))
    c.reset()
    plant = Plant(d.config.plant, d.config.Ts, rotor_bias=sc.rotor_bias)
    x = sc.x0_vector()
    for k in range(round(sc.duration_s / d.config.Ts)):
        ref = sc.reference(k * d.config.Ts)
        rp, rc = py.step(x, ref), c.step(x, ref)
        assert np.abs(rp.u - rc.u).max() <= 1e-6 and list(rp.status) == list(rc.status)
        assert list(rp.iterations) == list(rc.iterations)
        assert all(rc.iterations[i] <= cap(d.axes[a], d.config.qp_solver) for i, a in enumerate(AXES))
        x = plant.step(x, rp.u)


# ---------------------------------------------------------------- the branches a clean flight never takes

def hostile_inputs(k: int, x: np.ndarray, ref: np.ndarray):
    """What the controllers are handed at sample k of a hostile lockstep: the flown state and
    reference, corrupted on a schedule: a NaN or implausible state entry (BAD_INPUT on that axis,
    its plan ageing), a NaN reference, and a reference 60 m away for a few samples (infeasible QPs:
    the fallback, its plan ageing too)."""
    x, ref = x.copy(), ref.copy()
    if k in (6, 7):
        x[IDX["px"]] = np.nan
    if k == 8:
        x[IDX["vz"]] = 1e6
    if k == 21:
        ref[3] = np.nan
    if 14 <= k < 18:
        ref[1] = 60.0
    if k == 30:
        x[IDX["wz"]] = np.inf
    return x, ref


def hostile_lockstep(d, c_double, c_float, scenario, steps):
    """The Python twin flies `scenario` on the nonlinear plant; both C builds get the same
    (hostile) inputs. Rows: (python, double, float) StepResults and the branches the Python twin
    took at that sample, per axis."""
    py = ReferenceController(d)
    plant, x = start(d, scenario, (py, c_double, c_float))
    rows = []
    for k in range(steps):
        xi, ri = hostile_inputs(k, x, scenario.reference(k * d.config.Ts))
        age = {a: py.plan_age[a] if a in py.plan else None for a in AXES}
        rp = py.step(xi, ri)
        branches = []
        for i, a in enumerate(AXES):
            s = int(rp.status[i])
            if s == st.BAD_INPUT:
                branches.append("bad input, plan ageing" if age[a] is not None else "bad input")
            elif s == st.MAX_ITER and d.config.qp_solver == "active_set":
                branches.append("capped: the next solve continues from its working set")
            elif s != st.SOLVED:
                branches.append("fallback, plan ageing" if age[a] is not None else "fallback, no plan: zero warm start")
            elif age[a] is not None and age[a] >= 1:
                branches.append("solved from a plan shifted >= 2 stages")
        rows.append((rp, c_double.step(xi, ri), c_float.step(xi, ri), branches))
        x = plant.step(x, rp.u)
    return rows


BRANCHES = {"bad input, plan ageing", "fallback, plan ageing", "solved from a plan shifted >= 2 stages"}
BRANCHES_CAPPED = BRANCHES | {"fallback, no plan: zero warm start"}
# the active set's capped solves hand their working set on instead of ageing the plan
BRANCHES_AS_CAPPED = BRANCHES - {"fallback, plan ageing"} | {"capped: the next solve continues from its working set"}


@pytest.fixture(scope="module")
def hostile():
    """Hostile locksteps: t1_all with a -0.2 rotor bias (beyond the d_max = 0.15 the z target
    compensates) on the default design with OSQP, and t1_all on that design capped at 5 iterations
    per axis (most transient solves fail); the same two with the active-set solver, the default's
    (capped: its cap at 5, so transients stop at the cap with a plan that is not primal feasible),
    in the world frame: there the twin takes the C's steps bit for bit, while in the heading frame
    the twin's tilt-box shrink (numpy's sine) and the C's differ in the last bits, which on these
    infeasible QPs can end a degenerate solve apart (PRIMAL_INFEASIBLE in one, SOLVER_ERROR in the
    other; both fall back)."""
    osqp = design(solver_config("osqp"))
    capped = design(solver_config("osqp", uniform_caps(5)))
    world = {"design": {"xy_frame": "world"}}
    as_world = design(load_config(overrides=world))
    as_capped = design(load_config(overrides={**world, "active_set": {"max_iter": {a: 5 for a in AXES}}}))
    sc = load_scenario(SCENARIOS / "t1_all.toml")
    biased = dataclasses.replace(sc, rotor_bias=-0.2)
    out = {}
    for name, d, scenario in (("osqp", osqp, biased), ("capped", capped, sc),
                              ("active_set", as_world, biased), ("active_set capped", as_capped, sc)):
        out[name] = hostile_lockstep(d, CController(generated_dir(d.config, "double")),
                                     CController(generated_dir(d.config, "float")), scenario, 50)
    return out


@pytest.mark.parametrize("name, branches", [("osqp", BRANCHES), ("capped", BRANCHES_CAPPED),
                                            ("active_set", BRANCHES), ("active_set capped", BRANCHES_AS_CAPPED)])
def test_double_build_equals_python_on_every_branch(hostile, name, branches):
    """Bad input, infeasible QPs, unconverged solves, plans aged by several steps, a bias beyond
    d_max: the double build gives the Python twin's axis inputs and rotor commands to 1e-6,
    identical statuses and iterations at every step, the same disturbance estimate to 1e-9; and
    the run reaches every branch listed."""
    reached = set()
    for rp, rd, _, b in hostile[name]:
        assert list(rp.status) == list(rd.status) and list(rp.iterations) == list(rd.iterations)
        assert np.abs(rp.v - rd.v).max() <= 1e-6 and np.abs(rp.u - rd.u).max() <= 1e-6
        assert abs(rp.d_hat - rd.d_hat) <= 1e-9
        reached |= set(b)
    assert branches <= reached, branches - reached


@pytest.mark.parametrize("name", ["osqp", "capped", "active_set", "active_set capped"])
def test_float_build_follows_python_on_every_branch(hostile, name):
    """The float build on the same hostile inputs: the same status on every axis and step, and
    rotor commands within 1e-3 of the Python twin's. One exception, the float active set on a QP
    with no feasible point (the reference 60 m away): its factorization may lose the working set
    before the dual proves unboundedness (SOLVER_ERROR where the twin says PRIMAL_INFEASIBLE,
    measured on one step); either way the axis falls back, to the same command."""
    same = {st.PRIMAL_INFEASIBLE: st.SOLVER_ERROR} if name.startswith("active_set") else {}
    for rp, _, rf, _ in hostile[name]:
        assert [same.get(s, s) for s in rp.status] == [same.get(s, s) for s in rf.status]
        assert np.abs(rp.u - rf.u).max() <= 1e-3
