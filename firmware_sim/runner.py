"""Closed loop: one scenario, one controller, the nonlinear plant; results as arrays and files.

Controller protocol (Python reference controllers and the C extension wrappers both implement it):

    controller.reset() -> None
        Forget everything from a previous run (observer state, warm starts).
    controller.set_estimator(enabled: bool) -> None
        Switch the offset-free z estimator on or off; called once per run, after reset().
    controller.step(x: np.ndarray (12,), ref: np.ndarray (4,)) -> StepResult
        One control sample: measured state x in codegen.model.STATE_NAMES order, reference
        [px, py, pz, yaw] in m and rad. The controller must not keep a reference to x.

At each control sample t_k = k Ts (k = 0..K-1, K = round(duration_s / Ts)) the runner records the
state, asks for the reference, times controller.step with perf_counter_ns, and lets the plant apply
the command (plus the scenario's rotor bias, clipped) for one Ts.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from codegen.config import PlantConfig
from codegen.controller import StepResult
from codegen.model import STATE_NAMES

from .plant import Plant
from .scenario import Scenario

CSV_HEADER = ("t," + ",".join(STATE_NAMES) + ",ref_px,ref_py,ref_pz,ref_yaw,u1,u2,u3,u4,"
              "status_x,status_y,status_z,status_yaw")


class Controller(Protocol):
    def reset(self) -> None: ...
    def set_estimator(self, enabled: bool) -> None: ...
    def step(self, x: np.ndarray, ref: np.ndarray) -> StepResult: ...


@dataclass(frozen=True)
class Run:
    """One closed-loop run, K control samples; row k is sample t_k."""
    scenario: str                   # scenario name
    t: np.ndarray                   # (K,) s
    x: np.ndarray                   # (K, 12) state at t_k, before the step
    ref: np.ndarray                 # (K, 4) [px, py, pz, yaw], m and rad
    u: np.ndarray                   # (K, 4) controller commands, before bias and clipping
    status: np.ndarray              # (K, 4) int, per axis x, y, z, yaw
    iterations: np.ndarray          # (K, 4) int
    d_hat: np.ndarray               # (K,)
    solve_time_us: np.ndarray       # (K,) wall time of controller.step, microseconds
    solve_time_c_us: np.ndarray     # (K,) controller's own clock, microseconds; NaN if none


def run_scenario(scenario: Scenario, controller: Controller, plant_config: PlantConfig,
                 Ts: float) -> Run:
    """Fly `scenario` with `controller` on the nonlinear plant sampled at Ts (s)."""
    K = round(scenario.duration_s / Ts)
    plant = Plant(plant_config, Ts, rotor_bias=scenario.rotor_bias)
    t = np.arange(K) * Ts
    xs = np.empty((K, 12))
    refs = np.empty((K, 4))
    us = np.empty((K, 4))
    status = np.empty((K, 4), dtype=int)
    iterations = np.empty((K, 4), dtype=int)
    d_hat = np.empty(K)
    wall_us = np.empty(K)
    c_us = np.full(K, np.nan)

    controller.reset()
    controller.set_estimator(scenario.estimator_enabled)
    x = scenario.x0_vector()
    for k in range(K):
        xs[k] = x
        refs[k] = scenario.reference(t[k])
        start = time.perf_counter_ns()
        result = controller.step(x.copy(), refs[k].copy())
        wall_us[k] = (time.perf_counter_ns() - start) * 1e-3
        us[k] = result.u
        status[k] = result.status
        iterations[k] = result.iterations
        d_hat[k] = result.d_hat
        if result.solve_time_c_us is not None:
            c_us[k] = result.solve_time_c_us
        x = plant.step(x, us[k])
    return Run(scenario.name, t, xs, refs, us, status, iterations, d_hat, wall_us, c_us)


def _jsonable(value):
    """numpy scalars to Python numbers; NaN and inf to None, since JSON has neither."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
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
        json.dump(_jsonable(metrics), f, indent=2, allow_nan=False)
        f.write("\n")
    table = np.column_stack((run.t, run.x, run.ref, run.u, run.status))
    fmt = ["%.17g"] * (1 + 12 + 4 + 4) + ["%d"] * 4
    np.savetxt(outdir / "trajectory.csv", table, fmt=fmt, delimiter=",", header=CSV_HEADER,
               comments="")
