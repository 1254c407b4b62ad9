"""`quadmpc bench --parts osqp` (issue 28): what OSQP's ADMM needs on the axis QPs in a realistic loop.

Each candidate is a config: a built-in profile with OSQP settings, iteration caps or the reference
governor changed. It is flown in SPEC §7's nominal campaigns T1 and P1 (their noise, mismatch and
rotor bias; the generated C in float, the same RUNS runs for every candidate), and reported per
campaign: the share of runs that hold up, the unsolved axis solves, and per axis the largest ADMM
iteration count of any solve, which with the cost of an iteration on the target (`quadmpc target`,
docs/target.md) says what a step can cost. Results in results/bench_osqp.json.
"""
from __future__ import annotations

import json
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import AXES, load_config
from quadmpc.firmware_sim.loop.campaign import load_campaign, read_records, run_campaign
from quadmpc.firmware_sim.paths import results_dir

RUNS = 200                       # runs per campaign and candidate (the first RUNS of the 1000)
CAMPAIGNS = ("t1_nominal_c", "p1_nominal_c")
GOVERNOR = {"x": 0.5, "y": 0.5, "z": 1.0, "yaw": 1.0}     # configs/flight_osqp.toml's reference rates
LOOSE = {"eps_abs": 1e-2, "eps_rel": 1e-2}


def _governed(caps: dict) -> dict:
    return {a: {"reference_rate": r, "max_iter": caps[a]} for a, r in GOVERNOR.items()}


# (label, base profile, overrides): configs/osqp.toml's settings one change at a time, then the
# governed profile with the caps that fit the budget (configs/flight_osqp.toml's).
CANDIDATES = (
    ("configs/osqp.toml: rho 0.3, eps 1e-4, caps 200", "osqp", {}),
    ("eps 1e-3", "osqp", {"osqp": {"eps_abs": 1e-3, "eps_rel": 1e-3}}),
    ("OSQP's defaults: rho 0.1, eps 1e-3", "osqp", {"osqp": {"rho": 0.1, "eps_abs": 1e-3, "eps_rel": 1e-3}}),
    ("eps 1e-2", "osqp", {"osqp": LOOSE}),
    ("eps 1e-2, rho 1", "osqp", {"osqp": {**LOOSE, "rho": 1.0}}),
    ("eps 1e-2, no duality-gap check", "osqp", {"osqp": {**LOOSE, "check_dualgap": False}}),
    ("eps 1e-2, rho 1, no gap check", "osqp", {"osqp": {**LOOSE, "rho": 1.0, "check_dualgap": False}}),
    ("eps 1e-4, governor, caps 6 / 6 / 2 / 2", "osqp",
     {"axes": _governed({"x": 6, "y": 6, "z": 2, "yaw": 2})}),
    ("eps 1e-2, no gap check, governor, caps 6 / 6 / 2 / 2", "osqp",
     {"osqp": {**LOOSE, "check_dualgap": False}, "axes": _governed({"x": 6, "y": 6, "z": 2, "yaw": 2})}),
    ("configs/flight_osqp.toml", "flight_osqp", {}),
)


def fly(label: str, profile: str, overrides: dict, runs: int = RUNS, workers: int | None = None) -> dict:
    """One candidate in both campaigns: {campaign: {held_up, unsolved_fraction, iterations_max}}."""
    cfg = load_config(profile, overrides=overrides or None)
    out = {}
    for name in CAMPAIGNS:
        c = replace(load_campaign(name), config=cfg, runs=runs, name=f"{name}: {label}")
        with tempfile.TemporaryDirectory() as tmp:
            s = run_campaign(c, tmp, workers=workers, progress=False)
            metrics = [r["metrics"] for r in read_records(tmp)]
        out[name] = {"runs": s["runs"], "held_up": s["success_rate"], "unsolved_fraction": s["unsolved_fraction"],
                     "iterations_max": {a: int(np.max([m["iterations"][a]["max"] for m in metrics])) for a in AXES},
                     "caps": {a: cfg.axes[a].max_iter for a in AXES}}
    return out


def run(out: Path | None = None, runs: int = RUNS) -> list:
    rows = [{"setting": label, **fly(label, profile, over, runs)} for label, profile, over in CANDIDATES]
    path = (out or results_dir()) / "bench_osqp.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(rows, indent=1) + "\n")
    print(f"wrote {path}")
    return rows
