"""The Markdown tables of the README and docs/, each printed from the results file its measurement
wrote (nothing is measured again), so refreshing a table is running one command:

    quadmpc demo --table              SIL: results/demo/<scenario>/metrics.json (quadmpc demo prints it too)
    quadmpc campaign-table [--kind K] campaigns: results/campaigns/<name>/summary.json
    quadmpc bench --table [--parts P] results/bench_linear.json, bench_nmpc.json, bench_qp.json, bench_peers.json,
                                      bench_osqp.json
    quadmpc target --table [--parts P] results/target.json

A results file that is missing gives a line with the command that writes it instead of a table.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from quadmpc.codegen.config import AXES


def markdown(header: list[str], rows: list[list]) -> str:
    """The one table formatter: a header row, the separator, one line per row of cells."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(str(c) for c in row) + " |" for row in rows])


def num(v) -> str:
    """Three significant digits, no exponent below 1e6 (0.28, 26.3, 1149); – for a missing value."""
    if v is None:
        return "–"
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"


def fixed3(v) -> str:
    return "–" if v is None else f"{v:.3f}"


def triple(s: dict, fmt=num, keys=("median", "p99", "max")) -> str:
    return " / ".join(fmt(s[k]) for k in keys)


def times(s: dict, keys=("median", "p99", "max")) -> str:
    """Times given in µs, in ms when the median is a millisecond or more."""
    if s[keys[0]] is not None and s[keys[0]] >= 1000:
        return triple({k: s[k] / 1000 for k in keys}, keys=keys) + " ms"
    return triple(s, keys=keys) + " µs"


def count(v: float) -> str:
    """An instruction count: 87 k, 1.45 M."""
    return f"{v / 1e6:.3g} M" if v >= 1e6 else f"{v / 1e3:.3g} k"


def kilobytes(b: int) -> str:
    return f"{b / 1024:.1f} kB"


def read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def not_run(path: Path, command: str) -> str:
    return f"{os.path.relpath(path)}: not run: `{command}`"


# --- in the loop: quadmpc sil, quadmpc demo ---

SIL_HEADER = ["scenario", "settling x / y / z / yaw (s)", "final z error (mm)", "max roll / pitch (rad)",
              "rotors min / max", "step median / p99 / max (µs)", "axis solves not solved"]


def sil_row(name: str, m: dict) -> list:
    settle = " / ".join("–" if v is None else f"{v:.1f}" for v in m["settling_time_s"].values())
    # the C clock when there is one (no Python call overhead), else the wall time around the call
    step = m["solve_time_c_us"] or m["solve_time_us"]
    unsolved = sum(v for k, v in m["status_counts"].items() if k != "solved")
    return [name, settle, f"{m['final_error']['z'] * 1e3:.2f}",
            f"{m['max_abs_roll_rad']:.4f} / {m['max_abs_pitch_rad']:.4f}",
            f"{m['rotor_min']:.4f} / {m['rotor_max']:.4f}", triple(step), unsolved]


def sil_table(runs: list[tuple[str, dict]]) -> str:
    """[(scenario, metrics.json)] as a table; metrics None: the scenario has no run yet."""
    return markdown(SIL_HEADER, [sil_row(name, m) if m is not None else [name, "not run"] + [""] * 5
                                 for name, m in runs])


def read_runs(folder: Path, scenarios) -> list[tuple[str, dict | None]]:
    return [(name, read_json(Path(folder) / name / "metrics.json")) for name in scenarios]


# --- campaigns: quadmpc campaign-table ---

CAMPAIGN_HEADER = ["campaign", "controller", "runs", "held up", "tilt p50 / p99 / max (rad)",
                   "final error p50 / p99 / max (m)", "unsolved", "steps with a fallback",
                   "failed by (tilt, final error, unsolved, rotor, NaN)"]


def campaign_table(summaries: dict, folder: str | Path) -> str:
    """{name: summary.json or None} as a table; a missing one with the command that makes it."""
    rows = []
    for name, s in summaries.items():
        if s is None:
            rows.append([name, f"not run: `quadmpc campaign {name} --out {Path(folder) / name}`"] + [""] * 7)
            continue
        f = s["failed_by"]
        rows.append([name, s["controller"], s["runs"], f"{100 * s['success_rate']:.1f} %",
                     triple(s["tilt_rad"], fixed3, ("p50", "p99", "max")),
                     triple(s["final_error_m"], fixed3, ("p50", "p99", "max")),
                     f"{100 * s['unsolved_fraction']:.2f} %", f"{100 * s['fallback_fraction']:.1f} %",
                     f"{f['tilt']}, {f['final_error']}, {f['unsolved']}, {f['rotor']}, {f['finite']}"])
    return markdown(CAMPAIGN_HEADER, rows)


# --- quadmpc bench ---

def linear_tables(r: dict) -> str:
    """bench_linear.json: the full step of each controller, then the OSQP settings study."""
    steps = []
    for name, e in r["full_step"].items():
        clock = num(e["c_clock_us"]["median"]) if "c_clock_us" in e else "–"
        steps.append([name, triple(e["wall_us"]), clock, f"{e['speedup_vs_python']:.1f}×",
                      f"{e['all_axes_solved_fraction']:.3f}"])
    study = [[row["setting"], triple(row["iterations"], lambda v: f"{v:.0f}"), f"{row['solved_fraction']:.3f}",
              f"{row['error_p95']:.1e} / {row['error_max']:.1e}", f"{row['max_tilt_rad']:.5f}"]
             for row in r["settings_study"]]
    return (f"The linear MPC's full step on {r['scenario']} ({r['steps']} steps, the same states for every "
            f"controller):\n\n"
            + markdown(["controller", "wall median / p99 / max (µs)", "C clock median (µs)", "vs Python (wall median)",
                        "steps with every axis solved"], steps)
            + "\n\nOSQP settings study (the Python controller with one setting changed, closed loop; error: the "
              "applied input against the exact optimum):\n\n"
            + markdown(["setting changed", "iterations med / p99 / max", "solved", "error p95 / max",
                        "max tilt (rad)"], study))


NMPC_CONTROLLERS = ("rti-float", "rti-double", "sqp-double", "ipopt-1e-8", "ipopt-1e-3")


def nmpc_table(r: dict) -> str:
    """bench_nmpc.json: per horizon, each NMPC's time per closed-loop step."""
    rows = [[N] + [times(e[c]["time_us"]) for c in NMPC_CONTROLLERS]
            + [f"{e['ratios']['ipopt-1e-8/rti-float median']:.0f}×"] for N, e in r["horizons"].items()]
    return (f"The NMPC's time per step, closed loop on {', '.join(r['scenarios'])} (median / p99 / max):\n\n"
            + markdown(["N", "rti C float", "rti C double", "sqp C", "IPOPT (tol 1e-8)", "IPOPT (tol 1e-3)",
                        "IPOPT 1e-8 / rti C float (median)"], rows))


QP_SOLVERS = ("active_set_c_float", "active_set_c_double", "osqp_c_float", "daqp", "daqp_call", "osqp_python")


def qp_table(table: dict) -> str:
    """bench_qp.json: per axis and solver, the solve's time, iterations and error."""
    def cell(s):
        e = s["max_abs_error"]
        err = "–" if e is None else "0" if e == 0 else f"{e:.0e}"
        return f"{num(s['median_us'])} / {num(s['p99_us'])}, {s['iterations_max']}, {err}"
    rows = [[a] + [cell(table[a][s]) for s in QP_SOLVERS]
            + [f"{table[a]['active_set_c_float']['median_us'] / table[a]['daqp']['median_us']:.2f}×"]
            for a in AXES if a in table]
    return ("The axis QPs of P1, R1 and T1, every solver warm-started from its own last solution: median / p99 µs "
            "of the solve, the largest iteration count, the largest error against the exact optimum:\n\n"
            + markdown(["axis", "active set C float", "active set C double", "OSQP C float", "DAQP (own time)",
                        "DAQP (Python call)", "osqp-python", "active set C float / DAQP (median)"], rows))


ACADOS = "acados SQP-RTI: time_tot (acados clock)"
OURS_RTI = "ours rti C float (C clock)"
IPOPT_CLOSED = "IPOPT closed loop: ipopt-1e-8"


def peers_table(r: dict) -> str:
    """bench_peers.json: the NMPC against acados (and IPOPT) per horizon."""
    rows = []
    for N, e in r.get("nmpc", {}).items():
        t = {label: row["time_us"] for label, row in e["rows"].items() if "time_us" in row}
        ratio = f"{t[ACADOS]['median'] / t[OURS_RTI]['median']:.1f}×" if ACADOS in t else "–"
        rows.append([N, times(t[ACADOS]) if ACADOS in t else r["peers"].get("acados", {}).get("status", "not run"),
                     times(t[OURS_RTI]), ratio, times(t[IPOPT_CLOSED], ("median",)) if IPOPT_CLOSED in t else "–"])
    return ("The NMPC against acados, open-loop replay of the N1 states (median / p99 / max):\n\n"
            + markdown(["N", "acados SQP-RTI + HPIPM (time_tot)", "our rti C float", "acados / ours (median)",
                        "IPOPT tol 1e-8, closed loop (median)"], rows))


def osqp_table(rows: list) -> str:
    """bench_osqp.json: per OSQP setting, the nominal T1 and P1 campaigns flown with it."""
    def cell(e):
        it = e["iterations_max"]
        return (f"{100 * e['held_up']:.1f} %, {100 * e['unsolved_fraction']:.2f} %, "
                f"{it['x']} / {it['y']} / {it['z']} / {it['yaw']}")
    names = list(rows[0])[1:] if rows else []
    body = [[r["setting"]] + [cell(r[n]) for n in names] for r in rows]
    runs = rows[0][names[0]]["runs"] if rows else 0
    return (f"OSQP settings in SPEC §7's nominal campaigns ({runs} runs each, the generated C in float): held up, "
            "unsolved axis solves, the largest iteration count on x / y / z / yaw:\n\n"
            + markdown(["setting"] + names, body))


BENCH_TABLES = {"linear": ("bench_linear.json", linear_tables), "nmpc": ("bench_nmpc.json", nmpc_table),
                "qp": ("bench_qp.json", qp_table), "peers": ("bench_peers.json", peers_table),
                "osqp": ("bench_osqp.json", osqp_table)}


def bench_tables(results: Path, parts) -> str:
    """The tables of the bench's parts (certify has none) from their files in results/."""
    out = []
    for part in parts:
        if part in BENCH_TABLES:
            name, table = BENCH_TABLES[part]
            r = read_json(results / name)
            out.append(not_run(results / name, f"quadmpc bench --parts {part}") if r is None else table(r))
    return "\n\n".join(out)


# --- quadmpc target ---

def _target_row(part: str, r: dict) -> list:
    """(config, instructions per step, every solve at its cap, PIL vs host float max |du|) of a part."""
    if part == "linear_osqp":
        return ["configs/osqp.toml", r["iterations"]["every_axis_at_default_cap_max"],
                max(p["max_abs_du"] for p in r["parity_vs_host_float"].values())]
    if part == "nmpc":
        return [f"configs/default.toml, N = {r['N']}", r["iteration_cost"]["every_step_at_default_cap_max"],
                max(s["parity_vs_host_float"]["max_abs_du"] for s in r["scenarios"].values())]
    if part == "nmpc_50":
        return [f"{r['config']}, N = {r['N']}", r["every_step_at_cap"]["max"],
                max(s["parity_vs_host_float"]["max_abs_du"] for s in r["scenarios"].values())]
    return [r["config"], r["every_axis_at_cap"], r["parity_vs_host_float"]["max_abs_du"]]


def target_table(results: dict, parts) -> str:
    """target.json: per part, instructions per step, the worst case, footprint, PIL parity."""
    rows = []
    for part in parts:
        r = results.get(part)
        if r is None:
            rows.append([part, f"not run: `quadmpc target --parts {part}`"] + [""] * 5)
            continue
        if not r.get("links", True):
            over = ", ".join(f"{region} by {kilobytes(b)}" for region, b in r["overflow_bytes"].items())
            rows.append([part, r["config"], "does not link", "", f"overflows {over}", "", ""])
            continue
        config, at_cap, du = _target_row(part, r)
        ins = r["instructions_per_step"]
        rows.append([part, config, f"{count(ins['median'])} / {count(ins['max'])}", count(at_cap),
                     kilobytes(r["flash_bytes"]), kilobytes(r["ram_bytes"]), "0" if du == 0 else f"{du:.1e}"])
    budget = next((results[p] for p in parts if "ram_budget_bytes" in results.get(p, {})),
                  next((r for r in results.values() if "ram_budget_bytes" in r), None))
    title = ("" if budget is None else f"The Cortex-M4F in QEMU, float builds; the [target] budget: "
             f"{count(budget['budget'])} instructions per step, {kilobytes(budget['ram_budget_bytes'])} of RAM:\n\n")
    return title + markdown(["part", "config", "instructions per step median / max", "every solve at its cap",
                             "flash", "RAM", "PIL vs host float (max Δu)"], rows)
