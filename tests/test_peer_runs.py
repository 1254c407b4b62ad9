"""Each peer's entry point run the way `quadmpc bench --parts peers` runs it: in the peer's own venv
(venvs.ensure_venv, the bench's, made on first use), by the bench's own solve_with_* call, on a few
states; its answers checked against our exact references. A peer script that cannot import its
package in that venv (our tinympc.py once shadowed TinyMPC's) fails here, not only in `make bench`.
"""
import numpy as np
import pytest
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.nmpc_problem import nlp_parameter, nmpc_problem
from quadmpc.firmware_sim.bench.peers import acados, tinympc, venvs
from quadmpc.firmware_sim.reference.ipopt import IpoptController

pytestmark = pytest.mark.peers


def pinned(name: str, package: str) -> str:
    """The version of `package` pinned for peer `name`'s venv."""
    pins = [r.split("==") for step in venvs.VENVS[name]["steps"] for r in step if r.startswith(package + "==")]
    return pins[0][1]


def test_tinympc_peer_solves_the_reduced_problems(tmp_path):
    d = design(load_config())
    env = venvs.ensure_venv("tinympc")
    # hover targets and states near them, posed as the Python replay records them (axis QP parameters)
    states = {"x": [[0.0, 0.0, 0.0, 0.3], [0.1, 0.01, -0.2, 0.1], [0.0, -0.02, 0.1, -0.2]],
              "z": [[0.0, 0.3], [0.2, -0.1], [-0.1, 0.05]]}
    replay = {"status": np.zeros((3, 4), dtype=int), "theta": [{} for _ in range(3)]}
    for a, xs0 in states.items():
        ax = d.axes[a]
        xs, us, _ = ax.target(0.0, 0.0)
        for k, x0 in enumerate(xs0):
            replay["theta"][k][a] = ax.qp.theta(np.array(x0), xs, us)
    inputs = {a: tinympc.tinympc_inputs(d, replay, a) for a in states}
    res, _ = tinympc.solve_with_tinympc(d, inputs, env, tmp_path)
    assert res["versions"]["tinympc"] == pinned("tinympc", "tinympc")
    for a, inp in inputs.items():
        A, B, R, tp = tinympc.reduced_model(d, a)
        ax = d.axes[a]
        r = res["problems"][a]
        assert all(r["solved"]), (a, r["iterations"])
        for k, u0 in enumerate(r["u0"]):
            exact, flag = tinympc.reduced_first_input(A, B, ax.Q, R, tp["P_terminal"], ax.N, inp["x0"][k],
                                                      inp["u_lo"][k], inp["u_hi"][k], inp["x_lo"][k], inp["x_hi"][k])
            assert flag == 1
            # TinyMPC stops at residuals of 1e-4 (TINY_SETTINGS); measured 2.8e-5 at most
            assert u0 == pytest.approx(exact, abs=1e-4), (a, k)
            assert r["u"][k][0] == u0


def test_acados_peer_finds_our_optimum(tmp_path):
    cfg = load_config()
    N = 10                                   # a short horizon: acados generates and compiles its solver here
    prob = nmpc_problem(cfg, N)
    env = venvs.ensure_venv("acados")
    ref = np.array([0.0, 0.0, 1.0, 0.0])
    states = []
    for offset in ([0.5, 0.0, 1.0], [0.0, -0.3, 0.8], [0.2, 0.2, 1.3]):
        x = np.zeros(12)
        x[9:12] = offset
        states.append(x)
    segments = [{"name": f"state{k}", "p": [nlp_parameter(prob, x, ref)]} for k, x in enumerate(states)]
    res, _ = acados.solve_with_acados(cfg, {N: segments}, env, tmp_path)
    assert res["versions"]["comma-deps-acados"] == pinned("acados", "comma-deps-acados")
    conv = res["horizons"][str(N)]["converged"]
    assert all(conv["converged"]) and not any(conv["status"])
    ipopt = IpoptController(prob, tol=1e-8)
    for x, u0 in zip(states, conv["u0"]):
        ipopt.reset()
        ours = ipopt.step(x, ref).u
        assert np.abs(np.array(u0) - ours).max() <= acados.OPTIMUM_TOL
    assert len(res["horizons"][str(N)]["rti"]["u0"]) == len(states)
