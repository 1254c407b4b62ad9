"""NMPC problem (codegen/nmpc.py) and its C generation (codegen/emit_nmpc.py), without the closed loop.

Short horizons (N = 5..10) throughout: these properties do not depend on N.
"""
import subprocess

import numpy as np
import pytest
from quadmpc.codegen import emit_nmpc
from quadmpc.codegen.config import load_config
from quadmpc.codegen.emit_nmpc import generate_nmpc, real_cflags
from quadmpc.codegen.nmpc_problem import (
    dense_a,
    layout,
    nlp_parameter,
    nmpc_problem,
    plan_inputs,
    rk4,
    rk4_jacobian,
    shift,
)
from quadmpc.firmware_sim.reference.ipopt import IpoptController

DOUBLE_LIBM = {"sin", "cos", "tan", "sincos", "sqrt", "fabs", "floor", "ceil", "fmax", "fmin", "exp",
               "log", "pow", "copysign", "fmod", "atan2"}
NO_RUNTIME_SERVICES = {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "puts", "putchar",
                       "snprintf", "sprintf", "vsnprintf"}


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_rk4_jacobian_matches_central_differences(cfg):
    """A rebuilt from its varying nonzeros and its constant ones (never computed) is the Jacobian."""
    F, (J, structure) = rk4(cfg.plant, 0.2), rk4_jacobian(cfg.plant, 0.2)
    rng = np.random.default_rng(1)
    x, u = 0.3 * rng.normal(size=12), rng.uniform(0.2, 1.2, 4)
    xn, a, B = (np.array(v) for v in J(x, u))
    A = dense_a(structure, a)
    assert len(structure) < 144 and any(e.var is None for e in structure)
    assert np.allclose(xn.ravel(), np.array(F(x, u)).ravel(), atol=1e-14)
    eps = 1e-6
    for i in range(12):
        e = np.zeros(12)
        e[i] = eps
        col = (np.array(F(x + e, u)) - np.array(F(x - e, u))).ravel() / (2 * eps)
        assert np.allclose(A[:, i], col, atol=1e-7)
    for i in range(4):
        e = np.zeros(4)
        e[i] = eps
        col = (np.array(F(x, u + e)) - np.array(F(x, u - e))).ravel() / (2 * eps)
        assert np.allclose(B[:, i], col, atol=1e-7)


def test_nlp_parameter_clamps_position_error_and_wraps_yaw(cfg):
    prob = nmpc_problem(cfg, 5)
    x = np.zeros(12)
    x[5] = 10.0                       # yaw, rad
    x[9:12] = [1.0, 2.0, 3.0]
    p = nlp_parameter(prob, x, np.array([100.0, 2.5, -50.0, np.pi / 2]))
    D = prob.max_position_error
    assert np.allclose(p[12:15], [1.0 + D, 2.5, 3.0 - D])
    assert abs(p[15] - 10.0) <= np.pi and np.isclose(np.cos(p[15]), 0.0, atol=1e-12)
    assert np.isclose(np.sin(p[15]), 1.0)


def test_shift_moves_every_stage_one_forward_and_ends_at_hover(cfg):
    prob = nmpc_problem(cfg, 6)
    iu, ix, _ = layout(prob)
    w = np.arange(prob.nw, dtype=float)
    lam_w, lam_g = -w, np.arange(prob.ng, dtype=float)
    ws, lws, lgs = shift(prob, w, lam_w, lam_g)
    assert np.array_equal(ws[iu[:-1]], w[iu[1:]]) and np.all(ws[iu[-1]] == prob.us)
    assert np.array_equal(lws[iu[:-1]], lam_w[iu[1:]]) and np.all(lws[iu[-1]] == 0.0)
    assert np.array_equal(ws[ix[:-1]], w[ix[1:]]) and np.array_equal(ws[ix[-1]], w[ix[-1]])
    dyn, dyns = lam_g.reshape(-1, 12), lgs.reshape(-1, 12)
    assert np.array_equal(dyns[:-1], dyn[1:]) and np.array_equal(dyns[-1], dyn[-1])


def test_ipopt_solution_meets_its_tolerance_and_the_rotor_limits(cfg):
    prob = nmpc_problem(cfg, 10)
    ctl = IpoptController(prob)
    r = ctl.step(np.zeros(12), np.array([-2.0, 0.0, 0.0, 0.0]))
    assert np.all(r.status == 0) and ctl.last_kkt <= 1e-6
    U = plan_inputs(prob, ctl.w)
    assert U.min() >= -1e-7 and U.max() <= 1.5 + 1e-7
    assert np.allclose(U[-1], prob.us, atol=1e-7)     # no terminal cost: the last input only moves x_N
    assert np.all(r.u >= 0.0) and np.all(r.u <= 1.5)


@pytest.mark.parametrize("solver", ["rti", "sqp"])
def test_generation_is_deterministic_and_atomic(cfg, tmp_path, monkeypatch, solver):
    """Twice the same bytes, no paths; a generation that fails after it has written the CasADi
    code and the rendered sources (the manifest step raises) leaves the previous folder exactly as
    it was and no temporary folder behind."""
    a = generate_nmpc(cfg, tmp_path / "a", solver=solver, real="float", N=5)
    b = generate_nmpc(cfg, tmp_path / "b", solver=solver, real="float", N=5)
    assert a == b
    for name in a["files"]:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    text = (tmp_path / "a" / "quad_nmpc.c").read_text() + (tmp_path / "a" / "manifest.json").read_text()
    assert str(tmp_path) not in text
    before = {p.name: p.read_bytes() for p in (tmp_path / "a").iterdir()}
    written = []

    def broken(prob, solver, real, config_hash, out):
        written.extend(sorted(p.name for p in out.iterdir()))
        raise RuntimeError("disk full")

    monkeypatch.setattr(emit_nmpc, "_manifest", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        generate_nmpc(cfg, tmp_path / "a", solver=solver, real="double", N=6)
    assert "quad_nmpc.c" in written and "Makefile" in written
    assert {p.name: p.read_bytes() for p in (tmp_path / "a").iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]      # no temporary left behind


@pytest.mark.parametrize("solver", ["rti", "sqp"])
@pytest.mark.parametrize("real", ["float", "double"])
def test_generated_c_allocates_nothing_and_float_calls_no_double_libm(cfg, tmp_path, solver, real):
    """Compile the generated sources as the Makefile does and read the undefined symbols."""
    out = tmp_path / "gen"
    m = generate_nmpc(cfg, out, solver=solver, real=real, N=5)
    undefined = set()
    for src in (n for n in m["files"] if n.endswith(".c")):
        obj = tmp_path / (src + ".o")
        subprocess.run(["gcc", "-std=c99", "-O2", "-Wall", "-Werror=implicit-function-declaration",
                        *real_cflags(real), "-I", str(out), "-c", str(out / src), "-o", str(obj)],
                       check=True, capture_output=True)
        nm = subprocess.run(["nm", "-u", str(obj)], check=True, capture_output=True, text=True).stdout
        undefined |= {line.split()[-1] for line in nm.splitlines() if line.strip()}
    assert not undefined & NO_RUNTIME_SERVICES, undefined
    if real == "float":
        assert not undefined & DOUBLE_LIBM, undefined
