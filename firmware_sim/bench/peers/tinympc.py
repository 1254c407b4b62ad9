"""TinyMPC (in its own venv) on the x and z subsystem MPCs, compared with the exact optimum of the
problem it can express and with ours."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from quadmpc.codegen.config import AXES
from quadmpc.codegen.mpc_qp import prediction_matrices, round_sig
from quadmpc.firmware_sim.bench.peers.checks import ACCURACY, check, err_stats
from quadmpc.firmware_sim.bench.peers.daqp import DAQP_INF, EXACT_TOL
from quadmpc.firmware_sim.bench.peers.scripts import peer_io
from quadmpc.firmware_sim.bench.peers.venvs import run_peer, venv_record
from quadmpc.firmware_sim.loop.metrics import stats
from quadmpc.firmware_sim.paths import cache_dir

TINY_AXES = ("x", "z")
# rho: TinyMPC's own default; tolerances: our OSQP eps_abs; max_iter: TinyMPC's default.
TINY_SETTINGS = {"rho": 1.0, "abs_pri_tol": 1e-4, "abs_dua_tol": 1e-4, "max_iter": 1000, "check_termination": 1}


def tiny_riccati(A, B, Q1, R1, rho: float, tol: float = 1e-5, iters: int = 1000):
    """(Kinf, Pinf) as TinyMPC 0.0.8's tiny_precompute_and_set_cache computes them: from P = rho I,
    the Riccati map of (Q1, R1) until the gain moves by less than tol (max abs entry)."""
    n = A.shape[0]
    K = np.zeros((B.shape[1], n))
    P = rho * np.eye(n)
    for _ in range(iters):
        Kn = np.linalg.solve(R1 + B.T @ P @ B, B.T @ P @ A)
        Pn = Q1 + A.T @ P @ (A - B @ Kn)
        if np.abs(Kn - K).max() < tol:
            return Kn, Pn
        K, P = Kn, Pn
    return K, P


def tinympc_problem(A, B, Q, R, rho: float) -> dict:
    """What to hand TinyMPC's setup, and the problem it then solves.

    TinyMPC 0.0.8 adds rho I to Q and R in tiny_setup and again in tiny_precompute_and_set_cache,
    so its ADMM primal step works with Q + 2 rho I and R + 2 rho I; one rho I is the augmented
    Lagrangian's, so a converged solve minimises the stage costs Q + rho I, R + rho I (measured:
    handed our Q, R its first input matches that problem to 5e-7 and misses ours by 4e-2). Handed
    Q - rho I and R - rho I, its stage costs are ours. Its terminal cost is fixed by its
    time-invariant Riccati gain: Pinf of (Q + rho I, R + rho I), minus the augmented rho I.
    """
    n, m = B.shape
    _, Pinf = tiny_riccati(A, B, Q + rho * np.eye(n), R + rho * np.eye(m), rho)
    return {"Q_setup": Q - rho * np.eye(n), "R_setup": R - rho * np.eye(m), "Q": Q, "R": R,
            "P_terminal": Pinf - rho * np.eye(n)}


def reduced_first_input(A, B, Q, R, PN, N: int, x0, u_lo: float, u_hi: float, x_lo, x_hi) -> tuple[float, int]:
    """Exact first input of min sum_{k<N} x_k'Q x_k + u_k'R u_k + x_N' PN x_N s.t. the dynamics,
    u_lo <= u_k <= u_hi, x_lo <= x_k <= x_hi (k = 1..N, finite entries only), one input; condensed
    and solved by DAQP (inputs as simple bounds). Returns (u_0, DAQP exit flag)."""
    import daqp
    n = A.shape[0]
    Sx, Su = prediction_matrices(A, B, N)
    Qbar = np.kron(np.eye(N), Q)
    Qbar[-n:, -n:] = PN
    H = 2.0 * (Su.T @ Qbar @ Su + np.kron(np.eye(N), R))
    H = 0.5 * (H + H.T)
    x0 = np.asarray(x0, dtype=float)
    f = 2.0 * Su.T @ Qbar @ (Sx @ x0)
    rows = [k * n + j for k in range(N) for j in range(n) if np.isfinite(x_lo[j]) or np.isfinite(x_hi[j])]
    free = Sx[rows] @ x0
    lo = np.array([x_lo[r % n] for r in rows]) - free
    hi = np.array([x_hi[r % n] for r in rows]) - free
    bu = np.concatenate((np.full(N, u_hi), np.minimum(hi, DAQP_INF)))
    bl = np.concatenate((np.full(N, u_lo), np.maximum(lo, -DAQP_INF)))
    Aineq = Su[rows] if rows else np.zeros((0, N))
    z, _, flag, _ = daqp.solve(H, f, np.ascontiguousarray(Aineq), bu, bl, np.zeros(len(bu), dtype=np.int32),
                               primal_tol=EXACT_TOL)
    return float(z[0]), int(flag)


def tinympc_inputs(d, py: dict, axis: str) -> dict:
    """The reduced problem of `axis` at every solved P1 step of the Python replay, in deviation
    coordinates: x0 - xs, the input box shifted by us, the QP's state box shifted by xs."""
    ax = d.axes[axis]
    i = AXES.index(axis)
    n = ax.qp.n
    margin = d.config.osqp.angle_margin
    smin, smax = ax.state_min + margin, ax.state_max - margin
    solved = py["status"][:, i] == 0
    T = np.array([t[axis] for t, s in zip(py["theta"], solved) if s])
    xs, us = T[:, n:2 * n], T[:, -1]
    return {"x0": T[:, :n] - xs, "us": us, "u_lo": ax.input_lo - us, "u_hi": ax.input_hi - us,
            "x_lo": smin[None, :] - xs, "x_hi": smax[None, :] - xs, "solved_steps": np.flatnonzero(solved)}


def reduced_model(d, a: str) -> tuple:
    """(A, B, R, tinympc_problem) of axis a: its model as the generated C rounds it."""
    ax = d.axes[a]
    digits = d.config.round_digits
    A, B = round_sig(ax.sub.A, digits), round_sig(ax.sub.B, digits)
    R = np.array([[ax.R]])
    return A, B, R, tinympc_problem(A, B, ax.Q, R, TINY_SETTINGS["rho"])


def solve_with_tinympc(d, inputs: dict, env: dict, folder: Path) -> tuple[dict, float]:
    """The "tinympc-result" document of tinympc_peer.py run in env's venv on the reduced problems
    of inputs (axis -> tinympc_inputs' dict), the exchange files and run log in folder; and the
    script's wall time (s)."""
    problems = {}
    for a, inp in inputs.items():
        A, B, _, tp = reduced_model(d, a)
        problems[a] = {"A": A, "B": B, "Q_setup": tp["Q_setup"], "R_setup": tp["R_setup"], "N": d.axes[a].N,
                       "x0": inp["x0"], "u_lo": inp["u_lo"], "u_hi": inp["u_hi"], "x_lo": inp["x_lo"],
                       "x_hi": inp["x_hi"]}
    problem_path = folder / "tinympc_problem.json"
    result_path = folder / "tinympc_result.json"
    result_path.unlink(missing_ok=True)
    peer_io.write(problem_path, "tinympc-problem", {"settings": TINY_SETTINGS, "problems": problems})
    wall = run_peer(env["python"], "tinympc_peer.py", [problem_path, result_path], log=folder / "tinympc_run.log")
    return peer_io.read(result_path, "tinympc-result"), wall


def tinympc_part(d, lin_ctx: dict, lin_result: dict, env: dict) -> dict:
    rho = TINY_SETTINGS["rho"]
    inputs = {a: tinympc_inputs(d, lin_ctx["python"], a) for a in TINY_AXES}
    res, wall = solve_with_tinympc(d, inputs, env, cache_dir("peers"))
    out = {"status": "ran", "versions": res["versions"], "settings": TINY_SETTINGS, "peer_wall_s": wall,
           "venv": venv_record(env), "axes": {}, "checks": [],
           "dropped": ["the polytopic terminal set Xf (TinyMPC has box, linear and cone constraints per knot "
                       "point, no terminal polytope)",
                       "the DARE terminal cost: TinyMPC's terminal cost is its rho-augmented infinite-horizon "
                       "Riccati solution minus rho I"]}
    print(f"\n=== 2. TinyMPC {res['versions']['tinympc']} vs ours on the x and z subsystem MPCs "
          f"(P1 states, N = 20, rho {rho:g}, tol {TINY_SETTINGS['abs_pri_tol']:g}) ===")
    print("dropped for TinyMPC: the terminal set Xf; its terminal cost is Pinf(Q+rho I, R+rho I) - rho I, "
          "not our DARE P")
    print(f"{'axis':<5}{'what':<52}{'median':>9}{'p99':>9}{'max':>9}{'/C float':>10}")
    for a in TINY_AXES:
        A, B, R, tp = reduced_model(d, a)
        inp = inputs[a]
        ax = d.axes[a]
        r = res["problems"][a]
        u0 = np.array(r["u0"])
        K = len(u0)
        exact = [reduced_first_input(A, B, ax.Q, R, tp["P_terminal"], ax.N, inp["x0"][k], inp["u_lo"][k],
                                     inp["u_hi"][k], inp["x_lo"][k], inp["x_hi"][k]) for k in range(K)]
        ours_reduced = [reduced_first_input(A, B, ax.Q, R, ax.P, ax.N, inp["x0"][k], inp["u_lo"][k],
                                            inp["u_hi"][k], inp["x_lo"][k], inp["x_hi"][k]) for k in range(K)]
        ok = np.array([f == 1 for _, f in exact]) & np.array([f == 1 for _, f in ours_reduced])
        u_exact = np.array([u for u, _ in exact])
        u_ours_reduced = np.array([u for u, _ in ours_reduced])
        dq = lin_ctx["daqp"][a]
        full_ok = dq["flag_exact"] == 1
        v_full = dq["v_exact"] - inp["us"]                     # our full MPC, deviation input
        solved = np.array(r["solved"], dtype=bool)
        agree = err_stats(np.abs(u0 - u_exact)[ok])
        entry = {
            "states": K, "solved_fraction": float(solved.mean()), "iterations": stats(r["iterations"]),
            "bound_updates": r["bound_updates"],
            "solve_us": stats(r["solve_us"]), "call_us": stats(r["call_us"]),
            "agreement_vs_exact_reduced": agree,
            "agreement_vs_exact_reduced_solved_only": err_stats(np.abs(u0 - u_exact)[ok & solved])
            if (ok & solved).any() else None,
            "difference_vs_our_reduced_dare_terminal": err_stats(np.abs(u0 - u_ours_reduced)[ok]),
            "difference_vs_our_full_mpc": err_stats(np.abs(u0 - v_full)[ok & full_ok]),
            "exact_vs_our_full_mpc": err_stats(np.abs(u_exact - v_full)[ok & full_ok]),
            "our_reduced_vs_our_full_mpc": err_stats(np.abs(u_ours_reduced - v_full)[ok & full_ok]),
            "reference_failures": int((~ok).sum()),
        }
        base = lin_result["axes"][a]["times_us"]["c_float (axis step, C clock)"]["median"]
        lines = [("tinympc C++ solve (pybind call)", entry["solve_us"]),
                 ("tinympc set_x0 + solve() (public API)", entry["call_us"])]
        for label in ("c_float (axis step, C clock)", "osqp-python (solve() call)", "daqp.Model (update + solve call)",
                      "daqp (own solve_time, Model)"):
            lines.append((f"ours/full MPC: {label}", lin_result["axes"][a]["times_us"][label]))
        entry["vs_c_float_median"] = entry["solve_us"]["median"] / base
        for label, s in lines:
            print(f"{a:<5}{label:<52}{s['median']:>9.1f}{s['p99']:>9.1f}{s['max']:>9.1f}{s['median'] / base:>9.1f}x")
        it = entry["iterations"]
        print(f"{a:<5}tinympc: solved {entry['solved_fraction']:.3f} of {K}, iterations median {it['median']:.0f}, "
              f"p99 {it['p99']:.0f}, max {it['max']:.0f}")
        out["axes"][a] = entry
        so = entry["agreement_vs_exact_reduced_solved_only"]
        out["checks"].append(check(
            f"tinympc {a} vs exact optimum of the reduced problem, on the {so['n'] if so else 0} of {K} states it "
            f"reports solved: p95 {so['p95'] if so else float('nan'):.1e} <= {ACCURACY['p95']:g}, max "
            f"{so['max'] if so else float('nan'):.1e} <= {ACCURACY['max']:g}", "peer",
            so is not None and so["p95"] <= ACCURACY["p95"] and so["max"] <= ACCURACY["max"]))
    print("\nfirst input, input units (p50 / p95 / max):")
    for a in TINY_AXES:
        e = out["axes"][a]
        for key, label in (("agreement_vs_exact_reduced", "tinympc vs exact reduced problem (its own)"),
                           ("agreement_vs_exact_reduced_solved_only", "  the same, states it reports solved"),
                           ("difference_vs_our_reduced_dare_terminal", "tinympc vs reduced with our DARE P"),
                           ("difference_vs_our_full_mpc", "tinympc vs our full MPC (with Xf)"),
                           ("exact_vs_our_full_mpc", "exact reduced vs our full MPC"),
                           ("our_reduced_vs_our_full_mpc", "reduced with DARE P vs our full MPC")):
            s = e[key]
            if s is None:
                continue
            print(f"{a:<5}{label:<46}{s['p50']:>10.1e}{s['p95']:>10.1e}{s['max']:>10.1e}")
    return out
