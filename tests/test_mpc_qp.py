"""The condensed, prestabilized QP (codegen/mpc_qp.py) is exactly the MPC of SPEC §3.

DESIGN.md asks for a second, independent formulation that exists only in the tests:
tests/sparse_mpc.py writes it from scratch (a sparse, non-condensed QP in absolute variables, soft
state box or hard) and solves both exactly with DAQP; this file checks them against each other on
the default design and its hard variant.
"""
import daqp
import numpy as np
import pytest
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from sparse_mpc import BIG, DAQP_INFEASIBLE, DAQP_OPTIMAL, EXACT, Sparse, assert_agree, draw, solve_condensed

AXES = ("x", "y", "z", "yaw")
SAMPLES = 100              # feasible states per axis (at least 30 asked; cheap)


@pytest.fixture(scope="module", params=("soft", "hard"))
def d(request):
    """The default design (soft state constraints) and the hard formulation it can select."""
    return design(load_config(overrides={"soft_constraints": {"enabled": request.param == "soft"}}))


def test_reference_solver_sanity():
    """DAQP as used here: an equality-constrained QP gives its analytic optimum to 1e-12, and a
    contradictory pair of rows is reported DAQP_INFEASIBLE (the flag the tests below rely on)."""
    H, f = np.diag([2.0, 4.0]), np.array([-2.0, 0.0])
    A = np.array([[1.0, 1.0], [1.0, 0.0]])
    x, _, flag, _ = daqp.solve(H, f, A, np.array([1.0, BIG]), np.array([1.0, -BIG]),
                               np.array([5, 0], dtype=np.intc), **EXACT)
    # min (x1 - 1)^2 + 2 x2^2 s.t. x1 + x2 = 1  ->  x = (1, 0)
    assert flag == DAQP_OPTIMAL
    assert np.allclose(x, [1.0, 0.0], atol=1e-12)
    _, _, flag, _ = daqp.solve(H, f, A, np.array([1.0, -1.0]), np.array([1.0, -BIG]),
                               np.array([5, 0], dtype=np.intc), **EXACT)
    assert flag == DAQP_OPTIMAL      # x1 <= -1 with x1 + x2 = 1 is still feasible
    _, _, flag, _ = daqp.solve(H, f, A[[1, 1]], np.array([-1.0, BIG]), np.array([-BIG, 0.0]),
                               np.zeros(2, dtype=np.intc), **EXACT)
    assert flag == DAQP_INFEASIBLE   # x1 <= -1 and x1 >= 0


@pytest.mark.parametrize("a", AXES)
def test_condensed_equals_sparse(d, a):
    """Scenario: on axis `a`, SAMPLES feasible measured states around random targets (regulation
    included; random input disturbances d in [-d_max, d_max]), drawn at random distances so that some samples
    are unconstrained and many hit the input, state (x, y) and terminal constraints.

    Properties, each solved exactly by DAQP:
    - feasibility agrees on every draw (feasible and infeasible ones);
    - the applied input MpcQp.first_input(theta, c) equals the sparse u_0, and the whole input
      sequence rebuilt from c (du_i = K dx_i + c_i) equals the sparse u_0..u_{N-1}, to 1e-6
      (the solutions are unique: both Hessians are positive definite in the inputs);
    - the condensed trajectory satisfies every sparse constraint (to 1e-8), the sparse solution
      mapped to c satisfies every condensed row (to 1e-8), and the sparse cost of both
      trajectories agrees to 1e-8 relative, as does the condensed cost dx0'P dx0 + (R + B'PB)|c|^2;
    - with no constraint active the condensed optimum is c = 0 (the MPC is the LQR law), to 1e-9.
    Non-vacuity: at least 10 samples have an active input constraint, at least 5 an active
    terminal constraint, on x and y at least 10 an active state constraint, and at least 5 none.
    """
    ax = d.axes[a]
    sp = Sparse(d, ax)
    rng = np.random.default_rng(list(AXES).index(a) + 11)
    d_max = ax.d_max
    counts = {"input": 0, "state": 0, "terminal": 0, "none": 0}
    feasible = tried = 0
    while feasible < SAMPLES:
        tried += 1
        assert tried < 2000, f"only {feasible} feasible draws in {tried}"
        act = assert_agree(ax, sp, *draw(ax, rng, tried - 1, d_max))
        if act is None:
            continue
        feasible += 1
        for key, on in act.items():
            counts[key] += on
        counts["none"] += not any(act.values())
    assert counts["input"] >= 10 and counts["terminal"] >= 5 and counts["none"] >= 5, counts
    if ax.qp.rows["state"].stop > ax.qp.rows["state"].start:
        assert counts["state"] >= 10, counts


@pytest.mark.parametrize("a", AXES)
def test_far_state_is_infeasible_in_both(d, a):
    """Scenario: the output (px, py, pz or yaw) 50 units from a zero target, at rest. With N = 20
    inputs inside the box nothing can bring the state into Xf, so both formulations must be
    infeasible: DAQP reports DAQP_INFEASIBLE (an exact certificate, no tolerance) on each."""
    ax = d.axes[a]
    xs, us, _ = ax.target(0.0, 0.0)
    x0 = np.zeros(ax.qp.n)
    x0[int(np.argmax(ax.sub.C[0]))] = 50.0
    _, flag_c = solve_condensed(ax, x0, xs, us)
    *_, flag_s = Sparse(d, ax).solve(x0, xs, us, 0.0)
    assert flag_c == DAQP_INFEASIBLE
    assert flag_s == DAQP_INFEASIBLE
