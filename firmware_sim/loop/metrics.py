"""Closed-loop metrics with the definitions of SPEC §5.

Settling time of an axis, on the control samples t_k with output y_k and final reference r = ref_K-1:
the band is 0.02 abs(r - y_0) (0.02 m or 0.02 rad when r == y_0); the settling time is t_j for the
last sample j with abs(y_j - r) > band, 0 if there is none and None if j is the last sample. A
time-varying reference (the path) is measured against its final value, as the definition says.
Yaw differences are wrapped to (-pi, pi] before taking abs, so 179 deg vs -179 deg is 2 deg.

Every metric is of the true plant state, never of the measured state the controller was given.
unsolved_fraction: axis solves with status != solved / (steps x 4); fallback_count: steps in which
at least one axis applied its fallback (status != solved); glitches_rejected: the sum of what the
controller reported; finite: every recorded state, measurement, command and estimate is finite.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from quadmpc.codegen.config import AXES
from quadmpc.codegen.model import IDX, wrap_angle
from quadmpc.codegen.status import NAMES, SOLVED

if TYPE_CHECKING:
    from quadmpc.firmware_sim.loop.runner import Run

# Column of each axis output in the state and in the reference [px, py, pz, yaw].
OUTPUT_STATE = {"x": IDX["px"], "y": IDX["py"], "z": IDX["pz"], "yaw": IDX["yaw"]}
OUTPUT_REF = {"x": 0, "y": 1, "z": 2, "yaw": 3}
ZERO_CHANGE_BAND = 0.02     # m or rad


def _error(y, ref, angle: bool) -> np.ndarray:
    d = np.asarray(y, dtype=float) - np.asarray(ref, dtype=float)
    return np.abs(wrap_angle(d) if angle else d)


def settling_time(t: np.ndarray, y: np.ndarray, ref_final: float, angle: bool = False) -> float | None:
    """Settling time (s) of output y (K,) sampled at t (K,) towards ref_final; see the module docstring.

    angle: y and ref_final are angles (rad), compared modulo 2 pi.
    """
    err = _error(y, ref_final, angle)
    change = _error(y[0], ref_final, angle)
    band = 0.02 * change if change > 0.0 else ZERO_CHANGE_BAND
    outside = np.flatnonzero(err > band)
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == len(t) - 1:
        return None
    return float(t[last])


def final_error(y: np.ndarray, ref: np.ndarray, angle: bool = False) -> float:
    """abs(ref - y) at the last sample of y (K,) and ref (K,), in m or rad."""
    return float(_error(y[-1], ref[-1], angle))


def stats(a) -> dict:
    """{median, p99, max} of a sample (NaN for an empty one)."""
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _status_counts(codes: np.ndarray) -> dict:
    counts = {name: int(np.count_nonzero(codes == code)) for code, name in NAMES.items()}
    # a code outside codegen.status is a bug in the controller; count it rather than drop it
    counts["unknown"] = int(np.count_nonzero(~np.isin(codes, list(NAMES))))
    return counts


def compute_metrics(run: Run) -> dict:
    """Metrics of a runner.Run as a JSON-ready dict (floats, ints, None, nested dicts).

    Angles in rad, times in s, solve times in microseconds; rotor_min/max are over the commands
    as the controller output them (before bias and clipping); plant: the plant model flown.
    """
    settling, final = {}, {}
    for axis in AXES:
        y = run.x[:, OUTPUT_STATE[axis]]
        r = run.ref[:, OUTPUT_REF[axis]]
        angle = axis == "yaw"
        settling[axis] = settling_time(run.t, y, r[-1], angle)
        final[axis] = final_error(y, r, angle)
    c_times = run.solve_time_c_us[np.isfinite(run.solve_time_c_us)]
    unsolved = run.status != SOLVED
    finite = all(np.all(np.isfinite(a)) for a in (run.x, run.x_meas, run.u, run.d_hat))
    return {
        "scenario": run.scenario,
        "plant": run.plant,
        "steps": int(len(run.t)),
        "settling_time_s": settling,
        "final_error": final,
        "max_abs_roll_rad": float(np.max(np.abs(run.x[:, IDX["roll"]]))),
        "max_abs_pitch_rad": float(np.max(np.abs(run.x[:, IDX["pitch"]]))),
        "rotor_min": float(np.min(run.u)),
        "rotor_max": float(np.max(run.u)),
        "solve_time_us": stats(run.solve_time_us),
        "solve_time_c_us": stats(c_times) if c_times.size else None,
        "status_counts": _status_counts(run.status),
        "status_counts_per_axis": {axis: _status_counts(run.status[:, i])
                                   for i, axis in enumerate(AXES)},
        "iterations": {axis: stats(run.iterations[:, i]) for i, axis in enumerate(AXES)},
        "unsolved_fraction": float(np.count_nonzero(unsolved) / unsolved.size),
        "fallback_count": int(np.count_nonzero(unsolved.any(axis=1))),
        "glitches_rejected": int(np.sum(run.glitches_rejected)),
        "finite": bool(finite),
    }


def corner_distances(run: Run, corners: np.ndarray) -> np.ndarray:
    """For each corner (n, 2) in (px, py), m: the smallest distance of the trajectory to it, (n,)."""
    p = run.x[:, [IDX["px"], IDX["py"]]]
    return np.min(np.linalg.norm(p[None, :, :] - corners[:, None, :], axis=2), axis=1)


def corners_reached(run: Run, corners: np.ndarray, tol: float) -> np.ndarray:
    """(n,) bool: the trajectory came within tol (m) of each corner (n, 2) in (px, py)."""
    return corner_distances(run, corners) <= tol
