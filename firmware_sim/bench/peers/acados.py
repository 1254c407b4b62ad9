"""acados (in its own venv) and IPOPT on the NMPC of SPEC §4: open-loop replays of our sqp C's N1
closed-loop states, timed against our rti C, with every answer checked against our optimum."""
from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
from quadmpc.codegen.nmpc_problem import nlp_parameter, nmpc_problem
from quadmpc.firmware_sim.bench.peers.checks import ACCURACY, check, err_stats
from quadmpc.firmware_sim.bench.peers.scripts import peer_io
from quadmpc.firmware_sim.bench.peers.venvs import PeerUnavailable, run_peer, tail, venv_record
from quadmpc.firmware_sim.host.nmpc import NmpcC
from quadmpc.firmware_sim.loop.metrics import stats
from quadmpc.firmware_sim.loop.scenario import NMPC_SCENARIOS, load_scenario
from quadmpc.firmware_sim.paths import cache_dir, results_dir
from quadmpc.firmware_sim.reference.ipopt import IpoptController

NMPC_HORIZONS = (20, 50)
SPEC_ACADOS_MS = {20: 0.17, 50: 0.43}         # SPEC §4's quote for acados SQP-RTI + HPIPM
CONVERGE_TOL = 1e-10                          # acados' converged pass: plan moves <= this (abs)
CONVERGE_MAX_ITER = 100
OPTIMUM_TOL = 1e-5                            # first input vs our sqp optimum (rotor units, max)


def nmpc_record(cfg, N: int) -> list:
    """Our sqp C (the optimum, KKT 1e-8) flown in closed loop on the N1 scenarios: per scenario
    the states, references, NLP parameters, the optimal first inputs and its times."""
    from quadmpc.firmware_sim.loop.runner import run_scenario
    prob = nmpc_problem(cfg, N)
    ctl = NmpcC(cfg, "sqp", "double", N, handover=False)
    segments = []
    for name in NMPC_SCENARIOS:
        sc = load_scenario(name)
        run = run_scenario(sc, ctl, cfg.plant, cfg.Ts)
        segments.append({"name": name, "x": run.x, "ref": run.ref, "u_opt": run.u, "status": run.status[:, 0],
                         "time_us": run.solve_time_c_us,
                         "p": np.array([nlp_parameter(prob, x, r) for x, r in zip(run.x, run.ref)])})
    return segments


def nmpc_replay(ctl, segments, c_clock: bool) -> tuple[np.ndarray, np.ndarray]:
    """First inputs (K, 4) and per-step times (us) of ctl stepped over the recorded states, reset
    at each segment; C clock for our C, perf_counter_ns around step() otherwise."""
    us, times = [], []
    for seg in segments:
        ctl.reset()
        for x, ref in zip(seg["x"], seg["ref"]):
            if c_clock:
                u, _, t = ctl.step_raw(x, ref)
            else:
                t0 = time.perf_counter_ns()
                u = ctl.step(x, ref).u
                t = (time.perf_counter_ns() - t0) / 1e3
            us.append(np.asarray(u, dtype=float))
            times.append(t)
    return np.array(us), np.array(times)


def acados_env(env: dict) -> dict:
    """The environment acados needs: its install folder as ACADOS_SOURCE_DIR (headers, libraries,
    t_renderer), the libraries on LD_LIBRARY_PATH, its acados_template importable."""
    r = subprocess.run([env["python"], "-P", "-c", "import acados, os; print(os.path.dirname(acados.__file__))"],
                       capture_output=True, text=True)
    if r.returncode != 0:
        raise PeerUnavailable(f"acados: cannot locate the package: {tail(r.stderr)}")
    pkg = r.stdout.strip()
    e = dict(os.environ)
    e["ACADOS_SOURCE_DIR"] = os.path.join(pkg, "install")
    e["ACADOS_PYTHON_INTERFACE_PATH"] = os.path.join(pkg, "acados_template")
    e["LD_LIBRARY_PATH"] = os.pathsep.join(p for p in (os.path.join(pkg, "install", "lib"),
                                                       os.environ.get("LD_LIBRARY_PATH", "")) if p)
    e["PYTHONPATH"] = pkg
    return e


def _inf_err(a, b) -> np.ndarray:
    return np.abs(np.asarray(a) - np.asarray(b)).max(axis=1)


def nmpc_ours(cfg, horizons) -> dict:
    """Per horizon: the recorded segments and our replays (rti float/double, IPOPT 1e-8)."""
    data = {}
    for N in horizons:
        segs = nmpc_record(cfg, N)
        entry = {"segments": segs}
        for real in ("float", "double"):
            ctl = NmpcC(cfg, "rti", real, N, handover=False)
            entry[f"rti_{real}"] = nmpc_replay(ctl, segs, c_clock=True)
        entry["ipopt"] = nmpc_replay(IpoptController(nmpc_problem(cfg, N), tol=1e-8), segs, c_clock=False)
        data[N] = entry
    return data


def ipopt_part(cfg) -> dict:
    """IPOPT's closed-loop numbers from results/bench_nmpc.json (when it matches this config),
    otherwise flown now at N = 20 only."""
    path = results_dir() / "bench_nmpc.json"
    try:
        doc = json.loads(path.read_text())
        if doc.get("config_hash") != cfg.hash:
            raise ValueError("config hash differs")
        out = {"source": f"{path} (closed loop on N1, from make bench)", "horizons": {}}
        for N, e in doc["horizons"].items():
            out["horizons"][N] = {k: e[k]["time_us"] for k in ("ipopt-1e-8", "ipopt-1e-3", "rti-float", "rti-double",
                                                               "sqp-double") if k in e}
        return out
    except (OSError, ValueError, KeyError) as exc:
        from quadmpc.firmware_sim.bench.nmpc import fly_all
        out = {"source": f"flown now at N = 20 only ({path.name} unusable: {exc})", "horizons": {"20": {}}}
        for tol in (1e-8, 1e-3):
            t, _, _ = fly_all(cfg, IpoptController(nmpc_problem(cfg, 20), tol=tol))
            out["horizons"]["20"][f"ipopt-{tol:g}"] = stats(t)
        return out


def nmpc_tables(ours: dict, acados: dict | None, ipopt: dict) -> tuple[dict, list]:
    """The combined NMPC table per horizon (printed) and the checks."""
    out, checks = {}, []
    print("\n=== 3./4. NMPC (SPEC §4): acados SQP-RTI vs our rti C vs IPOPT, per-step time (us) ===")
    print("acados and our rti/IPOPT replay: open loop over the states of our sqp C's N1 closed loops; "
          f"IPOPT closed loop: {ipopt['source']}")
    print("agreement: max over the 4 rotors of |u0 - u0 of our sqp optimum| at the same state, rotor units")
    for N, o in ours.items():
        segs = o["segments"]
        u_opt = np.vstack([s["u_opt"] for s in segs])
        solved = np.concatenate([s["status"] for s in segs]) == 0
        sqp_t = np.concatenate([s["time_us"] for s in segs])
        rows = []                                   # (label, times or None, errors or None, extra)
        a = acados.get(str(N)) if acados else None
        if a is not None:
            rti = a["rti"]
            rows.append(("acados SQP-RTI: time_tot (acados clock)", rti["time_tot_us"], _inf_err(rti["u0"], u_opt)))
            rows.append(("acados SQP-RTI: solve() call", rti["solve_us"], None))
            rows.append(("acados: Python setters/getters (not in solve)", rti["overhead_us"], None))
        rows.append(("ours rti C float (C clock)", o["rti_float"][1], _inf_err(o["rti_float"][0], u_opt)))
        rows.append(("ours rti C double (C clock)", o["rti_double"][1], _inf_err(o["rti_double"][0], u_opt)))
        rows.append(("ours sqp C (the optimum; its closed loop)", sqp_t, None))
        rows.append(("IPOPT tol 1e-8 (replay, warm, Python call)", o["ipopt"][1], _inf_err(o["ipopt"][0], u_opt)))
        if a is not None:
            conv = a["converged"]
            rows.append(("acados iterated to convergence", None, _inf_err(conv["u0"], u_opt)))
            rti_vs_rti = _inf_err(a["rti"]["u0"], o["rti_double"][0])
        ip = ipopt["horizons"].get(str(N), {})
        closed = [(f"IPOPT closed loop: {k}", v) for k, v in ip.items() if k.startswith("ipopt")]
        base = stats(a["rti"]["time_tot_us"])["median"] if a is not None else None
        entry = {"steps": int(len(u_opt)), "sqp_solved_fraction": float(solved.mean()), "rows": {}}
        print(f"\nN = {N} ({len(u_opt)} states; SPEC quotes acados SQP-RTI + HPIPM at {SPEC_ACADOS_MS[N]} ms)")
        print(f"{'time: median/p99/max, median / acados time_tot':<48}{'median':>9}{'p99':>9}{'max':>9}"
              f"{'/acados':>9}   {'agree p50':>9}{'p95':>9}{'max':>9}")
        for label, t, e in rows:
            row = {}
            line = f"{label:<48}"
            if t is not None:
                s = stats(t)
                row["time_us"] = s
                ratio = f"{s['median'] / base:>8.1f}x" if base else f"{'':>9}"
                line += f"{s['median']:>9.1f}{s['p99']:>9.1f}{s['max']:>9.1f}{ratio}"
            else:
                line += f"{'':>36}"
            if e is not None:
                es = err_stats(e[solved])
                row["agreement_vs_optimum"] = es
                line += f"   {es['p50']:>9.1e}{es['p95']:>9.1e}{es['max']:>9.1e}"
            entry["rows"][label] = row
            print(line)
        for label, s in closed:
            ratio = f"{s['median'] / base:>8.1f}x" if base else f"{'':>9}"
            print(f"{label:<48}{s['median']:>9.1f}{s['p99']:>9.1f}{s['max']:>9.1f}{ratio}")
            entry["rows"][label] = {"time_us": s}
        if a is not None:
            es = err_stats(rti_vs_rti)
            entry["acados_rti_vs_our_rti_double"] = es
            print(f"acados SQP-RTI vs our rti C double, same states: p50 {es['p50']:.1e}, p95 {es['p95']:.1e}, "
                  f"max {es['max']:.1e}")
            checks.append(check(f"N = {N}: acados SQP-RTI vs our rti C (both one Gauss-Newton step from the same "
                                f"shifted plan): p95 {es['p95']:.1e} <= {ACCURACY['p95']:g}, max {es['max']:.1e} <= "
                                f"{ACCURACY['max']:g}", "peer",
                                es["p95"] <= ACCURACY["p95"] and es["max"] <= ACCURACY["max"]))
            it = stats(a["converged"]["iterations"])
            entry["acados_converged_iterations"] = it
            entry["acados_converged_fraction"] = float(np.mean(a["converged"]["converged"]))
            entry["acados_rti_status_nonzero"] = int(np.count_nonzero(a["rti"]["status"]))
            entry["acados_build_s"] = a["build_s"]
            entry["acados_settings"] = a["settings"]
            print(f"acados converged pass: {entry['acados_converged_fraction']:.3f} converged, RTI iterations "
                  f"median {it['median']:.0f}, max {it['max']:.0f}; RTI steps with nonzero status: "
                  f"{entry['acados_rti_status_nonzero']}; code generation + build {a['build_s']:.1f} s")
        out[str(N)] = entry
        ipe = entry["rows"]["IPOPT tol 1e-8 (replay, warm, Python call)"]["agreement_vs_optimum"]
        checks.append(check(f"N = {N}: our two optima agree (IPOPT 1e-8 vs sqp C): max {ipe['max']:.1e} <= "
                            f"{OPTIMUM_TOL:g}", "ours", ipe["max"] <= OPTIMUM_TOL))
        checks.append(check(f"N = {N}: sqp C solved every recorded step ({solved.mean():.3f})", "ours", solved.all()))
        if a is not None:
            ce = entry["rows"]["acados iterated to convergence"]["agreement_vs_optimum"]
            checks.append(check(f"N = {N}: acados' optimum vs ours: max {ce['max']:.1e} <= {OPTIMUM_TOL:g}",
                                "peer", ce["max"] <= OPTIMUM_TOL))
    return out, checks


def solve_with_acados(cfg, horizons: dict, env: dict, folder: Path) -> tuple[dict, float]:
    """The "acados-result" document of acados_peer.py run in env's venv on the NMPC of cfg for
    horizons (N -> segments, each {"name", "p": its NLP parameters}), the exchange files, run
    log and acados' generated code in folder; and the script's wall time (s)."""
    prob = nmpc_problem(cfg, NMPC_HORIZONS[0])
    if prob.model != "seed" or cfg.plant.rotors:
        raise ValueError(f"the acados peer writes SPEC §1's seed model of the plus frame; this config's NMPC predicts "
                         f"with {prob.model!r}{' and rotor tables' if cfg.plant.rotors else ''}: not the same problem")
    p = cfg.plant
    doc = {"plant": {"mass": p.mass, "gravity": p.gravity, "inertia": list(p.inertia), "k_F": p.k_F,
                     "k_M": p.k_M, "arm": p.arm},
           "h": prob.h, "Q": prob.Q, "R": prob.R, "us": prob.us, "u_min": prob.u_min, "u_max": prob.u_max,
           "converge_tol": CONVERGE_TOL, "converge_max_iter": CONVERGE_MAX_ITER,
           "horizons": {str(N): {"segments": segments} for N, segments in horizons.items()}}
    problem_path = folder / "acados_problem.json"
    result_path = folder / "acados_result.json"
    result_path.unlink(missing_ok=True)
    peer_io.write(problem_path, "acados-problem", doc)
    wall = run_peer(env["python"], "acados_peer.py", [problem_path, result_path, folder / "acados_work"],
                    env=acados_env(env), log=folder / "acados_run.log")
    return peer_io.read(result_path, "acados-result"), wall


def acados_part(cfg, ours: dict, env: dict) -> dict:
    horizons = {N: [{"name": s["name"], "p": s["p"]} for s in o["segments"]] for N, o in ours.items()}
    res, wall = solve_with_acados(cfg, horizons, env, cache_dir("peers"))
    return {"status": "ran", "versions": res["versions"], "peer_wall_s": wall, "venv": venv_record(env),
            "mode": "open-loop replay of our sqp C's N1 closed-loop states", "horizons": res["horizons"]}
