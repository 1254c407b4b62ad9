"""The `quadmpc` command: the contract later stages build on (files, keys, clear errors)."""
import json
import re

import numpy as np
import pytest
from conftest import ROOT, SCENARIOS
from quadmpc.firmware_sim.cli import main
from quadmpc.firmware_sim.loop.runner import CSV_HEADER

DESIGN_KEYS = {"A", "B", "C", "Q", "R", "N", "K", "P", "input_box", "state_constraints", "Xf"}


def test_design_json(tmp_path, capsys):
    """design.json: per axis the SPEC matrices as nested lists, the LQR law u = K x, boxes, Xf with
    its statistics; written in well under a minute."""
    assert main(["design", "--out", str(tmp_path)]) == 0
    d = json.loads((tmp_path / "design.json").read_text())
    assert set(d["axes"]) == {"x", "y", "z", "yaw"}
    for a, ax in d["axes"].items():
        assert DESIGN_KEYS <= set(ax)
        n = len(ax["A"])
        assert np.array(ax["A"]).shape == (n, n) and np.array(ax["K"]).shape == (1, n)
        assert set(ax["input_box"]) == {"lo", "hi"} and ax["input_box"]["lo"] < 0 < ax["input_box"]["hi"]
        assert set(ax["Xf"]) >= {"H", "h", "stats"} and len(ax["Xf"]["H"]) == len(ax["Xf"]["h"])
        assert set(ax["Xf"]["stats"]) == {"iterations", "rows_before", "rows_after", "lp_count"}
    assert d["axes"]["x"]["state_constraints"]["h"] == [0.035, 0.035]
    assert d["axes"]["z"]["state_constraints"] == {"H": [], "h": []}
    assert "Xf rows" in capsys.readouterr().out


def test_noise_budget_prints_every_axis_and_multiple(capsys):
    """One line per axis and noise multiple, with each state's sigma beside its bound, and under it
    the output's variance by sensor; a multiple that is not a number >= 0 is refused with the
    option named."""
    assert main(["noise-budget", "--config", "flight", "--multiples", "1,10"]) == 0
    out = capsys.readouterr().out.splitlines()[1:]
    lines = out[0::2]
    assert [line.split()[:2] for line in lines] == [[a, m] for a in ("x", "y", "z", "yaw") for m in ("1x,", "10x,")]
    assert out[3].strip() == "px's variance by sensor: wy 35 %, pitch 46 %, vx 16 %, px 2 %"
    assert "noise level 3's gain (8x)" in lines[1] and "roll 0.0323 (0.0104) rad [bound 0.035, in the QP 0.0324]" in lines[3]
    for bad in ("1,abc", "-1", "inf"):
        assert main(["noise-budget", "--multiples", bad]) == 2
        assert "--multiples" in capsys.readouterr().err


def test_target_refuses_an_unknown_part_by_name(capsys):
    """A part make target does not measure is refused with the allowed ones, before any build."""
    assert main(["target", "--parts", "linear,flash"]) == 2
    err = capsys.readouterr().err
    assert "--parts 'linear,flash': unknown flash" in err and "linear_active_set" in err


@pytest.mark.parametrize("controller", ["python", "c"])
def test_sil_writes_metrics_and_trajectory(tmp_path, controller, default_design):
    out = tmp_path / controller
    assert main(["sil", str(SCENARIOS / "t1_z.toml"), "--controller", controller, "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("settling_time_s", "final_error", "max_abs_roll_rad", "max_abs_pitch_rad", "rotor_min",
                "rotor_max", "solve_time_us", "status_counts", "steps"):
        assert key in m
    lines = (out / "trajectory.csv").read_text().splitlines()
    assert lines[0].replace(" ", "") == CSV_HEADER.replace(" ", "")
    assert len(lines) == 1 + m["steps"] == 51
    if controller == "c":
        assert m["solve_time_c_us"]["median"] > 0


def test_config_show_and_errors(tmp_path, capsys):
    assert main(["config", "--show"]) == 0
    shown = capsys.readouterr().out
    assert "[axes.x]" in shown and "N = 20" in shown
    bad = tmp_path / "bad.toml"
    bad.write_text("[axes.z]\nR = -1.0\n")
    assert main(["config", "--config", str(bad)]) == 2
    assert "axes.z.R" in capsys.readouterr().err


def test_bad_scenario_is_named(tmp_path, capsys):
    sc = tmp_path / "s.toml"
    sc.write_text('name = "x"\nduration_s = 5.0\n[reference]\nkind = "spiral"\n')
    assert main(["sil", str(sc), "--controller", "python", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "kind" in err and "mpc_path" in err


SHORT = 'name = "short"\nduration_s = 2.0\n[reference]\nkind = "constant"\npx = -0.5\nyaw_deg = 10.0\n'


@pytest.mark.parametrize("controller", ["nmpc", "nmpc-sqp", "nmpc-ipopt"])
def test_sil_flies_the_nmpc(tmp_path, controller):
    """`quadmpc sil --controller nmpc|nmpc-sqp|nmpc-ipopt` on a short scenario with a short horizon
    (config [nmpc] N = 5): every step solved, the commands finite and inside the rotor limits,
    and the quad moving towards px = -0.5."""
    sc, cfg, out = tmp_path / "short.toml", tmp_path / "n5.toml", tmp_path / "out"
    sc.write_text(SHORT)
    cfg.write_text("[nmpc]\nN = 5\n")
    assert main(["sil", str(sc), "--controller", controller, "--config", str(cfg), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["steps"] == 10 and m["status_counts"]["solved"] == 40
    assert m["controller"] == ("nmpc-float" if controller == "nmpc" else controller)
    data = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    u = data[:, 17:21]
    assert np.isfinite(u).all() and (u >= 0.0).all() and (u <= 1.5).all()
    assert data[-1, 10] < -0.05


@pytest.mark.target
def test_sil_flies_the_target(tmp_path):
    """`quadmpc sil --controller pil`: the generated C on the emulated Cortex-M4F flies a short
    scenario; its step time is the instruction count at 168 MHz; every step solved."""
    sc, out = tmp_path / "short.toml", tmp_path / "out"
    sc.write_text(SHORT)
    assert main(["sil", str(sc), "--controller", "pil", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["controller"] == "pil-float" and m["status_counts"]["solved"] == 4 * m["steps"] == 40
    assert m["solve_time_c_us"]["median"] > 0
    assert 0.0 < m["rotor_min"] and m["rotor_max"] < 1.5


def test_demo_prints_and_writes_the_runs_the_tests_fly(tmp_path, capsys, fly):
    """`quadmpc demo` (the generated C, float) flies R1, T1, P1 and D1, writes each run and prints
    one table row per scenario; its numbers are those of the same scenarios flown by the tests'
    fixture (tests/test_scenarios.py checks them against SPEC)."""
    from quadmpc.firmware_sim.loop.scenario import DEMO_SCENARIOS
    assert main(["demo", "--out", str(tmp_path)]) == 0
    table = capsys.readouterr().out
    for name in DEMO_SCENARIOS:
        m = json.loads((tmp_path / name / "metrics.json").read_text())
        _, ref = fly("c-float", name)
        assert m["settling_time_s"] == ref["settling_time_s"] and m["final_error"] == pytest.approx(ref["final_error"])
        assert m["controller"] == "c-float" and m["steps"] == ref["steps"]
        row = next(line for line in table.splitlines() if line.startswith(f"| {name} |"))
        settle = " / ".join(f"{v:.1f}" if v is not None else "–" for v in ref["settling_time_s"].values())
        assert row.split(" | ")[1] == settle, (row, settle)
    assert main(["demo", "--out", str(tmp_path), "--table"]) == 0
    assert capsys.readouterr().out.splitlines() == [line for line in table.splitlines() if line.startswith("|")]


def test_the_readme_lists_every_command(capsys):
    """The README's commands table has a row for every verb of `quadmpc`."""
    with pytest.raises(SystemExit):
        main(["--help"])
    verbs = set(re.search(r"\{([a-z,-]+)\}", capsys.readouterr().out).group(1).split(","))
    table = (ROOT / "README.md").read_text().split("| command | what |")[1].split("\n\n")[0]
    assert {v for v in verbs if f"| `quadmpc {v}" not in table} == set()
