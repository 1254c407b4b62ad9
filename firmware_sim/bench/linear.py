"""`make bench`, linear part: the generated C against the Python reference on the same QPs.

Everything is measured in one process on one pinned core, on the states of a recorded closed loop
(P1 flown by the Python reference controller): the Python controller (osqp-python) and the
generated C (float and double builds) are stepped over the same states from the same reset, so
they solve the same QPs with the same warm starts. Times are wall clock (Python: perf_counter_ns;
C: clock_gettime inside C, per axis through the step's profiling hook); instruction counts come
from valgrind callgrind and are repeatable. A settings study flies the Python controller with one
setting changed and reports iterations, tilt and accuracy against the exact optimum (DAQP).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import AXES, load_config, uniform_caps
from quadmpc.codegen.design import design
from quadmpc.codegen.emit_linear import generate
from quadmpc.codegen.osqp_setup import osqp_settings
from quadmpc.firmware_sim.bench.callgrind import instructions_per_dump
from quadmpc.firmware_sim.host.linear import CController, build_library, generated_dir
from quadmpc.firmware_sim.loop.metrics import compute_metrics, stats
from quadmpc.firmware_sim.loop.plant import Plant
from quadmpc.firmware_sim.loop.runner import pin_to_one_core, run_scenario
from quadmpc.firmware_sim.loop.scenario import load_scenario
from quadmpc.firmware_sim.paths import REPLAY_C, results_dir
from quadmpc.firmware_sim.reference.linear import ReferenceController

CAP_STUDY = 200                 # iterations per axis of the forced-to-the-cap variant


def record(d, scenario: str) -> dict:
    """Fly `scenario` with the Python controller; keep the states and references it saw and the
    ADMM iterations per axis (K, 4) it needed for them."""
    sc = load_scenario(scenario)
    ctl = ReferenceController(d)
    ctl.set_estimator(sc.estimator_enabled)
    plant = Plant(d.config.plant, d.config.Ts, rotor_bias=sc.rotor_bias)
    x = sc.x0_vector()
    xs, refs, iterations = [], [], []
    for k in range(round(sc.duration_s / d.config.Ts)):
        ref = sc.reference(k * d.config.Ts)
        xs.append(x.copy())
        refs.append(ref)
        r = ctl.step(x, ref)
        iterations.append(r.iterations)
        x = plant.step(x, r.u)
    return {"x": np.array(xs), "ref": np.array(refs), "iterations": np.array(iterations),
            "estimator": sc.estimator_enabled}


def replay(ctl, seq: dict) -> dict:
    """Step `ctl` over the recorded states: whole-step wall time (us, seen from Python), the C
    clock when there is one, per-axis times and iterations."""
    ctl.reset()
    ctl.set_estimator(seq["estimator"])
    wall, inner, axis, iters, solved = [], [], [], [], []
    for x, ref in zip(seq["x"], seq["ref"]):
        t0 = time.perf_counter_ns()
        r = ctl.step(x, ref)
        wall.append((time.perf_counter_ns() - t0) / 1e3)
        inner.append(np.nan if r.solve_time_c_us is None else r.solve_time_c_us)
        axis.append(ctl.axis_us)
        iters.append(r.iterations)
        solved.append(r.status == 0)
    return {"wall_us": np.array(wall), "c_us": np.array(inner), "axis_us": np.array(axis),
            "iterations": np.array(iters), "solved": np.array(solved)}


def callgrind_steps(gen_dir: Path, x: np.ndarray, ref: np.ndarray, estimator: bool, dtype) -> np.ndarray:
    """Instructions of every quad_mpc_step over the sequence (valgrind callgrind, one dump per step)."""
    lib = build_library(gen_dir, ("-O2", "-std=c99", "-ffp-contract=off"))
    work = Path(tempfile.mkdtemp(prefix="callgrind."))
    try:
        exe = work / "replay"
        subprocess.run(["gcc", "-O2", "-std=c99", f"-I{gen_dir}", str(REPLAY_C), str(lib), "-lm", "-o", str(exe)],
                       check=True)
        data = work / "seq.bin"
        np.ascontiguousarray(np.hstack((x, ref)), dtype=dtype).tofile(data)
        return instructions_per_dump([exe, data, "1" if estimator else "0"])
    finally:
        shutil.rmtree(work, ignore_errors=True)


def exact_error(d, ctl: ReferenceController, seq: dict) -> np.ndarray:
    """abs(v - v_exact) of every solved axis step: the applied first input against the exact optimum
    of the same QP (DAQP, a dual active-set solver), in subsystem input units."""
    import daqp
    ctl.reset()
    ctl.set_estimator(seq["estimator"])
    errs = []
    for x, ref in zip(seq["x"], seq["ref"]):
        r = ctl.step(x, ref)
        for a, status in zip(AXES, r.status):
            if status != 0:
                continue
            qp, t = d.axes[a].qp, ctl.last_theta[a]
            q, l, u = qp.vectors(t[:qp.n], t[qp.n:2 * qp.n], t[-1])
            z, _, flag, _ = daqp.solve(qp.P, q, qp.A, np.minimum(u, 1e30), np.maximum(l, -1e30),
                                       np.zeros(qp.nc, dtype=np.int32), primal_tol=1e-10)
            if flag == 1:
                errs.append(abs(ctl.last_v[a] - qp.first_input(t, z)))
    return np.array(errs)


def _osqp(**change) -> dict:
    return {"osqp": change}


def _soft(**change) -> dict:
    return {"soft_constraints": change}


# One setting changed per row: OSQP's, then the soft angle bounds' weights (l1 must stay above
# the largest multiplier the hard problem shows, printed by hard_multipliers).
SWEEP = [
    ("default", {}),
    ("rho 0.1", _osqp(rho=0.1)), ("rho 0.3", _osqp(rho=0.3)), ("rho 1", _osqp(rho=1.0)), ("rho 3", _osqp(rho=3.0)),
    ("check every 1", _osqp(check_termination=1)), ("check every 5", _osqp(check_termination=5)),
    ("check every 25", _osqp(check_termination=25)),
    ("no scaling", _osqp(scaling=0)), ("eps 1e-3", _osqp(eps_abs=1e-3, eps_rel=1e-3)),
    ("eps 1e-5", _osqp(eps_abs=1e-5, eps_rel=1e-5)), ("angle margin 1e-4", _osqp(angle_margin=1e-4)),
    ("hard angle bounds", _soft(enabled=False)),
    ("soft l1 300", _soft(l1_weight=300.0)), ("soft l1 3000", _soft(l1_weight=3000.0)),
    ("soft l2 1", _soft(l2_weight=1.0)), ("soft l2 1e3", _soft(l2_weight=1e3)), ("soft l2 3e4", _soft(l2_weight=3e4)),
    ("soft l2 3e6", _soft(l2_weight=3e6)),
]
STUDY_SCENARIOS = ("p1_path", "r1_x_pos", "t1_all")


def settings_study() -> list:
    """Each row: the Python controller with one OSQP/QP setting changed, flown in closed loop on
    STUDY_SCENARIOS; iterations per axis solve, solved fraction, worst tilt, accuracy."""
    rows = []
    for label, change in SWEEP:
        d = design(load_config("osqp", overrides=change))
        ctl = ReferenceController(d)
        iters, solved, tilt, errs = [], [], 0.0, []
        for name in STUDY_SCENARIOS:
            sc = load_scenario(name)
            run_ = run_scenario(sc, ctl, d.config.plant, d.config.Ts)
            m = compute_metrics(run_)
            iters.append(run_.iterations[run_.status == 0])
            solved.append(run_.status.ravel() == 0)
            tilt = max(tilt, m["max_abs_roll_rad"], m["max_abs_pitch_rad"])
            errs.append(exact_error(d, ctl, {"x": run_.x, "ref": run_.ref, "estimator": sc.estimator_enabled}))
        it, er = np.concatenate(iters), np.concatenate(errs)
        rows.append({"setting": label, "iterations": stats(it), "solved_fraction": float(np.concatenate(solved).mean()),
                     "max_tilt_rad": tilt, "error_p95": float(np.percentile(er, 95)), "error_max": float(er.max())})
    return rows


def hard_multipliers() -> float:
    """The largest multiplier (MPC cost units per rad) of the state-box rows of the hard problem
    over every x and y QP of the Python controller's closed loops on STUDY_SCENARIOS, solved exactly
    (DAQP): the exact penalty's l1 weight must exceed it."""
    import daqp
    d = design(load_config("osqp", overrides=_soft(enabled=False)))
    largest = 0.0
    for name in STUDY_SCENARIOS:
        ctl = ReferenceController(d)
        sc = load_scenario(name)
        ctl.reset()
        ctl.set_estimator(sc.estimator_enabled)
        plant = Plant(d.config.plant, d.config.Ts, rotor_bias=sc.rotor_bias)
        x = sc.x0_vector()
        for k in range(round(sc.duration_s / d.config.Ts)):
            r = ctl.step(x, sc.reference(k * d.config.Ts))
            for a in ("x", "y"):
                ax = d.axes[a]
                qp, t = ax.qp, ctl.last_theta[a]
                q, l, u = qp.vectors(t[:qp.n], t[qp.n:2 * qp.n], t[-1])
                _, _, flag, info = daqp.solve(qp.P, q, qp.A, np.minimum(u, 1e30), np.maximum(l, -1e30),
                                              np.zeros(qp.nc, dtype=np.int32), primal_tol=1e-10)
                if flag == 1:
                    rows = slice(qp.rows["state"].start, qp.rows["state"].stop)
                    weight = float(ax.R + (ax.sub.B.T @ ax.P @ ax.sub.B)[0, 0])
                    largest = max(largest, 2.0 * weight * float(np.abs(np.asarray(info["lam"])[rows]).max()))
            x = plant.step(x, r.u)
    return largest


def run(out: Path | None = None, scenario: str = "p1_path") -> dict:
    out = out or results_dir() / "bench_linear.json"
    pinned = pin_to_one_core()
    cfg = load_config("osqp")
    d = design(cfg)
    seq = record(d, scenario)
    runs = {"python": replay(ReferenceController(d), seq)}
    for real in ("double", "float"):
        runs[f"c_{real}"] = replay(CController(generated_dir(cfg, real), profiling=True), seq)
    result = {"scenario": scenario, "steps": len(seq["x"]), "cpu": pinned,
              "osqp": {a: osqp_settings(cfg, a) for a in AXES},
              "axes": {}, "full_step": {}}
    print(f"linear MPC benchmark on {scenario} ({len(seq['x'])} steps, every controller fed the same "
          f"states), {pinned}")
    print(f"{'axis':<6}{'solver':<10}{'median us':>10}{'p99':>8}{'max':>8}{'speedup':>9}   iterations med/p99/max")
    for i, a in enumerate(AXES):
        base = float(np.median(runs["python"]["axis_us"][:, i]))
        result["axes"][a] = {}
        for name, r in runs.items():
            t, it = r["axis_us"][:, i], r["iterations"][:, i]
            entry = {"time_us": stats(t), "iterations": stats(it), "speedup_vs_python": base / float(np.median(t))}
            result["axes"][a][name] = entry
            print(f"{a:<6}{name:<10}{entry['time_us']['median']:>10.1f}{entry['time_us']['p99']:>8.1f}"
                  f"{entry['time_us']['max']:>8.1f}{entry['speedup_vs_python']:>8.1f}x   "
                  f"{entry['iterations']['median']:.0f}/{entry['iterations']['p99']:.0f}/{entry['iterations']['max']:.0f}")
    base = float(np.median(runs["python"]["wall_us"]))
    print(f"\nfull step (4 axes)  {'median us':>10}{'p99':>8}{'max':>8}{'speedup':>9}   steps with every axis solved")
    for name, r in runs.items():
        clock = r["wall_us"] if np.all(np.isnan(r["c_us"])) else r["c_us"]
        entry = {"wall_us": stats(r["wall_us"]), "speedup_vs_python": base / float(np.median(r["wall_us"])),
                 "samples_us": clock.tolist(),
                 "all_axes_solved_fraction": float(r["solved"].all(axis=1).mean())}
        if not np.all(np.isnan(r["c_us"])):
            entry["c_clock_us"] = stats(r["c_us"])
        result["full_step"][name] = entry
        w = entry["wall_us"]
        print(f"{name:<20}{w['median']:>10.1f}{w['p99']:>8.1f}{w['max']:>8.1f}{entry['speedup_vs_python']:>8.1f}x"
              f"   {entry['all_axes_solved_fraction']:.3f}"
              + (f"   (C clock median {entry['c_clock_us']['median']:.1f} us)" if "c_clock_us" in entry else ""))
    err = exact_error(d, ReferenceController(d), seq)
    result["accuracy_vs_exact"] = {"p95": float(np.percentile(err, 95)), "max": float(err.max()), "solves": len(err)}
    print(f"\naccuracy of the applied input vs the exact QP optimum (DAQP): p95 {result['accuracy_vs_exact']['p95']:.2e}, "
          f"max {result['accuracy_vs_exact']['max']:.2e} (input units, {len(err)} axis solves)")
    result["instructions"] = instruction_counts(cfg, seq)
    ins = result["instructions"]
    print(f"instructions per step (callgrind, float build): median {ins['per_step']['median']:.0f}, "
          f"max {ins['per_step']['max']:.0f}; every axis at {ins['cap']} iterations: "
          f"{ins['at_cap']['median']:.0f} instructions, {ins['at_cap_c_clock_us']['median']:.0f} us")
    result["settings_study"] = settings_study()
    result["hard_multiplier_max"] = hard_multipliers()
    print(f"\nsettings study: the Python controller with one setting changed, closed loop on "
          f"{', '.join(STUDY_SCENARIOS)}; the hard problem's largest angle multiplier there: "
          f"{result['hard_multiplier_max']:.0f} (the soft bounds' l1 weight, {cfg.soft.l1_weight:g}, must exceed it)")
    print(f"{'setting':<19}{'iter med':>9}{'p99':>6}{'max':>6}{'solved':>8}{'max tilt':>10}{'err p95':>10}{'err max':>10}")
    for row in result["settings_study"]:
        i = row["iterations"]
        print(f"{row['setting']:<19}{i['median']:>9.0f}{i['p99']:>6.0f}{i['max']:>6.0f}{row['solved_fraction']:>8.3f}"
              f"{row['max_tilt_rad']:>10.5f}{row['error_p95']:>10.2e}{row['error_max']:>10.2e}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\nwrote {out}")
    return result


def instruction_counts(cfg, seq: dict) -> dict:
    """Callgrind over the recorded sequence (float build), and every axis forced to run CAP_STUDY
    iterations (a variant generated with unreachable tolerances, same QPs), in instructions and in
    C-clock time: the cost of a cap, for choosing the caps."""
    per_step = callgrind_steps(generated_dir(cfg, "float"), seq["x"], seq["ref"], seq["estimator"], np.float32)
    capped_cfg = load_config("osqp", overrides={"osqp": {"eps_abs": 1e-30, "eps_rel": 1e-30}, **uniform_caps(CAP_STUDY)})
    head = {"x": seq["x"][:20], "ref": seq["ref"][:20], "estimator": seq["estimator"]}
    with tempfile.TemporaryDirectory() as tmp:
        gen = Path(tmp) / "capped"
        generate(capped_cfg, gen, "float")
        at_cap = callgrind_steps(gen, head["x"][:5], head["ref"][:5], seq["estimator"], np.float32)
        capped = replay(CController(gen), head)
    assert (capped["iterations"] == CAP_STUDY).all()
    return {"per_step": stats(per_step), "caps": {a: cfg.axes[a].max_iter for a in AXES},
            "cap": CAP_STUDY, "at_cap": stats(at_cap),
            "at_cap_c_clock_us": stats(capped["c_us"])}


if __name__ == "__main__":
    run()
