"""`make bench`, linear part: the generated C against the Python reference on the same QPs.

Everything is measured in one process on one pinned core, on the QP sequence of a recorded closed
loop (P1 flown by the Python reference controller): every axis QP is solved from the same
parameters, in the same order, from the same cold start, by osqp-python and by the generated C
(float and double builds). Times are wall clock (Python: perf_counter_ns around update + solve;
C: clock_gettime inside C); instruction counts come from valgrind callgrind and are repeatable.
A settings study replays the same QPs through osqp-python with other settings and reports
iterations and accuracy against the exact optimum (DAQP), so each choice is backed by numbers.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from codegen.config import AXES, load_config
from codegen.controller import OSQP_STATUS, ReferenceController, make_solver, osqp_settings
from codegen.design import design
from codegen.emit import generate

from .c_controller import CController, build_library, generated_dir
from .cbuild import ROOT
from .plant import Plant
from .scenario import load_scenario

RESULTS = ROOT / "results"
REPLAY_C = Path(__file__).resolve().parent / "c" / "replay.c"


def pin_to_one_core() -> str:
    """Pin this process to the last CPU, as a flight controller has its processor to itself."""
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return f"pinned to cpu {cpu}"


def stats(a) -> dict:
    a = np.asarray(a, dtype=float)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def record(d, scenario: str) -> dict:
    """Fly `scenario` with the Python controller; keep states, references and every axis' QP parameters."""
    sc = load_scenario(ROOT / "scenarios" / f"{scenario}.toml")
    ctl = ReferenceController(d)
    ctl.set_estimator(sc.estimator_enabled)
    plant = Plant(d.config.plant, d.config.Ts, rotor_bias=sc.rotor_bias)
    x = sc.x0_vector()
    xs, refs, thetas = [], [], {a: [] for a in AXES}
    for k in range(round(sc.duration_s / d.config.Ts)):
        ref = sc.reference(k * d.config.Ts)
        ctl.last_theta.clear()
        r = ctl.step(x, ref)
        xs.append(x.copy())
        refs.append(ref)
        for a in AXES:
            if a in ctl.last_theta:
                thetas[a].append(ctl.last_theta[a])
        x = plant.step(x, r.u)
    return {"x": np.array(xs), "ref": np.array(refs), "theta": {a: np.array(t) for a, t in thetas.items()},
            "estimator": sc.estimator_enabled}


def python_axis(d, a: str, thetas: np.ndarray, settings: dict) -> dict:
    """osqp-python on the axis QP sequence: times (us), iterations, status, first inputs."""
    qp = d.axes[a].qp
    solver = make_solver(d.axes[a], settings)
    times, iters, ok, v = [], [], [], []
    for t in thetas:
        _, l, u = qp.vectors(t[:qp.n], t[qp.n:2 * qp.n], t[-1])
        t0 = time.perf_counter_ns()
        solver.update(l=l, u=u)
        res = solver.solve(raise_error=False)
        times.append((time.perf_counter_ns() - t0) / 1e3)
        iters.append(res.info.iter)
        ok.append(OSQP_STATUS.get(res.info.status_val) == 0)
        v.append(qp.first_input(t, res.x))
    return {"time_us": np.array(times), "iterations": np.array(iters), "solved": np.array(ok), "v": np.array(v)}


def c_axis(ctl: CController, d, a: str, thetas: np.ndarray) -> dict:
    """The generated solver of axis a on the same sequence, timed inside C."""
    ffi, lib = ctl.module.ffi, ctl.module.lib
    qp = d.axes[a].qp
    ctl.reset()
    it, stat, z0 = ffi.new("int *"), ffi.new("int *"), ffi.new("quad_real *")
    times, iters = [], []
    for t in thetas:
        _, l, u = qp.vectors(t[:qp.n], t[qp.n:2 * qp.n], t[-1])
        lc = np.ascontiguousarray(np.clip(l, -1e30, 1e30), dtype=ctl.dtype)
        uc = np.ascontiguousarray(np.clip(u, -1e30, 1e30), dtype=ctl.dtype)
        times.append(lib.sil_axis_solve(AXES.index(a), ffi.cast("quad_real *", lc.ctypes.data),
                                        ffi.cast("quad_real *", uc.ctypes.data), it, stat, z0))
        iters.append(it[0])
    return {"time_us": np.array(times), "iterations": np.array(iters)}


def full_steps(ctl, seq: dict) -> dict:
    """The whole four-axis step over the recorded states: Python-side time and C-side time."""
    ctl.reset()
    ctl.set_estimator(seq["estimator"])
    wall, inner = [], []
    for x, ref in zip(seq["x"], seq["ref"]):
        t0 = time.perf_counter_ns()
        r = ctl.step(x, ref)
        wall.append((time.perf_counter_ns() - t0) / 1e3)
        inner.append(np.nan if r.solve_time_c_us is None else r.solve_time_c_us)
    return {"wall_us": np.array(wall), "c_us": np.array(inner)}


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
        subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={work}/cg.out",
                        str(exe), str(data), "1" if estimator else "0"], check=True, capture_output=True)
        counts = {}
        for f in work.glob("cg.out.*"):
            text = f.read_text()
            m = re.search(r"^summary:\s+(\d+)", text, re.M) or re.search(r"^totals:\s+(\d+)", text, re.M)
            part = re.search(r"^part:\s+(\d+)", text, re.M)
            counts[int(part.group(1))] = int(m.group(1))
        return np.array([counts[k] for k in sorted(counts)])
    finally:
        shutil.rmtree(work, ignore_errors=True)


def exact_v(d, a: str, thetas: np.ndarray) -> np.ndarray:
    """First input at the exact optimum of every QP of the sequence (DAQP)."""
    import daqp
    qp = d.axes[a].qp
    out = []
    for t in thetas:
        _, l, u = qp.vectors(t[:qp.n], t[qp.n:2 * qp.n], t[-1])
        z, _, flag, _ = daqp.solve(qp.P, np.zeros(qp.nz), qp.A, np.minimum(u, 1e30), np.maximum(l, -1e30),
                                   np.zeros(qp.nc, dtype=np.int32), primal_tol=1e-10)
        out.append(qp.first_input(t, z) if flag == 1 else np.nan)
    return np.array(out)


SWEEP = [
    ("default", {}),
    ("rho 0.1", {"rho": 0.1}), ("rho 0.3", {"rho": 0.3}), ("rho 3", {"rho": 3.0}), ("rho 10", {"rho": 10.0}),
    ("check every 1", {"check_termination": 1}), ("check every 25", {"check_termination": 25}),
    ("no scaling", {"scaling": 0}), ("no warm start", {"warm_starting": False}),
    ("eps 1e-3", {"eps_abs": 1e-3, "eps_rel": 1e-3}), ("eps 1e-5", {"eps_abs": 1e-5, "eps_rel": 1e-5}),
]


def settings_study(d, seq: dict, exact: dict) -> list:
    """Each row: the same QP sequence (all axes) with one setting changed, iterations and accuracy."""
    rows = []
    for label, change in SWEEP:
        settings = {**osqp_settings(d), **change}
        iters, errs, solved, total = [], [], 0, 0
        for a in AXES:
            r = python_axis(d, a, seq["theta"][a], settings)
            iters.append(r["iterations"])
            errs.append(np.abs(r["v"] - exact[a])[r["solved"]])
            solved += int(r["solved"].sum())
            total += len(r["solved"])
        it, er = np.concatenate(iters), np.concatenate(errs)
        rows.append({"setting": label, "iterations": stats(it), "solved_fraction": solved / total,
                     "error_p95": float(np.percentile(er, 95)), "error_max": float(er.max())})
    return rows


def run(out: Path = RESULTS / "bench_linear.json", scenario: str = "p1_path") -> dict:
    pinned = pin_to_one_core()
    cfg = load_config()
    d = design(cfg)
    seq = record(d, scenario)
    builds = {real: CController(generated_dir(cfg, real)) for real in ("double", "float")}
    settings = osqp_settings(d)
    result = {"scenario": scenario, "steps": len(seq["x"]), "cpu": pinned, "osqp": settings, "axes": {}}
    print(f"linear MPC benchmark on {scenario} ({len(seq['x'])} steps), {pinned}")
    print(f"{'axis':<6}{'solver':<14}{'median us':>10}{'p99':>8}{'max':>8}{'ratio':>8}   iterations med/p99/max")
    exact = {a: exact_v(d, a, seq["theta"][a]) for a in AXES}
    for a in AXES:
        py = python_axis(d, a, seq["theta"][a], settings)
        entry = {"python": {"time_us": stats(py["time_us"]), "iterations": stats(py["iterations"])}}
        for real, ctl in builds.items():
            c = c_axis(ctl, d, a, seq["theta"][a])
            entry[f"c_{real}"] = {"time_us": stats(c["time_us"]), "iterations": stats(c["iterations"]),
                                  "speedup_vs_python": float(np.median(py["time_us"]) / np.median(c["time_us"]))}
        err = np.abs(py["v"] - exact[a])
        entry["accuracy_vs_exact"] = {"p95": float(np.percentile(err, 95)), "max": float(err.max())}
        result["axes"][a] = entry
        for name in ("python", "c_double", "c_float"):
            s, i = entry[name]["time_us"], entry[name]["iterations"]
            ratio = entry[name].get("speedup_vs_python", 1.0)
            print(f"{a:<6}{name:<14}{s['median']:>10.1f}{s['p99']:>8.1f}{s['max']:>8.1f}{ratio:>7.1f}x   "
                  f"{i['median']:.0f}/{i['p99']:.0f}/{i['max']:.0f}")
    steps = {"python": full_steps(ReferenceController(d), seq)}
    for real, ctl in builds.items():
        steps[f"c_{real}"] = full_steps(ctl, seq)
    py_med = float(np.median(steps["python"]["wall_us"]))
    result["full_step"] = {}
    print(f"\nfull step (4 axes)   {'median us':>10}{'p99':>8}{'max':>8}{'ratio':>8}")
    for name, s in steps.items():
        entry = {"wall_us": stats(s["wall_us"]), "speedup_vs_python": py_med / float(np.median(s["wall_us"]))}
        if not np.all(np.isnan(s["c_us"])):
            entry["c_clock_us"] = stats(s["c_us"])
        result["full_step"][name] = entry
        w = entry["wall_us"]
        print(f"{name:<21}{w['median']:>10.1f}{w['p99']:>8.1f}{w['max']:>8.1f}{entry['speedup_vs_python']:>7.1f}x"
              + (f"   (C clock median {entry['c_clock_us']['median']:.1f} us)" if "c_clock_us" in entry else ""))
    result["instructions"] = instruction_counts(cfg, seq)
    ins = result["instructions"]
    print(f"\ninstructions per step (callgrind, float build): median {ins['per_step']['median']:.0f}, "
          f"max {ins['per_step']['max']:.0f}; every axis at its cap ({ins['cap']} iterations): "
          f"{ins['at_cap']['median']:.0f}")
    result["settings_study"] = settings_study(d, seq, exact)
    print(f"\nsettings study (osqp-python on the same QPs; error = |v - v_exact|, input units)")
    print(f"{'setting':<16}{'iter med':>9}{'p99':>6}{'max':>6}{'solved':>8}{'err p95':>10}{'err max':>10}")
    for row in result["settings_study"]:
        i = row["iterations"]
        print(f"{row['setting']:<16}{i['median']:>9.0f}{i['p99']:>6.0f}{i['max']:>6.0f}{row['solved_fraction']:>8.3f}"
              f"{row['error_p95']:>10.2e}{row['error_max']:>10.2e}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"\nwrote {out}")
    return result


def instruction_counts(cfg, seq: dict) -> dict:
    """Callgrind over the recorded sequence (float build), and with every axis forced to its cap
    (a variant generated with unreachable tolerances, same QPs and cap)."""
    per_step = callgrind_steps(generated_dir(cfg, "float"), seq["x"], seq["ref"], seq["estimator"], np.float32)
    capped_cfg = load_config(overrides={"osqp": {"eps_abs": 1e-30, "eps_rel": 1e-30}})
    with tempfile.TemporaryDirectory() as tmp:
        gen = Path(tmp) / "capped"
        generate(capped_cfg, gen, "float")
        at_cap = callgrind_steps(gen, seq["x"][:5], seq["ref"][:5], seq["estimator"], np.float32)
    return {"per_step": stats(per_step), "cap": cfg.osqp.max_iter, "at_cap": stats(at_cap)}


if __name__ == "__main__":
    run()
