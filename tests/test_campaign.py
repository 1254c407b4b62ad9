"""Campaigns: the files of SPEC §7, draws reproducible from (seed, run index) alone, the success rule,
and one summary whichever executes them: a local pool of one or two processes, or Dask on loopback."""
import json
import math
import os
import re
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
from quadmpc.codegen.config import load_config
from quadmpc.codegen.model import body_inertia
from quadmpc.codegen.resources import CAMPAIGNS
from quadmpc.firmware_sim.cli import main
from quadmpc.firmware_sim.loop.campaign import (
    CAMPAIGN_KINDS,
    NOMINAL_ONLY,
    SPEC_CAMPAIGNS,
    CampaignError,
    Success,
    Uniform,
    draw_run,
    judge,
    load_campaign,
    read_records,
)

RUNS = 6    # runs of the campaign conftest's flown_campaign flies in every mode
TIMING = ("solve_time_us", "solve_time_c_us")


def test_the_campaign_folder_holds_the_spec_campaigns():
    assert sorted(SPEC_CAMPAIGNS) == sorted(p.stem for p in CAMPAIGNS.glob("*.toml"))
    for name in SPEC_CAMPAIGNS:
        c = load_campaign(name)
        # c, c10hz (the flight profile at 10 Hz), osqp (with OSQP), nmpc, mujoco (c on MuJoCo), mujoco_nmpc
        # (the NMPC on MuJoCo), or a preset
        kind = next(k for k in sorted(CAMPAIGN_KINDS, key=len, reverse=True) if name.endswith("_" + k))
        assert c.name == name and c.runs == 1000
        assert c.controller == ("nmpc" if kind.endswith("nmpc") else "c")
        assert c.plant == ("mujoco" if kind.startswith("mujoco") else "rigid")
        if kind in NOMINAL_ONLY:
            assert "nominal" in name
            assert c.config.hash == load_config({"mujoco": "flight", "mujoco_nmpc": "nmpc"}.get(kind, kind)).hash
        # the presets' true bodies also have products of inertia (+-5 %), SPEC §7's campaigns none
        products = c.dispersion.inertia_products
        assert (products == Uniform(-0.05, 0.05)) if kind in ("crazyflie", "x500") else products is None
        if kind == "c10hz":
            assert c.config.Ts == 0.1 and c.config.hash == load_config("delay_10hz" if "delay" in name else "flight_10hz").hash
        if kind == "osqp":
            assert c.config.qp_solver == "osqp"
            assert c.config.hash == load_config("delay_osqp" if "delay" in name else "flight_osqp").hash
        d = c.dispersion
        # SPEC §7 nominal dispersions: mass and inertia +-10 %, rotor gain +-5 %, bias in [-0.1, 0.1]
        assert (d.mass.lo, d.mass.hi, d.inertia.lo, d.inertia.hi) == (0.9, 1.1, 0.9, 1.1)
        assert (d.rotor_gain.lo, d.rotor_gain.hi, d.rotor_bias.lo, d.rotor_bias.hi) == (0.95, 1.05, -0.1, 0.1)
        assert c.scenario.estimator_enabled
        nominal = (c.noise.rate, c.noise.angle, c.noise.velocity, c.noise.position) == (0.005, 0.003, 0.02, 0.01)
        assert nominal == ("noise10x" not in name and "rate_noise" not in name), name
        if "nominal" in name:
            assert c.success == Success(0.045, 0.1, 0.001)
        else:   # stress: no run diverges
            assert c.success == Success(math.inf, 1.0, 1.0)
    assert load_campaign("p1_nominal_c").scenario.duration_s == 40.0 + 8.0     # Tf + 8 s
    assert load_campaign("t1_noise10x_nmpc").noise.position == 0.1
    assert load_campaign("t1_rate_noise_c").noise.rate == 0.2
    assert load_campaign("t1_delay_c").scenario.mismatch.delay_steps == 1
    assert load_campaign("t1_gust_c").scenario.gusts[0].force == (4.0, 0.0, 0.0)
    assert load_campaign("t1_rotor80_c").scenario.rotor_faults[0].efficiency == 0.8
    assert [load_campaign(f"t1_glitch{g}_c").scenario.glitches[0].offset for g in (5, 20, 60)] == [5, 20, 60]


def test_draws_depend_on_seed_and_index_alone():
    c = load_campaign("t1_nominal_c")
    sc5, p5 = draw_run(c, 5)
    assert draw_run(replace(c, runs=6), 5)[1] == p5          # not on the run count
    assert draw_run(c, 6)[1] != p5 and draw_run(replace(c, seed=2), 5)[1] != p5
    # the k-th child of SeedSequence(seed).spawn, its first child drawing mass first
    child = np.random.SeedSequence(c.seed).spawn(6)[5]
    assert p5["mass"] == np.random.default_rng(child.spawn(1)[0]).uniform(0.9, 1.1)
    assert sc5.mismatch.mass == p5["mass"] and sc5.rotor_bias == p5["rotor_bias"]
    assert sc5.noise.seed == p5["noise_seed"] and sc5.noise.rate == 0.005
    assert sc5.mismatch.rotor_gain == tuple(p5["rotor_gain"])


def test_draws_cover_their_ranges():
    c = load_campaign("t1_nominal_c")
    params = [draw_run(c, k)[1] for k in range(300)]
    mass = np.array([p["mass"] for p in params])
    gains = np.array([p["rotor_gain"] for p in params])
    bias = np.array([p["rotor_bias"] for p in params])
    # 300 uniform draws come within 2 % of the range of each end with probability 1 - 2 x 0.98^300
    for v, lo, hi in ((mass, 0.9, 1.1), (gains, 0.95, 1.05), (bias, -0.1, 0.1)):
        assert lo <= v.min() < lo + 0.02 * (hi - lo) and hi - 0.02 * (hi - lo) < v.max() <= hi
    assert len({p["noise_seed"] for p in params}) == 300


def test_initial_state_dispersion_adds_to_the_scenario(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('name = "x0"\nscenario = "r1_x_pos"\ncontroller = "python"\nruns = 10\nseed = 3\n'
                    '[dispersion]\nx0 = { px = [-0.5, 0.5], yaw_deg = [-10, 10] }\n')
    c = load_campaign(path)
    sc, p = draw_run(c, 0)
    assert set(p) == {"x0"} and sc.noise is None
    assert sc.x0[9] == 2.0 + p["x0"]["px"] and sc.x0[5] == math.radians(p["x0"]["yaw_deg"])


def test_products_of_inertia_are_dispersed_on_the_true_body():
    """The preset campaigns draw Ixy, Ixz, Iyz of the flown body in +-5 % of sqrt(Iii Ijj): the design
    never sees them, the plant flies them (a battery off centre), the draw is the run's alone."""
    c = load_campaign("t1_nominal_x500")
    params = [draw_run(c, k)[1]["inertia_products"] for k in range(300)]
    shares = np.array(params)
    assert -0.05 <= shares.min() < -0.049 and 0.049 < shares.max() <= 0.05
    sc, p = draw_run(c, 7)
    J = body_inertia(sc.mismatch.flown(c.config.plant))
    diag = np.array(c.config.plant.inertia) * np.array(p["inertia"])
    assert np.allclose(np.diag(J), diag, rtol=1e-15, atol=0)
    for (i, j), share in zip(((0, 1), (0, 2), (1, 2)), p["inertia_products"]):
        assert J[i, j] == J[j, i] == pytest.approx(share * np.sqrt(diag[i] * diag[j]), rel=1e-12)
    assert "inertia_products" not in draw_run(load_campaign("t1_nominal_c"), 7)[1]     # SPEC §7's draws as they were


@pytest.mark.parametrize("text, field", [
    ("[dispersion]\ninertia_products = 0.6", "'dispersion.inertia_products'"),
    ("[dispersion]\ninertia_products = [0.1, -0.1]", "'dispersion.inertia_products'"),
    ('controller = "pil"', "'controller'"),
    ('real = "half"', "'real'"),
    ("[dispersion]\nmass = 1.5", "'dispersion.mass'"),
    ("[dispersion]\nrotor_bias = 0.1", "'dispersion.rotor_bias'"),
    ("[dispersion]\nrotor_gain = [1.1, 0.9]", "'dispersion.rotor_gain'"),
    ("[dispersion]\nx0 = { height = [0, 1] }", "'dispersion.x0.height'"),
    ("[noise]\nseed = 4", "'noise.seed'"),
    ("[success]\nmax_tilt_rad = -1.0", "'success.max_tilt_rad'"),
    ("[success]\nmax_tilt = 1.0", "'success.max_tilt'"),
    ("run = 3", "'run'"),
])
def test_a_bad_campaign_field_is_named(tmp_path, text, field):
    top = {"name": '"bad"', "scenario": '"t1_all"', "controller": '"c"', "runs": "3", "seed": "1"}
    tables = ""
    if text.startswith("["):
        tables = text
    else:
        key, value = text.split(" = ")
        top[key] = value
    path = tmp_path / "bad.toml"
    path.write_text("".join(f"{k} = {v}\n" for k, v in top.items()) + tables + "\n")
    with pytest.raises(CampaignError, match=re.escape(field)):
        load_campaign(path)


def test_the_scenario_is_a_built_in_name_or_a_path_relative_to_the_campaign(tmp_path):
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "mine.toml").write_text('name = "mine"\nduration_s = 2.0\n[reference]\nkind = "constant"\n')
    path = tmp_path / "sub" / "c.toml"
    path.write_text('name = "rel"\nscenario = "mine.toml"\ncontroller = "c"\nruns = 1\nseed = 0\n')
    assert load_campaign(path).scenario.name == "mine"
    path.write_text('name = "rel"\nscenario = "nowhere.toml"\ncontroller = "c"\nruns = 1\nseed = 0\n')
    with pytest.raises(CampaignError, match="'scenario'"):
        load_campaign(path)


def _metrics(**changes):
    m = {"finite": True, "rotor_min": 0.1, "rotor_max": 1.2, "max_abs_roll_rad": 0.03, "max_abs_pitch_rad": 0.04,
         "final_error": {"x": 0.01, "y": -0.0, "z": 0.05, "yaw": 3.0}, "unsolved_fraction": 0.0}
    m.update(changes)
    return m


@pytest.mark.parametrize("changes, kinds", [
    ({}, []),
    ({"max_abs_pitch_rad": 0.046}, ["tilt"]),
    ({"final_error": {"x": 0.0, "y": 0.11, "z": 0.0, "yaw": 0.0}}, ["final_error"]),   # yaw does not count
    ({"unsolved_fraction": 0.002}, ["unsolved"]),
    ({"rotor_max": 1.5000001}, ["rotor"]),
    ({"rotor_min": -1e-9}, ["rotor"]),
    ({"finite": False, "max_abs_roll_rad": None}, ["finite", "tilt"]),
])
def test_the_success_rule(changes, kinds):
    assert [k for k, _ in judge(_metrics(**changes), Success(), 0.0, 1.5)] == kinds


@pytest.fixture(scope="module")
def flown(flown_campaign):
    return flown_campaign


def _summary(folder):
    return json.loads((folder / "summary.json").read_text())


def test_the_summary_is_the_same_in_every_mode_and_worker_count(flown):
    _, out = flown
    summaries = {mode: _summary(out[mode]) for mode in ("pool1", "pool2", "dask")}
    assert summaries["pool1"]["execution"] == {"mode": "local", "workers": 1}
    assert summaries["pool2"]["execution"] == {"mode": "local", "workers": 2}
    assert summaries["dask"]["execution"]["mode"] == "dask" and summaries["dask"]["execution"]["workers"] == 2
    for s in summaries.values():
        assert s.pop("execution") and s.pop("timing")["wall_s"] > 0
    assert summaries["pool1"] == summaries["pool2"] == summaries["dask"]
    s = summaries["pool1"]
    for key in ("runs", "succeeded", "success_rate", "nan_runs", "rotor_min", "rotor_max", "tilt_rad",
                "final_error_m", "unsolved_fraction", "fallback_fraction", "worst_runs"):
        assert key in s, key
    assert set(s["tilt_rad"]) == set(s["final_error_m"]) == {"p50", "p99", "max"}


def test_a_mujoco_campaign_flies_the_same_on_dask_as_locally(flown):
    # plant = "mujoco": every Dask worker builds MuJoCo's model from the config itself; the runs
    # must be MuJoCo's (the metrics say so) and identical to the local pool's
    _, out = flown
    local, dask = _summary(out["mujoco_pool1"]), _summary(out["mujoco_dask"])
    assert dask["execution"]["mode"] == "dask" and local["plant"] == dask["plant"] == "mujoco"
    for s in (local, dask):
        s.pop("execution"), s.pop("timing")
    assert local == dask and local["runs"] == 2
    runs = {mode: read_records(out[mode]) for mode in ("mujoco_pool1", "mujoco_dask")}
    for rs in runs.values():
        for r in rs:
            r.pop("worker")
            for key in TIMING:
                r["metrics"].pop(key, None)
    assert runs["mujoco_pool1"] == runs["mujoco_dask"]
    assert [r["metrics"]["plant"] for r in runs["mujoco_dask"]] == ["mujoco", "mujoco"]


def test_every_run_is_the_same_in_every_mode_and_says_who_flew_it(flown):
    _, out = flown
    records = {mode: read_records(out[mode]) for mode in ("pool1", "pool2", "dask")}
    workers = {mode: {r.pop("worker") for r in rs} for mode, rs in records.items()}
    assert len(workers["pool1"]) == 1 and all(w.startswith("pid ") for w in workers["pool2"])
    assert workers["dask"] and all(w.startswith("tcp://127.0.0.1:") for w in workers["dask"])
    for rs in records.values():
        assert [r["index"] for r in rs] == list(range(RUNS))
        for r in rs:
            for key in TIMING:
                r["metrics"].pop(key)
    assert records["pool1"] == records["pool2"] == records["dask"]


def test_the_summary_counts_what_the_runs_say(flown):
    _, out = flown
    records, s = read_records(out["pool1"]), _summary(out["pool1"])
    assert s["runs"] == RUNS and s["succeeded"] == sum(r["success"] for r in records)
    assert s["success_rate"] == s["succeeded"] / RUNS
    assert all((r["why"] == "") == r["success"] for r in records)
    tilt = [max(r["metrics"]["max_abs_roll_rad"], r["metrics"]["max_abs_pitch_rad"]) for r in records]
    assert s["tilt_rad"]["max"] == max(tilt) and s["tilt_rad"]["p50"] == np.percentile(tilt, 50)
    steps = sum(r["metrics"]["steps"] for r in records)
    assert s["fallback_fraction"] == sum(r["metrics"]["fallback_count"] for r in records) / steps
    assert s["rotor_min"] == min(r["metrics"]["rotor_min"] for r in records)
    assert len(s["worst_runs"]) == RUNS
    failed_first = [w["index"] for w in s["worst_runs"]]
    assert [records[i]["success"] for i in failed_first] == sorted(records[i]["success"] for i in failed_first)


def test_the_cli_writes_the_histograms(flown):
    _, out = flown
    for name in ("tilt_hist.png", "final_error_hist.png"):
        assert (out["pool2"] / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_only_replays_one_run_of_the_built_in_campaign(flown, tmp_path, capsys):
    # the built-in file has 1000 runs; its run 3 is run 3 of the small copy, flown alone here
    _, out = flown
    assert main(["campaign", "t1_nominal_c", "--out", str(tmp_path), "--only", "3"]) == 0
    record = read_records(out["pool1"])[3]
    replayed = json.loads((tmp_path / "metrics.json").read_text())
    for m in (replayed, record["metrics"]):
        for key in TIMING:
            m.pop(key)
    assert replayed == record["metrics"]
    assert json.loads((tmp_path / "run.json").read_text())["params"] == record["params"]
    header = (tmp_path / "trajectory.csv").read_text().splitlines()[0].split(",")
    assert "meas_pz" in header and "d_hat" in header
    assert main(["campaign", "t1_nominal_c", "--out", str(tmp_path), "--only", "1000"]) == 2
    assert "runs 0..999" in capsys.readouterr().err
    # --runs cuts the campaign to its first runs: run 6 is not among the first 6
    assert main(["campaign", "t1_nominal_c", "--out", str(tmp_path), "--runs", "6", "--only", "6"]) == 2
    assert "runs 0..5" in capsys.readouterr().err


def test_a_cache_entry_is_built_by_one_process_at_a_time(tmp_path, monkeypatch):
    from quadmpc.firmware_sim.paths import cache_lock
    monkeypatch.setenv("QUADMPC_CACHE", str(tmp_path))
    code = ("from quadmpc.firmware_sim.paths import cache_lock\n"
            "with cache_lock('generated-float-abc'):\n    print('built', flush=True)\n")
    with cache_lock("generated-float-abc"):
        child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                                 env=dict(os.environ))
        time.sleep(1.5)
        assert child.poll() is None         # waiting for the lock this process holds
    assert child.communicate(timeout=60)[0] == "built\n"
