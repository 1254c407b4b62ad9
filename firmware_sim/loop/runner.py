"""Closed loop: one scenario, one controller (the protocol of quadmpc.firmware_sim.protocol), the
nonlinear plant ([plant] model, or the model a run asks for: seed, rigid or mujoco, see
quadmpc.firmware_sim.loop.plant); results as arrays and files.

At each control sample t_k = k Ts (k = 0..K-1, K = round(duration_s / Ts)) the runner records the
true state, hands the controller the measured state (the true state plus the scenario's noise and
glitches, quadmpc.firmware_sim.loop.sensors) and the reference, times controller.step with
perf_counter_ns, and lets the plant (with the scenario's mismatch, gusts and rotor faults) apply,
for one Ts, the command computed delay_steps samples earlier (the design's hover input before the
first one arrives), plus the rotor bias, clipped. Whichever plant flies, the recorded state is the
12-state (a lagged plant's rotor states stay inside the plant).
"""
from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import PlantConfig
from quadmpc.codegen.model import STATE_NAMES, hover_input
from quadmpc.firmware_sim.loop.metrics import compute_metrics
from quadmpc.firmware_sim.loop.plant import make_plant
from quadmpc.firmware_sim.loop.scenario import Scenario, load_scenario
from quadmpc.firmware_sim.loop.sensors import measurement_error
from quadmpc.firmware_sim.protocol import Controller

CSV_HEADER = ("t," + ",".join(STATE_NAMES) + ",ref_px,ref_py,ref_pz,ref_yaw,u1,u2,u3,u4,"
              "status_x,status_y,status_z,status_yaw," + ",".join(f"meas_{n}" for n in STATE_NAMES) + ",d_hat")


@dataclass(frozen=True)
class Run:
    """One closed-loop run, K control samples; row k is sample t_k."""
    scenario: str                   # scenario name
    t: np.ndarray                   # (K,) s
    x: np.ndarray                   # (K, 12) true state at t_k, before the step
    ref: np.ndarray                 # (K, 4) [px, py, pz, yaw], m and rad
    u: np.ndarray                   # (K, 4) controller commands, before bias and clipping
    status: np.ndarray              # (K, 4) int, per axis x, y, z, yaw
    iterations: np.ndarray          # (K, 4) int
    d_hat: np.ndarray               # (K,)
    solve_time_us: np.ndarray       # (K,) wall time of controller.step, microseconds
    solve_time_c_us: np.ndarray     # (K,) controller's own clock, microseconds; NaN if none
    x_meas: np.ndarray              # (K, 12) the measured state the controller was given at t_k
    glitches_rejected: np.ndarray   # (K,) int, as the controller reported
    v: np.ndarray | None = None     # (K, 4) linear MPC: axis inputs before the merge; None if not reported
    plant: str | None = None        # the plant model flown ([plant] model: seed, rigid, mujoco); None: not said


def run_scenario(scenario: Scenario, controller: Controller, plant_config: PlantConfig,
                 Ts: float, plant_model: str | None = None) -> Run:
    """Fly `scenario` with `controller` on the nonlinear plant (the design's parameters
    `plant_config`, with the scenario's mismatch) sampled at Ts (s); plant_model: the plant to fly
    instead of plant_config.model (None: that one)."""
    K = round(scenario.duration_s / Ts)
    if plant_model is not None:
        plant_config = replace(plant_config, model=plant_model)
    plant = make_plant(plant_config, Ts, rotor_bias=scenario.rotor_bias, mismatch=scenario.mismatch,
                       gusts=scenario.gusts, rotor_faults=scenario.rotor_faults)
    delay = scenario.mismatch.delay_steps
    hover = hover_input(plant_config)
    t = np.arange(K) * Ts
    meas_error = measurement_error(scenario.noise, scenario.glitches, Ts, K)
    perfect = scenario.noise is None and not scenario.glitches    # the true state, to the bit
    xs = np.empty((K, 12))
    refs = np.empty((K, 4))
    us = np.empty((K, 4))
    status = np.empty((K, 4), dtype=int)
    iterations = np.empty((K, 4), dtype=int)
    d_hat = np.empty(K)
    wall_us = np.empty(K)
    c_us = np.full(K, np.nan)
    rejected = np.empty(K, dtype=int)
    v = np.full((K, 4), np.nan)

    controller.reset()
    controller.set_estimator(scenario.estimator_enabled)
    x_meas = np.empty((K, 12))
    state = plant.initial_state(scenario.x0_vector())
    for k in range(K):
        xs[k] = state[:12]
        x_meas[k] = xs[k] if perfect else xs[k] + meas_error[k]
        refs[k] = scenario.reference(t[k])
        start = time.perf_counter_ns()
        result = controller.step(x_meas[k].copy(), refs[k].copy())
        wall_us[k] = (time.perf_counter_ns() - start) * 1e-3
        us[k] = result.u
        status[k] = result.status
        iterations[k] = result.iterations
        d_hat[k] = result.d_hat
        rejected[k] = result.glitches_rejected
        if result.solve_time_c_us is not None:
            c_us[k] = result.solve_time_c_us
        if result.v is not None:
            v[k] = result.v
        state = plant.step(state, us[k - delay] if k >= delay else hover, t[k])
    return Run(scenario.name, t, xs, refs, us, status, iterations, d_hat, wall_us, c_us, x_meas, rejected,
               None if np.isnan(v).all() else v, plant_config.model)


def pin_to_one_core() -> str:
    """Pin this process to the last CPU, as a flight controller has its processor to itself; for
    timed runs (sil, demo, bench)."""
    cpu = max(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    return f"timed on cpu {cpu} (process pinned)"


def fly(scenario, controller, design, plant_model: str | None = None) -> tuple[Run, dict]:
    """(run, metrics) of a scenario (a Scenario, a path or a built-in name) flown by `controller`
    with the plant and sample time of `design` (plant_model: the plant to fly instead of the
    config's [plant] model; None: that one)."""
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    run = run_scenario(sc, controller, design.config.plant, design.config.Ts, plant_model)
    return run, compute_metrics(run)


def jsonable(value):
    """numpy scalars to Python numbers; NaN and inf to None, since JSON has neither."""
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (np.integer, int)) and not isinstance(value, bool):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return float(value) if math.isfinite(value) else None
    return value


def write_outputs(run: Run, metrics: dict, outdir: str | Path) -> None:
    """Write outdir/metrics.json and outdir/trajectory.csv (one row per control sample)."""
    outdir = Path(outdir)
    outdir.mkdir(parents=True, exist_ok=True)
    with open(outdir / "metrics.json", "w") as f:
        json.dump(jsonable(metrics), f, indent=2, allow_nan=False)
        f.write("\n")
    table = np.column_stack((run.t, run.x, run.ref, run.u, run.status, run.x_meas, run.d_hat))
    fmt = ["%.17g"] * (1 + 12 + 4 + 4) + ["%d"] * 4 + ["%.17g"] * (12 + 1)
    np.savetxt(outdir / "trajectory.csv", table, fmt=fmt, delimiter=",", header=CSV_HEADER,
               comments="")
