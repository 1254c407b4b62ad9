"""The glue of `quadmpc bench --parts peers` (fast; no peer venv, no download; the peers
themselves run in test_peer_runs.py).

What the peers' answers are compared against must be right without the peers: the exchange
format round-trips, the reduced (TinyMPC) problem's exact optimum is our MPC's when the terminal
set is not binding, DAQP's three ways of solving our axis QPs agree, the acados model and cost are
ours, the axis inputs compared are the ones the rotors were given, venv reuse follows the marker,
and a peer that does not run fails the bench.
"""
import json
import math

import casadi as ca
import numpy as np
import pytest
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.model import dynamics_casadi
from quadmpc.codegen.mpc_qp import round_sig
from quadmpc.codegen.nmpc_problem import POSITION, YAW, nlp_parameter, nmpc_problem
from quadmpc.firmware_sim.bench.peers import daqp, run, tinympc, venvs
from quadmpc.firmware_sim.bench.peers.checks import check
from quadmpc.firmware_sim.bench.peers.scripts import acados_peer, peer_io, tinympc_peer
from quadmpc.firmware_sim.reference.linear import merge_and_clip

pytestmark = pytest.mark.peers


@pytest.fixture(scope="module")
def d():
    return design(load_config())


def test_exchange_format_round_trip(tmp_path):
    payload = {"a": np.arange(6.0).reshape(2, 3), "b": [np.inf, -np.inf, 1.5], "n": np.int64(7),
               "flag": np.bool_(True), "nested": {"x": np.array([0.1, 1e-300, -2.0 / 3.0]), "s": "text"}}
    path = peer_io.write(tmp_path / "p.json", "test-doc", payload)
    back = peer_io.read(path, "test-doc")
    assert np.array_equal(np.array(back["a"]), payload["a"])
    assert back["b"] == [math.inf, -math.inf, 1.5]
    assert back["n"] == 7 and back["flag"] is True and back["nested"]["s"] == "text"
    assert np.array_equal(np.array(back["nested"]["x"]), payload["nested"]["x"])      # bit-exact
    assert math.isnan(peer_io.read(peer_io.write(tmp_path / "q.json", "k", {"v": np.nan}), "k")["v"])
    with pytest.raises(ValueError, match="expected"):
        peer_io.read(path, "another-doc")


def test_tinympc_knot_bounds():
    lo, hi = np.array([-np.inf, -0.035]), np.array([np.inf, 0.035])
    x_min, x_max = tinympc_peer.knot_bounds(lo, hi, 2, 20)
    assert x_min.shape == x_max.shape == (2, 21)
    assert np.all(x_min[:, 0] == -tinympc_peer.BIG) and np.all(x_max[:, 0] == tinympc_peer.BIG)
    assert np.all(x_min[1, 1:] == -0.035) and np.all(x_max[1, 1:] == 0.035)
    assert np.all(x_min[0, 1:] == -tinympc_peer.BIG) and np.all(x_max[0, 1:] == tinympc_peer.BIG)


def test_reduced_problem_is_our_mpc_when_the_terminal_set_is_slack(d):
    """With our DARE terminal cost and no terminal set, reduced_first_input must give our MPC's
    exact first input wherever Xf does not bind (near the target here)."""
    ax = d.axes["x"]
    A, B = round_sig(ax.sub.A, d.config.round_digits), round_sig(ax.sub.B, d.config.round_digits)
    qp = ax.qp
    for x0 in ([0.0, 0.0, 0.0, 0.3], [0.0, 0.0, 0.0, -0.2], [0.05, 0.01, 0.1, 0.1], [0.0, 0.02, 0.0, 0.0]):
        x0 = np.array(x0)
        theta = qp.theta(x0, np.zeros(4), 0.0)
        dq = daqp.daqp_axis(qp, [theta])
        assert dq["flag_exact"][0] == 1
        u, flag = tinympc.reduced_first_input(A, B, ax.Q, np.array([[ax.R]]), ax.P, ax.N, x0, ax.input_lo,
                                         ax.input_hi, ax.state_min, ax.state_max)
        assert flag == 1
        assert u == pytest.approx(dq["v_exact"][0], abs=1e-7)


def test_daqp_three_ways_agree(d):
    """One-shot DAQP, the warm daqp.Model and the exact reference give one first input."""
    rng = np.random.default_rng(3)
    for a, scale in (("x", [0.1, 0.02, 0.5, 2.0]), ("z", [0.5, 2.0])):
        qp = d.axes[a].qp
        thetas = [qp.theta(rng.normal(0, scale), np.zeros(qp.n), 0.0) for _ in range(8)]
        dq = daqp.daqp_axis(qp, thetas)
        ok = dq["flag_exact"] == 1
        assert ok.sum() >= 4
        assert np.all(dq["flag_once"][ok] == 1) and np.all(dq["flag_model"][ok] == 1)
        assert np.abs(dq["v_once"][ok] - dq["v_exact"][ok]).max() < 1e-6
        assert np.abs(dq["v_model"][ok] - dq["v_exact"][ok]).max() < 1e-6


def test_tinympc_effective_problem(d):
    """Handed Q - rho I, R - rho I, TinyMPC's Riccati works with Q + rho I, R + rho I; the
    iteration (TinyMPC's, from P = rho I), run to a tight tolerance on (Q, R), is the DARE."""
    ax = d.axes["z"]
    A, B, R = ax.sub.A, ax.sub.B, np.array([[ax.R]])
    tp = tinympc.tinympc_problem(A, B, ax.Q, R, 1.0)
    assert np.allclose(tp["Q_setup"], ax.Q - np.eye(2)) and np.allclose(tp["R_setup"], R - 1.0)
    K1, P1 = tinympc.tiny_riccati(A, B, ax.Q + np.eye(2), R + 1.0, 1.0)
    assert np.allclose(tp["P_terminal"], P1 - np.eye(2))
    K, P = tinympc.tiny_riccati(A, B, ax.Q, R, 1e-3, tol=1e-13, iters=100000)
    assert np.allclose(P, ax.P, rtol=1e-8) and np.allclose(-K, ax.K, rtol=1e-8)


def test_merge_gap_sees_inputs_the_rotors_were_not_given(default_design):
    d = default_design
    p = d.config.plant
    # the second step saturates: x at its box, yaw larger than the rotors can give (it gives way)
    v = np.array([[0.05, -0.1, 0.2, 0.03], [0.3, 0.3, 0.3, 5.0]])
    u = np.array([merge_and_clip(d.patterns, d.us, vk, p.u_min, p.u_max) for vk in v])
    assert daqp.merge_gap(d, {"v": v, "u": u}) == 0.0
    stale = v.copy()
    stale[1, 0] = -0.01          # an input of an earlier step reported where the fallback acted
    assert daqp.merge_gap(d, {"v": stale, "u": u}) > 1e-3


def test_a_peer_that_does_not_run_fails_the_bench():
    ok, disagrees = check("ours agree", "ours", True), check("a peer disagrees", "peer", False)
    ran = {"status": "ran"}
    result = {"parts": ["linear", "tinympc", "acados"], "checks": [ok, disagrees],
              "peers": {"tinympc": ran, "acados": ran}}
    assert run.failures(result) == []                       # a [peer] check is reported, not a failure
    result["peers"] = {"tinympc": {"status": "failed", "error": "`python tinympc_peer.py` exited 1:\ntrace"}}
    assert run.failures(result) == ["peer tinympc failed: `python tinympc_peer.py` exited 1:", "peer acados not run"]
    result = {"parts": ["linear"], "checks": [ok, check("our accuracy", "ours", False)], "peers": {}}
    assert run.failures(result) == ["[ours] our accuracy"]


def test_acados_model_and_cost_are_ours():
    cfg = load_config()
    p = cfg.plant
    plant = {"mass": p.mass, "gravity": p.gravity, "inertia": list(p.inertia), "k_F": p.k_F, "k_M": p.k_M,
             "arm": p.arm}
    x, u, f = acados_peer.quad_dynamics(ca, plant)
    theirs = ca.Function("f", [x, u], [f])
    ours = dynamics_casadi(p)
    rng = np.random.default_rng(0)
    for _ in range(5):
        xv, uv = rng.normal(0, 0.5, 12), rng.uniform(0, 1.5, 4)
        assert np.allclose(np.array(theirs(xv, uv)).ravel(), np.array(ours(xv, uv)).ravel(), rtol=1e-13, atol=1e-13)
    prob = nmpc_problem(cfg, 20)
    W = acados_peer.cost_weight(prob.Q, prob.R, prob.h)
    pv = nlp_parameter(prob, rng.normal(0, 1, 12), np.array([1.0, -2.0, 0.5, 0.3]))
    yref = acados_peer.stage_reference(pv, prob.us)
    xref = np.zeros(12)
    xref[YAW], xref[POSITION] = pv[15], pv[12:15]
    assert np.array_equal(yref[:12], xref) and np.all(yref[12:] == prob.us)
    xv, uv = rng.normal(0, 1, 12), rng.uniform(0, 1.5, 4)
    e = np.concatenate((xv, uv)) - yref
    ours_stage = (xv - xref) @ np.diag(prob.Q) @ (xv - xref) + (uv - prob.us) @ np.diag(prob.R) @ (uv - prob.us)
    assert prob.h * 0.5 * e @ W @ e == pytest.approx(ours_stage, rel=1e-12)


def test_venv_reuse_follows_the_marker(tmp_path):
    folder = tmp_path / "tinympc-venv"
    (folder / "bin").mkdir(parents=True)
    (folder / "bin" / "python").write_text("")
    want = venvs.venv_want("tinympc")
    assert not venvs.venv_is_current(folder, want)                      # no marker
    (folder / "quadmpc-peer.json").write_text(json.dumps(want))
    assert venvs.venv_is_current(folder, want)
    other = dict(want, steps=[["tinympc==0.0.7"]])
    assert not venvs.venv_is_current(folder, other)                     # other pins: rebuilt
    for name, spec in venvs.VENVS.items():                              # every pin is exact
        for step in spec["steps"]:
            for req in step:
                assert req.startswith("--") or "==" in req, (name, req)


def test_parts_are_checked():
    with pytest.raises(SystemExit):
        run.main(["--parts", "linear,nonsense"])
