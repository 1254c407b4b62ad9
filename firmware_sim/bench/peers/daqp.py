"""Peers on the linear MPC: DAQP (exact dual active set) and osqp-python against our Python
reference and generated C on the recorded P1 axis QPs; the accuracy of each against the exact
optimum."""
from __future__ import annotations

import time

import numpy as np
from quadmpc.codegen.config import AXES
from quadmpc.firmware_sim.bench.peers.checks import ACCURACY, check, err_stats
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.loop.metrics import stats
from quadmpc.firmware_sim.reference.linear import ReferenceController, merge_and_clip

DAQP_INF = 1e30                              # DAQP's infinity
EXACT_TOL = 1e-10                            # DAQP primal tolerance of the exact reference
# merge_gap allowed: double rounding, and float's (tests/test_scenarios.py measured 7.8e-8)
MERGE_TOL = {"python": 1e-12, "c_double": 1e-12, "c_float": 1e-6}


class TimedOsqp:
    """An osqp.OSQP solver that forwards every call and logs each solve(): the call's wall time
    (us) and OSQP's own run_time and solve_time (us)."""

    def __init__(self, solver, log: list):
        self._solver = solver
        self._log = log

    def __getattr__(self, name):
        return getattr(self._solver, name)

    def solve(self, *args, **kwargs):
        t0 = time.perf_counter_ns()
        res = self._solver.solve(*args, **kwargs)
        wall = (time.perf_counter_ns() - t0) / 1e3
        self._log.append((wall, res.info.run_time * 1e6, res.info.solve_time * 1e6))
        return res


class TimedReference(ReferenceController):
    """The Python reference controller with its OSQP solves timed (osqp_log[axis])."""

    def reset(self, in_flight: bool = False) -> None:
        super().reset(in_flight)
        self.osqp_log = {a: [] for a in AXES}
        self.solvers = {a: TimedOsqp(s, self.osqp_log[a]) for a, s in self.solvers.items()}


def replay_axes(ctl, seq: dict) -> dict:
    """Step ctl over the recorded states: per-axis times (us), statuses, the axis inputs v it
    reports (before the merge) and its rotor commands u; for the Python controller also the QP
    parameters theta of every axis."""
    ctl.reset()
    ctl.set_estimator(seq["estimator"])
    out = {"axis_us": [], "status": [], "v": [], "u": [], "theta": []}
    for x, ref in zip(seq["x"], seq["ref"]):
        r = ctl.step(x, ref)
        out["axis_us"].append(list(ctl.axis_us))
        out["status"].append(np.asarray(r.status))
        out["v"].append(r.v)
        out["u"].append(r.u)
        if isinstance(ctl, ReferenceController):
            out["theta"].append({a: ctl.last_theta[a].copy() for a in AXES})
    for k in ("axis_us", "status", "v", "u"):
        out[k] = np.array(out[k])
    return out


def merge_gap(d, run: dict) -> float:
    """Largest distance of a run's rotor commands from the merge of the axis inputs it reports:
    0 up to rounding when those v are what the rotors were given."""
    p = d.config.plant
    merged = np.array([merge_and_clip(d.patterns, d.us, v, p.u_min, p.u_max) for v in run["v"]])
    return float(np.abs(merged - run["u"]).max())


def daqp_bounds(qp, theta) -> tuple[np.ndarray, np.ndarray]:
    """(bupper, blower) of the axis QP at theta, infinities as DAQP's 1e30."""
    n = qp.n
    _, l, u = qp.vectors(theta[:n], theta[n:2 * n], theta[-1])
    return np.minimum(u, DAQP_INF), np.maximum(l, -DAQP_INF)


def daqp_axis(qp, thetas) -> dict:
    """Every QP of one axis with DAQP three ways: one-shot daqp.solve (timed), a daqp.Model set
    up once and updated per step (timed), and one-shot at primal_tol 1e-10 (the exact reference,
    untimed). First inputs v0, flags, Python call times and DAQP's own times (us), iterations."""
    import daqp
    f = np.zeros(qp.nz)
    sense = np.zeros(qp.nc, dtype=np.int32)
    H, A = np.ascontiguousarray(qp.P, dtype=float), np.ascontiguousarray(qp.A, dtype=float)
    model = daqp.Model()
    bu0, bl0 = daqp_bounds(qp, qp.theta(np.zeros(qp.n), np.zeros(qp.n), 0.0))
    model.setup(H, f, A, bu0, bl0, sense)
    out = {k: [] for k in ("v_exact", "flag_exact", "v_once", "flag_once", "call_us_once", "own_us_once",
                           "iter_once", "v_model", "flag_model", "call_us_model", "own_us_model", "iter_model")}
    for theta in thetas:
        bu, bl = daqp_bounds(qp, theta)
        t0 = time.perf_counter_ns()
        z, _, flag, info = daqp.solve(H, f, A, bu, bl, sense)
        t1 = time.perf_counter_ns()
        out["v_once"].append(qp.first_input(theta, z))
        out["flag_once"].append(int(flag))
        out["call_us_once"].append((t1 - t0) / 1e3)
        out["own_us_once"].append(info["solve_time"] * 1e6)
        out["iter_once"].append(int(info["iterations"]))
        t0 = time.perf_counter_ns()
        model.update(bupper=bu, blower=bl)
        z, _, flag, info = model.solve()
        t1 = time.perf_counter_ns()
        out["v_model"].append(qp.first_input(theta, z))
        out["flag_model"].append(int(flag))
        out["call_us_model"].append((t1 - t0) / 1e3)
        out["own_us_model"].append(info["solve_time"] * 1e6)
        out["iter_model"].append(int(info["iterations"]))
        z, _, flag, _ = daqp.solve(H, f, A, bu, bl, sense, primal_tol=EXACT_TOL)
        out["v_exact"].append(qp.first_input(theta, z))
        out["flag_exact"].append(int(flag))
    return {k: np.array(v) for k, v in out.items()}


def linear_part(cfg, d, seq: dict) -> tuple[dict, dict]:
    """Part 1; returns (result, context for part 2: the Python replay and DAQP's exact inputs)."""
    ref_ctl = TimedReference(d)
    runs = {"python": replay_axes(ref_ctl, seq)}
    ctl_log = ref_ctl.osqp_log            # replay_axes' reset() started a fresh log
    for real in ("double", "float"):
        runs[f"c_{real}"] = replay_axes(CController(generated_dir(cfg, real), profiling=True), seq)
    py = runs["python"]
    result = {"scenario": "p1_path", "steps": len(seq["x"]), "axes": {}, "checks": [],
              "merge_gap": {name: merge_gap(d, r) for name, r in runs.items()}}
    daqp_runs = {}
    print(f"\n=== 1. linear axis QPs of P1 ({len(seq['x'])} steps x 4 axes): DAQP vs osqp-python vs our C ===")
    print("times in us; C and Python: the whole axis step (target, bounds, solve, first input); "
          "DAQP/OSQP: the solver call alone")
    head = (f"{'axis':<5}{'solver':<34}{'median':>9}{'p99':>9}{'max':>9}{'/C float':>10}"
            f"{'iter med/max':>14}")
    print(head)
    for i, a in enumerate(AXES):
        qp = d.axes[a].qp
        solved = py["status"][:, i] == 0
        thetas = [t[a] for t, s in zip(py["theta"], solved) if s]
        dq = daqp_axis(qp, thetas)
        daqp_runs[a] = dq
        log = np.array(ctl_log[a])
        rows = {
            "c_float (axis step, C clock)": (runs["c_float"]["axis_us"][:, i], None),
            "c_double (axis step, C clock)": (runs["c_double"]["axis_us"][:, i], None),
            "osqp-python (controller axis step)": (py["axis_us"][:, i], None),
            "osqp-python (solve() call)": (log[:, 0], None),
            "osqp (own run_time)": (log[:, 1], None),
            "daqp.solve (call, one-shot)": (dq["call_us_once"], dq["iter_once"]),
            "daqp (own solve_time, one-shot)": (dq["own_us_once"], dq["iter_once"]),
            "daqp.Model (update + solve call)": (dq["call_us_model"], dq["iter_model"]),
            "daqp (own solve_time, Model)": (dq["own_us_model"], dq["iter_model"]),
        }
        base = float(np.median(runs["c_float"]["axis_us"][:, i]))
        entry = {"times_us": {}, "agreement_vs_exact": {}}
        for label, (t, it) in rows.items():
            s = stats(t)
            s["vs_c_float_median"] = s["median"] / base
            if it is not None:
                s["iterations"] = stats(it)
            entry["times_us"][label] = s
            its = f"{s['iterations']['median']:.0f}/{s['iterations']['max']:.0f}" if it is not None else ""
            print(f"{a:<5}{label:<34}{s['median']:>9.1f}{s['p99']:>9.1f}{s['max']:>9.1f}"
                  f"{s['vs_c_float_median']:>9.1f}x{its:>14}")
        ok = dq["flag_exact"] == 1
        v_exact = dq["v_exact"][ok]
        for name in ("python", "c_double", "c_float"):
            r = runs[name]
            good = (r["status"][:, i] == 0)
            if not np.array_equal(good, solved):
                raise RuntimeError(f"axis {a}: {name} solved other steps than the Python controller")
            v = r["v"][:, i][solved][ok]
            entry["agreement_vs_exact"][name] = err_stats(np.abs(v - v_exact))
        for name in ("once", "model"):
            entry["agreement_vs_exact"][f"daqp_{name}"] = err_stats(np.abs(dq[f"v_{name}"][ok] - v_exact))
        entry["solved_fraction"] = {n: float((runs[n]["status"][:, i] == 0).mean()) for n in runs}
        entry["exact_reference_failures"] = int((~ok).sum())
        result["axes"][a] = entry
    print(f"\nagreement of the applied first input with the exact optimum (DAQP, primal_tol {EXACT_TOL:g}), "
          f"input units; target p95 <= {ACCURACY['p95']:g}, max <= {ACCURACY['max']:g}")
    print(f"{'axis':<5}{'solver':<12}{'p50':>10}{'p95':>10}{'max':>10}{'n':>6}")
    for a in AXES:
        for name, e in result["axes"][a]["agreement_vs_exact"].items():
            print(f"{a:<5}{name:<12}{e['p50']:>10.1e}{e['p95']:>10.1e}{e['max']:>10.1e}{e['n']:>6}")
    for name in ("python", "c_double", "c_float"):
        e = [result["axes"][a]["agreement_vs_exact"][name] for a in AXES]
        p95, mx = max(x["p95"] for x in e), max(x["max"] for x in e)
        result["checks"].append(check(f"linear {name} vs exact: worst axis p95 {p95:.1e} <= {ACCURACY['p95']:g}, "
                                      f"max {mx:.1e} <= {ACCURACY['max']:g}", "ours",
                                      p95 <= ACCURACY["p95"] and mx <= ACCURACY["max"]))
        frac = min(result["axes"][a]["solved_fraction"][name] for a in AXES)
        result["checks"].append(check(f"linear {name}: solved fraction {frac:.3f} >= 0.95 on every axis", "ours",
                                      frac >= 0.95))
    gaps = result["merge_gap"]
    result["checks"].append(check(
        "linear: the axis inputs compared are the ones the rotors were given (rotor commands vs the merge of "
        "the reported v: " + ", ".join(f"{n} {g:.1e} <= {MERGE_TOL[n]:g}" for n, g in gaps.items()) + ")",
        "ours", all(g <= MERGE_TOL[n] for n, g in gaps.items())))
    worst = max(result["axes"][a]["agreement_vs_exact"][f"daqp_{n}"]["max"] for a in AXES for n in ("once", "model"))
    result["checks"].append(check(f"DAQP default settings vs DAQP exact: max {worst:.1e} <= 1e-6", "peer",
                                  worst <= 1e-6))
    return result, {"python": py, "daqp": daqp_runs}
