"""Figures: every run directory can be plotted (also a biased run and one that fell back)."""
from conftest import SCENARIOS
from quadmpc.codegen.config import load_config, uniform_caps
from quadmpc.codegen.design import design
from quadmpc.firmware_sim.loop.metrics import compute_metrics
from quadmpc.firmware_sim.loop.runner import run_scenario, write_outputs
from quadmpc.firmware_sim.loop.scenario import load_scenario
from quadmpc.firmware_sim.reference.linear import ReferenceController
from quadmpc.firmware_sim.report.plots import plot_run, plot_terminal_sets


def _fly(d, name, folder):
    run = run_scenario(load_scenario(SCENARIOS / f"{name}.toml"), ReferenceController(d), d.config.plant, d.config.Ts)
    m = compute_metrics(run)
    write_outputs(run, m, folder)
    return m


def test_run_figures(tmp_path, default_design):
    _fly(default_design, "d1_t1_all", tmp_path / "biased")
    names = {p.name for p in plot_run(tmp_path / "biased")}
    assert names == {"response.png", "path.png"}
    assert all((tmp_path / "biased" / n).stat().st_size > 10_000 for n in names)


def test_run_that_fell_back(tmp_path):
    """Cap 2 ADMM iterations (configs/osqp.toml): many solves fail; the status panel shows it and
    nothing raises."""
    d = design(load_config("osqp", overrides=uniform_caps(2)))
    m = _fly(d, "r1_x_pos", tmp_path / "fallback")
    assert m["status_counts"]["max_iter"] > 0
    assert [p.name for p in plot_run(tmp_path / "fallback", tmp_path / "figs")] == ["response.png"]


def test_terminal_set_figures(tmp_path, default_design):
    paths = plot_terminal_sets(default_design, tmp_path)
    assert sorted(p.name for p in paths) == ["xf_x.png", "xf_y.png", "xf_yaw.png", "xf_z.png"]


def test_report_page(tmp_path, default_design, flown_campaign, fly):
    """make report's page: every section present, every image it references exists beside it, and
    a missing benchmark, target or campaign result is shown as missing (not an exception)."""
    import json
    import re
    import shutil

    from quadmpc.firmware_sim.report import page as report

    results = tmp_path / "results"
    shutil.copytree(flown_campaign[1]["pool1"], results / "campaigns" / "t1_nominal_c")
    page = report.build(out=tmp_path / "report", runs_dir=tmp_path / "runs", results=results)
    html = page.read_text()
    for section in ("Scenarios", "Campaigns", "Design (per axis)", "Responses", "Generated C",
                    "Flight-controller target", "Benchmarks"):
        assert f"<h2>{section}" in html
    assert "<tr><td>t1_nominal_c</td><td>c-float</td><td>6</td>" in html
    assert "not run: <code>quadmpc campaign t1_nominal_nmpc --out results/campaigns/t1_nominal_nmpc" in html
    assert "campaigns/t1_nominal_c/tilt_hist.png" in html
    assert "No linear benchmark: run <code>make bench</code>" in html
    images = re.findall(r'<img src="([^"]+)"', html)
    assert len(images) >= 14
    for src in images:
        assert (page.parent / src).stat().st_size > 5_000, src
    assert html.count("<tr><td>") >= 25 + 4          # scenario rows and design rows
    # the scenario table shows the metrics of the runs the page flew: settling times, final z
    # error, tilt, rotor range and solves of each row against that run's metrics.json
    rows = re.findall(r"<tr><td>(\w+)</td><td>([^<]+)</td>((?:<td>[^<]*</td>\s*){13})</tr>", html)
    assert len(rows) == 19 + 2 * 3, len(rows)
    for name, controller, cells in rows:
        kind = "c" if controller.startswith("linear") else "nmpc"
        m = json.loads((tmp_path / "runs" / kind / name / "metrics.json").read_text())
        shown = re.findall(r"<td>([^<]*)</td>", cells)
        st = m["settling_time_s"]
        expected = [("–" if st[a] is None else f"{st[a]:.2f}") for a in ("x", "y", "z", "yaw")]
        expected += [f"{m['final_error']['z'] * 1000:.2f}", f"{m['max_abs_roll_rad']:.4f}",
                     f"{m['max_abs_pitch_rad']:.4f}", f"{m['rotor_min']:.4f}", f"{m['rotor_max']:.4f}",
                     str(4 * m["steps"] - m["status_counts"]["solved"])]
        assert shown[:10] == expected, (name, shown, expected)
    # the linear rows are the runs the tests fly (tests/test_scenarios.py checks those against SPEC)
    for name in ("t1_all", "p1_path", "d1_t1_z"):
        m = json.loads((tmp_path / "runs" / "c" / name / "metrics.json").read_text())
        assert m["settling_time_s"] == fly("c-float", name)[1]["settling_time_s"]
    # the design table: Xf facets and QP sizes of the design
    for a, ax in default_design.axes.items():
        assert f"<td>{ax.Xf.rows_after}</td><td>{ax.Xf.rows_before}</td>" in html
        assert f"{ax.qp.nz} × {ax.qp.nc}" in html
