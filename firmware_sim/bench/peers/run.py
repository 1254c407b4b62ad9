"""`make bench`, peers: the same problems solved by other people's solvers, in one invocation.

    quadmpc bench --parts peers [--parts linear,tinympc,acados,ipopt]

1. linear (DAQP, osqp-python, our C): the four condensed axis QPs of the recorded P1 sequence
   (bench_linear.record), exactly as our controllers see them: the Python reference controller is
   replayed over the states and every axis' QP parameters theta are kept; DAQP solves each QP
   (one-shot `daqp.solve`, and a `daqp.Model` set up once per axis whose bounds are updated per
   step, which keeps DAQP's working set between solves). Times: DAQP's Python call
   (perf_counter_ns) and DAQP's own solve_time; OSQP's solve() call and its own run_time; our
   Python controller's and the generated C's (float, double) whole axis step (target, bounds,
   solve, first input; the C by its profiling hook). Agreement: the applied first input of each
   of ours against the exact optimum (DAQP at primal_tol 1e-10), target p95 <= 1e-3, max <= 2e-2.
2. tinympc (TinyMPC in build/peers/tinympc-venv): the x and z subsystem MPCs (discrete A, B,
   Q, R, N = 20, the input box, for x the pitch bound on x_1..x_N) from the P1 states of part 1 in
   deviation coordinates (x0 - xs, box shifted by us). TinyMPC cannot express our polytopic
   terminal set, and its terminal cost is its own: the infinite-horizon Riccati solution of its
   rho-augmented costs, minus rho I (see tinympc_problem). Its first input is compared with the
   exact optimum (DAQP) of exactly that reduced problem, and, for the record, with the optimum of
   our reduced problem (DARE terminal cost, no terminal set) and of our full MPC.
3. acados (comma-deps-acados in build/peers/acados-venv): the NMPC of SPEC §4 at N = 20 and 50,
   SQP-RTI with its default QP solver (HPIPM), replayed OPEN LOOP over the states of our sqp C's
   N1 closed loops (n1_x, n1_diag, n1_path), which also give the optimum at each state. Our rti C
   (float, double) and IPOPT (tol 1e-8) are replayed over the same states. acados is also iterated
   to convergence at every state: its optimum must equal ours.
4. ipopt: the closed-loop IPOPT numbers of bench_nmpc (results/bench_nmpc.json when it exists
   and matches the config; otherwise flown now at N = 20 only).

Everything is timed in one process pinned to one core (the peers' processes inherit the pin).
A peer that cannot be installed or run is reported LOUDLY and in the JSON with its error; the
others still run. Every comparison ends in checks: [ours] (our accuracy against the exact
optimum, our solved fractions, our two NMPC optima agreeing) and [peer] (a peer that ran agrees
with us). The exit status is non-zero when an [ours] check fails or a peer asked for did not run
(the JSON's "failures" says which); a failed [peer] check is printed loudly and kept in the JSON.
Results: results/bench_peers.json.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from quadmpc.codegen.config import load_config
from quadmpc.firmware_sim.bench.linear import record
from quadmpc.firmware_sim.bench.peers.acados import NMPC_HORIZONS, acados_part, ipopt_part, nmpc_ours, nmpc_tables
from quadmpc.firmware_sim.bench.peers.daqp import linear_part
from quadmpc.firmware_sim.bench.peers.scripts import peer_io
from quadmpc.firmware_sim.bench.peers.tinympc import tinympc_part
from quadmpc.firmware_sim.bench.peers.venvs import PeerUnavailable, ensure_venv, loud, venv_record
from quadmpc.firmware_sim.loop.runner import pin_to_one_core
from quadmpc.firmware_sim.paths import cache_dir, results_dir

PARTS = ("linear", "tinympc", "acados", "ipopt")
VENV_PEERS = ("tinympc", "acados")          # the parts run by another tool in its own venv


def peer_status(result: dict, name: str) -> tuple[str, str]:
    """(status, first line of its error or "") of venv peer `name`: "ran", "unavailable" (not
    installed), "failed" (installed, did not run through) or "not run"."""
    info = result["peers"].get(name, {})
    return info.get("status", "not run"), info.get("error", "").split("\n")[0]


def failures(result: dict) -> list[str]:
    """Why the bench fails: every [ours] check that failed and every venv peer asked for (in
    result["parts"]) that did not run."""
    out = [f"[ours] {c['check']}" for c in result["checks"] if c["owner"] == "ours" and not c["ok"]]
    for name in VENV_PEERS:
        status, error = peer_status(result, name)
        if name in result["parts"] and status != "ran":
            out.append(f"peer {name} {status}" + (f": {error}" if error else ""))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="quadmpc bench --parts peers", description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default=",".join(PARTS),
                    help=f"comma-separated subset of {','.join(PARTS)} (tinympc needs linear, which is then run)")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    parts = [s.strip() for s in args.parts.split(",") if s.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        ap.error(f"unknown part(s) {', '.join(unknown)}; allowed: {', '.join(PARTS)}")
    if "tinympc" in parts and "linear" not in parts:
        parts.insert(0, "linear")
    cfg = load_config("osqp")
    from quadmpc.codegen.design import design
    d = design(cfg)
    result = {"config_hash": cfg.hash, "parts": parts, "peers": {}, "checks": []}
    envs = {}
    # peer venvs first, before pinning: pip and TinyMPC's C++ build may use both cores
    for name in VENV_PEERS:
        if name not in parts:
            continue
        t0 = time.perf_counter()
        print(f"peer {name}: venv {cache_dir('peers') / (name + '-venv')} ...", flush=True)
        try:
            envs[name] = ensure_venv(name)
            e = envs[name]
            print(f"peer {name}: " + ("reused (marker matches the pinned versions)" if e["cached"]
                                       else f"installed in {e['install_s']:.0f} s"), flush=True)
        except PeerUnavailable as exc:
            loud(f"PEER {name.upper()} COULD NOT BE INSTALLED: its comparison is NOT in this run", exc)
            result["peers"][name] = {"status": "unavailable", "error": str(exc),
                                     "install_attempt_s": time.perf_counter() - t0}
    result["cpu"] = pin_to_one_core()
    print(result["cpu"])
    lin_ctx = lin_result = None
    if "linear" in parts:
        seq = record(d, "p1_path")
        lin_result, lin_ctx = linear_part(cfg, d, seq)
        result["linear"] = lin_result
        result["checks"] += lin_result.pop("checks")
    if "tinympc" in parts and "tinympc" in envs:
        try:
            tr = tinympc_part(d, lin_ctx, lin_result, envs["tinympc"])
            result["checks"] += tr.pop("checks")
            result["peers"]["tinympc"] = tr
        except PeerUnavailable as exc:
            loud("PEER TINYMPC FAILED TO RUN: its comparison is NOT in this run", exc)
            result["peers"]["tinympc"] = {"status": "failed", "error": str(exc), "venv": venv_record(envs["tinympc"])}
    # the NMPC is the default's (configs/osqp.toml changes the linear MPC's QP solver only), under the
    # default's hash, so that `quadmpc bench --parts nmpc`'s closed loops of it are found
    nmpc_cfg = load_config()
    if "acados" in parts or "ipopt" in parts:
        ipopt = ipopt_part(nmpc_cfg)
        result["ipopt"] = ipopt
        print(f"\nIPOPT closed-loop numbers: {ipopt['source']}")
    if "acados" in parts:
        ours = nmpc_ours(nmpc_cfg, NMPC_HORIZONS)
        acados = None
        if "acados" in envs:
            try:
                ar = acados_part(nmpc_cfg, ours, envs["acados"])
                acados = ar["horizons"]
                result["peers"]["acados"] = {k: v for k, v in ar.items() if k != "horizons"}
            except PeerUnavailable as exc:
                loud("PEER ACADOS FAILED TO RUN: its comparison is NOT in this run", exc)
                result["peers"]["acados"] = {"status": "failed", "error": str(exc), "venv": venv_record(envs["acados"])}
        table, checks = nmpc_tables(ours, acados, result["ipopt"])
        result["nmpc"] = table
        result["checks"] += checks
    elif "ipopt" in parts:
        for N, e in result["ipopt"]["horizons"].items():
            for k, s in e.items():
                print(f"N = {N} {k:<12} median {s['median']:.1f} p99 {s['p99']:.1f} max {s['max']:.1f} us")
    print("\n=== peers ===")
    for name in VENV_PEERS:
        if name in parts:
            status, error = peer_status(result, name)
            extra = ""
            if name in envs:
                e = envs[name]
                extra = ", venv reused" if e["cached"] else f", venv installed in {e['install_s']:.0f} s"
            print(f"{name:<8} {status.upper()}{extra}" + (f": {error}" if error else ""))
    print("\n=== checks ([ours]: a failure fails the bench; [peer]: reported, the exit status ignores it) ===")
    for c in result["checks"]:
        print(f"{'ok  ' if c['ok'] else 'FAIL'} [{c['owner']}] {c['check']}")
    peer_failed = [c for c in result["checks"] if not c["ok"] and c["owner"] == "peer"]
    if peer_failed:
        loud(f"{len(peer_failed)} PEER CHECK(S) FAILED: a peer disagrees with us (see above)",
             "\n".join(c["check"] for c in peer_failed))
    result["failures"] = failures(result)
    result["ok"] = not result["failures"]
    out = args.out or results_dir() / "bench_peers.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(peer_io.plain(result), indent=1, allow_nan=False) + "\n")
    print(f"\nwrote {out}")
    if result["failures"]:
        loud(f"THE PEER BENCH FAILED ({len(result['failures'])}): exit status 1", "\n".join(result["failures"]))
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
