"""`make bench`, QP part (issue 12): the generated dual active-set solver (templates/qp/) against
DAQP, the generated OSQP and osqp-python, in one process pinned to one core.

1. sampled (results/bench_qp_samples.json): per axis, SAMPLES feasible parameters drawn uniformly
   (bench.qp_samples), each QP solved by the C double and float builds of the active-set solver
   (caps lifted, so the counts are the solver's own) cold, warm from the shifted working set of the
   QP one step earlier (its nominal successor), and warm from the shifted working set of an unrelated
   sample (a reference jump); every optimum against DAQP's (exact, primal_tol 1e-10): the largest
   error of the plan z, of the first input z0 the C computes, the same active set where the
   solution is not degenerate; the largest iteration counts, which set the caps. Then the same on
   the x/y QPs of the flight profile (its l2_weight), under the key "flight", and on its
   degraded-sensing x/y QPs (the angle rows at [degraded] max_abs_angle), "flight_degraded".
2. recorded (results/bench_qp.json): the axis QPs of the closed loops P1, R1 and T1 (recorded with
   the Python reference controller of configs/osqp.toml, bench.linear.record), every solver
   warm-started along each sequence from its own last solution shifted one stage (DAQP through its
   working-set flags): per axis and solver the median / p99 / max time of the solve alone (C: timed
   in C; DAQP: its own solve_time, and its Python call; osqp-python: its update, warm start and solve
   calls), the largest iteration count and the largest error of the plan z against the exact
   optimum, as {axis: {solver: {median_us, p99_us, max_us, iterations_max, max_abs_error}}}.
3. census (results/bench_qp_samples.json, key "census"): why the iteration count is not certified
   over the parameter region. Per axis, CENSUS feasible parameters solved cold by the twin
   (double): the share of solves with a compared dual step, where the leaving constraint is chosen
   among two or more nonzero multipliers. Within a region of θ where the working set is fixed, both
   the iterate lam and lam* are affine in θ, so choosing q over r (lam_q / (lam_q - lam*_q) <
   lam_r / (lam_r - lam*_r)) is the quadric lam_r lam*_q < lam_q lam*_r: the regions of a given
   iteration count are not polyhedra, which a certification by polyhedral partition (the exact
   methods of Cimini and Bemporad, Arnström and Axehill) needs.
"""
from __future__ import annotations

import json
import time
from dataclasses import replace
from pathlib import Path

import daqp
import numpy as np
from quadmpc.codegen.config import AXES, load_config
from quadmpc.codegen.design import Design, design
from quadmpc.codegen.osqp_setup import make_solver
from quadmpc.firmware_sim.bench.linear import record
from quadmpc.firmware_sim.bench.qp_samples import DAQP_INF, EXACT_TOL, FeasibleSampler, Oracle
from quadmpc.firmware_sim.host.linear import generated_dir
from quadmpc.firmware_sim.host.qp import ActiveSetC, OsqpC
from quadmpc.firmware_sim.loop.metrics import stats
from quadmpc.firmware_sim.loop.runner import pin_to_one_core
from quadmpc.firmware_sim.paths import results_dir
from quadmpc.firmware_sim.reference import active_set
from quadmpc.firmware_sim.reference.linear import ReferenceController

SAMPLES = 100_000               # feasible parameters per axis (issue 12)
FLIGHT_AXES = ("x", "y")        # the axes whose QPs configs/flight.toml changes (its slack weight l2)
UNCAPPED = 10_000               # the caps of the sampled builds: above any count the solver reaches
RECORDED = ("p1_path", "r1_x_pos", "r1_x_neg", "r1_y_pos", "r1_y_neg", "r1_z_pos", "r1_z_neg", "r1_yaw_pos",
            "r1_yaw_neg", "t1_x", "t1_y", "t1_z", "t1_yaw", "t1_all")
CENSUS = 2000                   # cold twin solves per axis for the certification census
TIGHT = 1e-8                    # unit-row slack at which a constraint holds with equality (exact optimum)
MARGIN = 1e-6                   # non-degenerate: other slacks and the active multipliers beyond this


def active_set_config(overrides: dict | None = None, base: dict | None = None):
    """A config with [qp] solver = "active_set": on configs/osqp.toml's design (its slack weights,
    l2 3e5: the QPs every solver of this bench sees), or on the effective tree `base` (e.g.
    load_config("flight").effective, the default's l2 1e3), with overrides (tables merged one level
    deep)."""
    over = {"qp": {"solver": "active_set"}}
    for key, value in (overrides or {}).items():
        over[key] = {**over.get(key, {}), **value}
    base = load_config("osqp").effective if base is None else base
    tree = {key: dict(value) if isinstance(value, dict) else value for key, value in base.items()}
    for key, value in over.items():
        for k, v in value.items():
            tree[key][k] = {**tree[key][k], **v} if isinstance(v, dict) else v
    return load_config(overrides=tree)


def uncapped_config(base: dict | None = None):
    return active_set_config({"active_set": {"max_iter": {a: UNCAPPED for a in AXES}}}, base)


def exact_active_set(aq, theta: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(signs (K, nc), non-degenerate (K,)) of exact optima z: +1 / -1 where the upper / lower bound
    holds to TIGHT on the unit rows. Non-degenerate: every other slack above MARGIN, the tight rows
    independent and their multipliers (solved here from G, not by the solver under test) of the right
    sign by more than MARGIN."""
    signs = np.zeros((len(z), aq.nc))
    clear = np.zeros(len(z), dtype=bool)
    w = (z - aq.zc) * aq.r
    y = w @ aq.M.T
    for i in range(len(z)):
        dl, du = aq.bounds(theta[i])
        up, low = du - y[i], y[i] - dl
        signs[i] = np.where(up <= TIGHT, 1.0, 0.0) - np.where(low <= TIGHT, 1.0, 0.0)
        T = np.flatnonzero(signs[i])
        others = np.minimum(up, low)[signs[i] == 0]
        if others.size and others.min() <= MARGIN:
            continue
        if T.size:
            GT = aq.G[np.ix_(T, T)]
            if T.size > aq.nz or np.linalg.eigvalsh(GT).min() <= MARGIN:
                continue
            lam = -np.linalg.solve(GT, np.where(signs[i, T] > 0, du[T], dl[T]))
            if (signs[i, T] * lam).min() <= MARGIN:
                continue
        clear[i] = True
    return signs, clear


def degraded_view(d: Design) -> Design:
    """Design d with each axis' [degraded] QP (x, y of the flight profile) in place of its nominal
    one, for the sampler and the oracle; the C holds it as quad_qp_<axis>_degraded."""
    return replace(d, axes={a: ax if ax.degraded is None else replace(ax, qp=ax.degraded_qp, active_set=ax.degraded)
                            for a, ax in d.axes.items()})


def sampled(count: int = SAMPLES, seed: int = 0, axes=AXES, base: dict | None = None,
            degraded: bool = False) -> dict:
    """Part 1 (see the module docstring), on `axes` of configs/osqp.toml's design or of the effective tree
    `base` (e.g. with another [soft_constraints] l2_weight), caps lifted; degraded: the axes'
    [degraded] QPs (their feasible parameters: within the wider angle bound)."""
    cfg = uncapped_config(base)
    d = degraded_view(design(cfg)) if degraded else design(cfg)
    builds = {real: ActiveSetC(generated_dir(cfg, real)) for real in ("double", "float")}
    out = {}
    for a in axes:
        ax = d.axes[a]
        aq, qp = ax.active_set, ax.qp
        t0 = time.perf_counter()
        sampler = FeasibleSampler(d, a, seed)
        theta, ex, acceptance = sampler.sample(count)
        signs, clear = exact_active_set(aq, theta, ex.z)
        entry = {"samples": count, "acceptance": acceptance, "nondegenerate": int(clear.sum())}
        cold = {}
        for real, c in builds.items():
            r = cold[real] = c.solve(a, theta, degraded=degraded)
            solved = r["status"] == 0
            err = np.abs(r["z"] - ex.z).max(axis=1)
            e0 = np.abs(r["z0"] - ex.z[:, 0])
            entry[real] = {"solved": int(solved.sum()), "iterations_max": int(r["iterations"].max()),
                           "iterations_p99": float(np.percentile(r["iterations"], 99)),
                           "max_abs_error": float(err[solved].max()), "p95_abs_error": float(np.percentile(err[solved], 95)),
                           "z0_max_abs_error": float(e0[solved].max()),
                           "statuses": {int(s): int(n) for s, n in zip(*np.unique(r["status"], return_counts=True))}}
        same = (cold["double"]["set"] == signs).all(axis=1)
        entry["double"]["same_active_set_where_nondegenerate"] = int((same & clear).sum())
        nxt = sampler.successors(theta, ex)
        ex1 = sampler.oracle.exact(nxt)
        feasible = ex1.flag == 1
        for real, c in builds.items():
            warm = np.array([qp.shift(np.zeros(qp.nz), s)[1] for s in cold[real]["set"]])
            r = c.solve(a, nxt, warm, degraded)
            ok = feasible & (r["status"] == 0)
            err = np.abs(r["z"] - ex1.z).max(axis=1)
            entry[real]["warm_successor"] = {"feasible": int(feasible.sum()), "solved": int(ok.sum()),
                                             "iterations_max": int(r["iterations"][feasible].max()),
                                             "max_abs_error": float(err[ok].max())}
            r = c.solve(a, theta, np.roll(warm, 1, axis=0), degraded)
            ok = r["status"] == 0
            err = np.abs(r["z"] - ex.z).max(axis=1)
            entry[real]["warm_unrelated"] = {"solved": int(ok.sum()), "iterations_max": int(r["iterations"].max()),
                                             "max_abs_error": float(err[ok].max())}
        entry["seconds"] = time.perf_counter() - t0
        out[a] = entry
    return out


def recorded_thetas(d, sequences: dict) -> dict:
    """{scenario: {axis: theta (K, nt)}}: the QP parameters of every step of each recorded sequence,
    as the Python reference controller forms them (its z observer fed its own commands)."""
    out = {}
    for name, seq in sequences.items():
        ctl = ReferenceController(d)
        ctl.set_estimator(seq["estimator"])
        rows = {a: [] for a in AXES}
        for x, ref in zip(seq["x"], seq["ref"]):
            ctl.step(x, ref)
            for a in AXES:
                rows[a].append(ctl.last_theta[a].copy())
        out[name] = {a: np.array(v) for a, v in rows.items()}
    return out


def _daqp_sense(signs: np.ndarray, qp) -> np.ndarray:
    """DAQP's working-set flags (1: upper bound active, 3: lower) from a plan's working set (signs
    per row), shifted one stage like every other warm start."""
    signs = qp.shift(np.zeros(qp.nz), signs)[1]
    return np.where(signs > 0, 1, np.where(signs < 0, 3, 0)).astype(np.int32)


def replay_axis(d_as, d_osqp, a: str, thetas: np.ndarray, solvers: dict) -> dict:
    """Every solver along one axis sequence, warm-started from its own last solution shifted one
    stage: {solver: {"us": (K,), "iterations": (K,), "z": (K, nz), "solved": (K,)}}; "exact": the
    exact optimum (DAQP, primal_tol 1e-10, cold)."""
    qp = d_as.axes[a].qp
    K = len(thetas)
    res = {name: {"us": np.zeros(K), "iterations": np.zeros(K, int), "z": np.zeros((K, qp.nz)),
                  "solved": np.zeros(K, bool)} for name in ("active_set_c_float", "active_set_c_double",
                                                           "osqp_c_float", "daqp", "daqp_call", "osqp_python")}
    oracle = Oracle(qp)
    res["exact"] = {"z": oracle.exact(thetas).z}
    for real in ("float", "double"):
        name, c, warm = f"active_set_c_{real}", solvers[f"active_set_{real}"], None
        for k, theta in enumerate(thetas):
            r = c.solve(a, theta[None], warm)
            ok = r["status"][0] == 0
            res[name]["us"][k], res[name]["iterations"][k], res[name]["solved"][k] = r["us"][0], r["iterations"][0], ok
            res[name]["z"][k] = r["z"][0]
            warm = qp.shift(np.zeros(qp.nz), r["set"][0])[1][None] if ok else None
    osqp_c, warm = solvers["osqp_float"], None
    for k, theta in enumerate(thetas):
        _, l, u = qp.vectors(theta[:qp.n], theta[qp.n:2 * qp.n], theta[-1])
        r = osqp_c.solve(a, l, u, qp.nz, warm)
        ok = r["status_val"] == 1
        res["osqp_c_float"]["us"][k], res["osqp_c_float"]["iterations"][k] = r["us"], r["iterations"]
        res["osqp_c_float"]["z"][k], res["osqp_c_float"]["solved"][k] = r["x"], ok
        warm = qp.shift(r["x"], r["y"]) if ok else None
    model = daqp.Model()
    q0, l0, u0 = qp.vectors(thetas[0][:qp.n], thetas[0][qp.n:2 * qp.n], thetas[0][-1])
    model.setup(np.array(qp.P, dtype=float), q0, np.array(qp.A, dtype=float), np.minimum(u0, DAQP_INF),
                np.maximum(l0, -DAQP_INF), np.zeros(qp.nc, dtype=np.int32))
    sense = np.zeros(qp.nc, dtype=np.int32)
    for k, theta in enumerate(thetas):
        q, l, u = qp.vectors(theta[:qp.n], theta[qp.n:2 * qp.n], theta[-1])
        t0 = time.perf_counter_ns()
        model.update(f=q, bupper=np.minimum(u, DAQP_INF), blower=np.maximum(l, -DAQP_INF), sense=sense)
        z, _, flag, info = model.solve()
        t1 = time.perf_counter_ns()
        for name, us in (("daqp", info["solve_time"] * 1e6), ("daqp_call", (t1 - t0) / 1e3)):
            res[name]["us"][k], res[name]["iterations"][k] = us, info["iterations"]
            res[name]["z"][k], res[name]["solved"][k] = z, flag == 1
        sense = _daqp_sense(_tight_signs(qp, theta, z), qp) if flag == 1 else np.zeros(qp.nc, dtype=np.int32)
    py = make_solver(d_osqp.axes[a].qp, d_osqp.axes[a].osqp)
    warm = None
    for k, theta in enumerate(thetas):
        q, l, u = qp.vectors(theta[:qp.n], theta[qp.n:2 * qp.n], theta[-1])
        t0 = time.perf_counter_ns()
        py.update(q=q, l=l, u=u)
        if warm is not None:
            py.warm_start(x=warm[0], y=warm[1])
        r = py.solve(raise_error=False)
        t1 = time.perf_counter_ns()
        ok = r.info.status_val == 1
        res["osqp_python"]["us"][k], res["osqp_python"]["iterations"][k] = (t1 - t0) / 1e3, r.info.iter
        res["osqp_python"]["z"][k], res["osqp_python"]["solved"][k] = r.x, ok
        warm = qp.shift(r.x, r.y) if ok else None
    return res


def _tight_signs(qp, theta: np.ndarray, z: np.ndarray) -> np.ndarray:
    """+1 / -1 where the upper / lower bound of a row holds (to 1e-9) at z: the working set of a
    plan, from the plan alone (DAQP's multipliers are not reported in constraint order)."""
    _, l, u = qp.vectors(theta[:qp.n], theta[qp.n:2 * qp.n], theta[-1])
    Az = qp.A @ z
    return np.where(u - Az <= 1e-9, 1.0, 0.0) - np.where(Az - l <= 1e-9, 1.0, 0.0)


def recorded() -> dict:
    """Part 2 (see the module docstring): the bench_qp.json table."""
    d_osqp = design(load_config("osqp"))
    cfg = active_set_config()
    d_as = design(cfg)
    solvers = {"active_set_float": ActiveSetC(generated_dir(cfg, "float")),
               "active_set_double": ActiveSetC(generated_dir(cfg, "double")),
               "osqp_float": OsqpC(generated_dir(d_osqp.config, "float"))}
    sequences = {name: record(d_osqp, name) for name in RECORDED}
    thetas = recorded_thetas(d_osqp, sequences)
    table = {}
    for a in AXES:
        runs = [replay_axis(d_as, d_osqp, a, thetas[name][a], solvers) for name in RECORDED]
        table[a] = {}
        for name in ("active_set_c_float", "active_set_c_double", "osqp_c_float", "daqp", "daqp_call", "osqp_python"):
            us = np.concatenate([r[name]["us"] for r in runs])
            its = np.concatenate([r[name]["iterations"] for r in runs])
            solved = np.concatenate([r[name]["solved"] for r in runs])
            err = np.concatenate([np.abs(r[name]["z"] - r["exact"]["z"]).max(axis=1) for r in runs])
            s = stats(us)
            table[a][name] = {"median_us": s["median"], "p99_us": s["p99"], "max_us": s["max"],
                              "iterations_max": int(its.max()),
                              "max_abs_error": float(err[solved].max()) if solved.any() else None}
    return table


def run(out_dir: Path | None = None, count: int = SAMPLES) -> dict:
    out_dir = out_dir or results_dir()
    print(pin_to_one_core())
    t0 = time.perf_counter()
    table = recorded()
    print(f"\nQP solvers on the recorded axis QPs of {', '.join(RECORDED)} (the solve alone, warm-started "
          f"from the last solution shifted one stage; error: max |z - z_exact|, exact = DAQP at primal_tol "
          f"{EXACT_TOL:g}); {time.perf_counter() - t0:.0f} s")
    print(f"{'axis':<5}{'solver':<22}{'median us':>10}{'p99':>9}{'max':>9}{'iter max':>9}{'max error':>11}"
          f"{'/daqp med':>10}")
    for a, rows in table.items():
        base = rows["daqp"]["median_us"]
        for name, r in rows.items():
            err = "-" if r["max_abs_error"] is None else f"{r['max_abs_error']:.1e}"
            print(f"{a:<5}{name:<22}{r['median_us']:>10.2f}{r['p99_us']:>9.2f}{r['max_us']:>9.2f}"
                  f"{r['iterations_max']:>9d}{err:>11}{r['median_us'] / base:>9.2f}x")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "bench_qp.json").write_text(json.dumps(table, indent=1) + "\n")
    t0 = time.perf_counter()
    samples = sampled(count)
    _print_samples(f"active-set C on {count} feasible parameters per axis (DAQP exact as the oracle), caps "
                   f"lifted; {time.perf_counter() - t0:.0f} s", samples)
    t0 = time.perf_counter()
    flight = load_config("flight")
    samples["flight"] = sampled(count, axes=FLIGHT_AXES, base=flight.effective)
    _print_samples(f"the same on the flight profile's soft x/y QPs (configs/flight.toml: l2_weight "
                   f"{flight.soft.l2_weight:g}); {time.perf_counter() - t0:.0f} s", samples["flight"])
    t0 = time.perf_counter()
    samples["flight_degraded"] = sampled(count, axes=FLIGHT_AXES, base=flight.effective, degraded=True)
    _print_samples(f"the same on the flight profile's degraded-sensing x/y QPs ([degraded]: the angle rows at "
                   f"{flight.degraded.max_abs_angle:g} rad); {time.perf_counter() - t0:.0f} s", samples["flight_degraded"])
    samples["census"] = census(design(flight))
    print(f"\ncertification census (module docstring), the flight profile, {CENSUS} cold twin solves per axis:")
    for a, c in samples["census"].items():
        print(f"{a:<5}solves with a compared dual step {c['with_compared_step']:>5d} of {c['solves']}"
              f" (at most {c['compared_steps_max']} in one), iterations max {c['iterations_max']}")
    (out_dir / "bench_qp_samples.json").write_text(json.dumps(samples, indent=1) + "\n")
    print(f"\nwrote {out_dir / 'bench_qp.json'} and {out_dir / 'bench_qp_samples.json'}")
    return {"table": table, "samples": samples}


def census(d, count: int = CENSUS, seed: int = 2, axes=AXES) -> dict:
    """{axis: {solves, with_compared_step, compared_steps_max, iterations_max}} of `count`
    feasible parameters per axis of design d, solved cold by the twin in double precision, caps lifted."""
    out = {}
    for a in axes:
        theta, _, _ = FeasibleSampler(d, a, seed=seed).sample(count)
        sols = [active_set.solve(d.axes[a].active_set, t, real="double", max_iter=UNCAPPED) for t in theta]
        compared = np.array([s.compared_steps for s in sols])
        out[a] = {"solves": count, "with_compared_step": int((compared > 0).sum()),
                  "compared_steps_max": int(compared.max()), "iterations_max": max(s.iterations for s in sols)}
    return out


def _print_samples(title: str, samples: dict) -> None:
    print(f"\n{title}")
    print(f"{'axis':<5}{'build':<7}{'iterations: cold':>17}{'warm next':>10}{'warm other':>11}{'solved':>9}"
          f"{'max |dz|':>10}{'p95':>9}{'max |dz0|':>10}{'warm max':>10}")
    for a, e in samples.items():
        for real in ("double", "float"):
            r = e[real]
            print(f"{a:<5}{real:<7}{r['iterations_max']:>17d}{r['warm_successor']['iterations_max']:>10d}"
                  f"{r['warm_unrelated']['iterations_max']:>11d}{r['solved']:>9d}{r['max_abs_error']:>10.1e}"
                  f"{r['p95_abs_error']:>9.1e}{r['z0_max_abs_error']:>10.1e}"
                  f"{max(r['warm_successor']['max_abs_error'], r['warm_unrelated']['max_abs_error']):>10.1e}")
        print(f"{'':<5}same active set as the exact optimum where it is not degenerate: "
              f"{e['double']['same_active_set_where_nondegenerate']} of {e['nondegenerate']}")


if __name__ == "__main__":
    run()
