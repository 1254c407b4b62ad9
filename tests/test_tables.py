"""The tables of the README and docs/ are printed by commands (issue 24): every Markdown table there
but the commands table follows a line naming the command that prints it ("printed by `quadmpc
...`"), and its header row is one that command prints, here from results files of the shapes the
commands write (recorded below; the numbers are those of the runs the README shows). A changed
README and a changed command both fail it."""
import json
import re
import shlex

import pytest
from conftest import ROOT
from quadmpc.firmware_sim.cli import main

DOCUMENTS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
COMMANDS_HEADER = "| command | what |"
PRINTED_BY = re.compile(r"printed by `(quadmpc [^`]+)`", re.IGNORECASE)
# one table per area in the README (issue 24): SIL, campaigns, QP speed, NMPC against acados, the target
README_TABLES = {"quadmpc demo --table", "quadmpc campaign-table --kind c", "quadmpc bench --table --parts qp",
                 "quadmpc bench --table --parts peers", "quadmpc target --table"}

STATS = {"median": 40.0, "p99": 1778.0, "max": 2437.0}
METRICS = {"settling_time_s": {"x": 5.4, "y": 0.0, "z": 0.0, "yaw": None}, "final_error": {"x": 0.0, "y": 0.0,
           "z": 3e-5, "yaw": 0.0}, "max_abs_roll_rad": 0.0, "max_abs_pitch_rad": 0.0324, "rotor_min": 0.4674,
           "rotor_max": 0.9341, "solve_time_c_us": STATS, "solve_time_us": STATS,
           "status_counts": {"solved": 199, "max_iter": 1}}
SUMMARY = {"controller": "c-float", "runs": 1000, "success_rate": 0.995,
           "tilt_rad": {"p50": 0.036, "p99": 0.041, "max": 0.043},
           "final_error_m": {"p50": 0.033, "p99": 0.092, "max": 0.113}, "unsolved_fraction": 0.0,
           "fallback_fraction": 0.0, "failed_by": {"tilt": 0, "final_error": 5, "unsolved": 0, "rotor": 0, "finite": 0}}


def _qp(median, p99, iterations, error):
    return {"median_us": median, "p99_us": p99, "max_us": 2 * p99, "iterations_max": iterations, "max_abs_error": error}


BENCH_QP = {"x": {"active_set_c_float": _qp(3.07, 23.5, 15, 1e-7), "active_set_c_double": _qp(3.03, 19.4, 15, 3e-15),
                  "osqp_c_float": _qp(12.0, 837, 200, 1e-2), "daqp": _qp(1.79, 28.9, 31, 2e-15),
                  "daqp_call": _qp(13.4, 54, 31, 2e-15), "osqp_python": _qp(30.4, 652, 200, None)}}
BENCH_LINEAR = {"scenario": "p1_path", "steps": 200, "full_step": {
    "python": {"wall_us": {"median": 329, "p99": 1149, "max": 1614}, "speedup_vs_python": 1.0,
               "all_axes_solved_fraction": 0.995},
    "c_float": {"wall_us": {"median": 39.5, "p99": 814, "max": 1852}, "c_clock_us": {"median": 29.4, "p99": 0, "max": 0},
                "speedup_vs_python": 8.33, "all_axes_solved_fraction": 0.995}},
    "settings_study": [{"setting": "default", "iterations": {"median": 1, "p99": 33, "max": 199}, "solved_fraction": 0.997,
                        "error_p95": 2.9e-4, "error_max": 3.0e-3, "max_tilt_rad": 0.03336}]}

BENCH_OSQP = [{"setting": "configs/flight_osqp.toml", **{c: {"runs": 200, "held_up": h, "unsolved_fraction": 0.0,
               "iterations_max": {"x": 10, "y": 5, "z": 10, "yaw": 2}, "caps": {}}
               for c, h in (("t1_nominal_c", 0.985), ("p1_nominal_c", 0.99))}}]


def _nmpc(median, p99, mx):
    return {"time_us": {"median": median, "p99": p99, "max": mx}}


BENCH_NMPC = {"scenarios": ["n1_x", "n1_diag", "n1_path"], "horizons": {"50": {
    "rti-float": _nmpc(72, 123, 156), "rti-double": _nmpc(75, 143, 179), "sqp-double": _nmpc(4200, 16000, 30000),
    "ipopt-1e-8": _nmpc(8100, 30000, 44000), "ipopt-1e-3": _nmpc(6100, 23000, 39000),
    "ratios": {"ipopt-1e-8/rti-float median": 112.5}}}}
BENCH_PEERS = {"peers": {}, "nmpc": {
    N: {"rows": {"acados SQP-RTI: time_tot (acados clock)": _nmpc(*acados), "ours rti C float (C clock)": _nmpc(*ours),
                 "IPOPT closed loop: ipopt-1e-8": _nmpc(ipopt, 0, 0), "acados iterated to convergence": {}}}
    for N, acados, ours, ipopt in (("20", (140, 298, 367), (30, 64, 165), 4100),
                                   ("50", (402, 823, 994), (69, 152, 286), 8100))}}


def _footprint(flash_kb, ram_kb):
    return {"flash_bytes": round(flash_kb * 1024), "ram_bytes": round(ram_kb * 1024)}


def _active_set(config, median, mx, at_cap, flash_kb, ram_kb):
    return dict(_footprint(flash_kb, ram_kb), config=config, budget=1.68e6, ram_budget_bytes=65536,
                instructions_per_step={"median": median, "max": mx}, every_axis_at_cap=at_cap,
                parity_vs_host_float={"max_abs_du": 0.0})


TARGET = {
    "linear": _active_set("configs/default.toml", 87e3, 430e3, 1.45e6, 286, 19.5),
    "linear_osqp": dict(_footprint(126.4, 28.7), budget=1.68e6, ram_budget_bytes=65536,
                        instructions_per_step={"median": 369e3, "max": 21.3e6},
                        iterations={"every_axis_at_default_cap_max": 54.5e6},
                        parity_vs_host_float={"p1_path": {"max_abs_du": 0.0}, "d1_path": {"max_abs_du": 0.0}}),
    "nmpc": dict(_footprint(25.5, 24.2), N=20, budget=1.68e6, instructions_per_step={"median": 577e3, "max": 1.34e6},
                 iteration_cost={"every_step_at_default_cap_max": 3.9e6},
                 scenarios={"n1_x": {"parity_vs_host_float": {"max_abs_du": 3.6e-7}}}),
    "nmpc_50": dict(_footprint(40.4, 55.4), config="configs/nmpc_target.toml", N=50, budget=1.68e6,
                    instructions_per_step={"median": 968e3, "max": 1.58e6}, every_step_at_cap={"max": 1.66e6},
                    scenarios={"n1_diag": {"parity_vs_host_float": {"max_abs_du": 7.2e-7}}}),
    "linear_active_set_10hz": _active_set("configs/flight_10hz.toml", 94e3, 160e3, 1.42e6, 456, 20.5),
    "linear_active_set_x500": _active_set("configs/x500.toml", 114e3, 310e3, 1.08e6, 953, 24.3),
    "linear_active_set_crazyflie": _active_set("configs/crazyflie.toml", 295e3, 1.38e6, 5.57e6, 736.8, 29.9)}

RESULTS = {"demo/t1_x/metrics.json": METRICS, "demo_crazyflie/t1_x/metrics.json": METRICS,
           "demo_x500/t1_x/metrics.json": METRICS, "campaigns/t1_nominal_c/summary.json": SUMMARY,
           "campaigns/t1_gust_c10hz/summary.json": SUMMARY, "campaigns/t1_gust_osqp/summary.json": SUMMARY, "campaigns/t1_gust_osqp_host/summary.json": SUMMARY, "campaigns/t1_gust_nmpc/summary.json": SUMMARY,
           "campaigns/t1_nominal_mujoco/summary.json": SUMMARY, "campaigns/t1_nominal_mujoco_nmpc/summary.json": SUMMARY, "campaigns/t1_nominal_crazyflie/summary.json": SUMMARY,
           "campaigns/t1_nominal_x500/summary.json": SUMMARY,
           "bench_qp.json": BENCH_QP, "bench_linear.json": BENCH_LINEAR, "bench_nmpc.json": BENCH_NMPC,
           "bench_peers.json": BENCH_PEERS, "bench_osqp.json": BENCH_OSQP, "target.json": TARGET}

# a row each command prints from the results above: the table is built from the data
DEMO_ROW = "| t1_x | 5.4 / 0.0 / 0.0 / – | 0.03 | 0.0000 / 0.0324 | 0.4674 / 0.9341 | 40 / 1778 / 2437 | 1 |"
ROWS = {
    "quadmpc demo --table": DEMO_ROW,
    "quadmpc demo --table --out results/demo_crazyflie": DEMO_ROW,
    "quadmpc demo --table --out results/demo_x500": DEMO_ROW,
    "quadmpc target --table --config crazyflie": "| linear_active_set_crazyflie | configs/crazyflie.toml | 295 k / "
                                                 "1.38 M | 5.57 M | 736.8 kB | 29.9 kB | 0 |",
    "quadmpc target --table --config x500": "| linear_active_set_x500 | configs/x500.toml | 114 k / 310 k | 1.08 M | "
                                            "953.0 kB | 24.3 kB | 0 |",
    "quadmpc campaign-table --kind c": "| t1_nominal_c | c-float | 1000 | 99.5 % | 0.036 / 0.041 / 0.043 | "
                                       "0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc campaign-table --kind c10hz": "| t1_gust_c10hz | c-float | 1000 | 99.5 % | 0.036 / 0.041 / 0.043 | "
                                           "0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc campaign-table --kind osqp": "| t1_gust_osqp | c-float | 1000 | 99.5 % | 0.036 / 0.041 / 0.043 | "
                                          "0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc campaign-table --kind osqp_host": "| t1_gust_osqp_host | c-float | 1000 | 99.5 % | 0.036 / 0.041 / "
                                               "0.043 | 0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc campaign-table --kind nmpc": "| t1_gust_nmpc | c-float | 1000 | 99.5 % | 0.036 / 0.041 / 0.043 | "
                                          "0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc campaign-table --kind mujoco": "| t1_nominal_mujoco | c-float | 1000 | 99.5 % | 0.036 / 0.041 / 0.043 | "
                                            "0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc campaign-table --kind mujoco_nmpc": "| t1_nominal_mujoco_nmpc | c-float | 1000 | 99.5 % | 0.036 / 0.041 / "
                                                 "0.043 | 0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc campaign-table --kind crazyflie": "| t1_nominal_crazyflie | c-float | 1000 | 99.5 % | 0.036 / 0.041 / "
                                               "0.043 | 0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc campaign-table --kind x500": "| t1_nominal_x500 | c-float | 1000 | 99.5 % | 0.036 / 0.041 / 0.043 | "
                                          "0.033 / 0.092 / 0.113 | 0.00 % | 0.0 % | 0, 5, 0, 0, 0 |",
    "quadmpc bench --table --parts qp": "| x | 3.07 / 23.5, 15, 1e-07 | 3.03 / 19.4, 15, 3e-15 | 12 / 837, 200, 1e-02 | "
                                        "1.79 / 28.9, 31, 2e-15 | 13.4 / 54, 31, 2e-15 | 30.4 / 652, 200, – | 1.72× |",
    "quadmpc bench --table --parts osqp": "| configs/flight_osqp.toml | 98.5 %, 0.00 %, 10 / 5 / 10 / 2 | "
                                          "99.0 %, 0.00 %, 10 / 5 / 10 / 2 |",
    "quadmpc bench --table --parts linear": "| c_float | 39.5 / 814 / 1852 | 29.4 | 8.3× | 0.995 |",
    "quadmpc bench --table --parts nmpc": "| 50 | 72 / 123 / 156 µs | 75 / 143 / 179 µs | 4.2 / 16 / 30 ms | "
                                          "8.1 / 30 / 44 ms | 6.1 / 23 / 39 ms | 112× |",
    "quadmpc bench --table --parts peers": "| 50 | 402 / 823 / 994 µs | 69 / 152 / 286 µs | 5.8× | 8.1 ms |",
    "quadmpc target --table": "| nmpc | configs/default.toml, N = 20 | 577 k / 1.34 M | 3.9 M | 25.5 kB | 24.2 kB | 3.6e-07 |",
    "quadmpc target --table --parts nmpc_50": "| nmpc_50 | configs/nmpc_target.toml, N = 50 | 968 k / 1.58 M | 1.66 M | "
                                              "40.4 kB | 55.4 kB | 7.2e-07 |",
}


def documented_tables() -> list[tuple[str, str | None, str]]:
    """(document, the command named by "printed by" in the paragraph just before the table or None,
    header row) for every Markdown table of the README and docs/."""
    tables = []
    for path in DOCUMENTS:
        before = ""
        for block in re.split(r"\n\s*\n", path.read_text()):
            if block.startswith("|"):
                found = PRINTED_BY.search(before)
                tables.append((path.name, found.group(1) if found else None, block.splitlines()[0]))
            before = " ".join(block.split())
    return tables


def printed_headers(command: str, results, monkeypatch, capsys) -> tuple[list[str], str]:
    """The header rows (a line followed by a separator) and the output of `command` run in a folder
    whose results/ holds the recorded files."""
    for rel, data in RESULTS.items():
        path = results / "results" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data))
    monkeypatch.chdir(results)
    assert main(shlex.split(command)[1:]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    return [a for a, b in zip(lines, lines[1:]) if b.startswith("|---")], out


def test_every_table_is_printed_by_a_command():
    """No hand-made table: each one names its command, the README one per area."""
    tables = documented_tables()
    assert [t for t in tables if t[1] is None and t[2] != COMMANDS_HEADER] == []
    assert README_TABLES <= {command for doc, command, _ in tables if doc == "README.md"}


@pytest.mark.parametrize("command", sorted({t[1] for t in documented_tables() if t[1]} | set(ROWS)))
def test_a_documented_table_has_the_columns_its_command_prints(command, tmp_path, monkeypatch, capsys):
    assert command in ROWS, f"{command}: give it a recorded row in ROWS"
    headers, out = printed_headers(command, tmp_path, monkeypatch, capsys)
    for doc, cmd, header in documented_tables():
        if cmd == command:
            assert header in headers, (doc, header, headers)
    assert ROWS[command] in out.splitlines(), out


def test_a_missing_results_file_names_the_command_that_writes_it(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "--table", "--parts", "qp,nmpc"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "results/bench_qp.json: not run: `quadmpc bench --parts qp`", "",
        "results/bench_nmpc.json: not run: `quadmpc bench --parts nmpc`"]
    assert main(["target", "--table", "--parts", "nmpc"]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == "| nmpc | not run: `quadmpc target --parts nmpc` |  |  |  |  |  |"
