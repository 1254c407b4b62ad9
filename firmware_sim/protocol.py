"""The loop's controller protocol: what every controller (Python twins, host C, target, NMPC) offers
the runner, and what one step returns.

    controller.reset() -> None
        Forget everything from a previous run (estimator state, warm starts): power-up, the vehicle
        at rest. The linear MPCs (twin, host C, target) also take reset(in_flight=True): a vehicle
        already flying, its first measurement believed whole (quad_mpc_init_in_flight).
    controller.set_estimator(enabled: bool) -> None
        Switch the offset-free disturbance estimate on or off; called once per run, after reset().
    controller.step(x: np.ndarray (12,), ref: np.ndarray (4,)) -> StepResult
        One control sample: measured state x in codegen.model.STATE_NAMES order, reference
        [px, py, pz, yaw] in m and rad. The controller must not keep a reference to x.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class StepResult:
    u: np.ndarray               # (4,) rotor commands, inside [u_min, u_max]
    status: np.ndarray          # (4,) int per axis x, y, z, yaw (codegen.status)
    iterations: np.ndarray      # (4,) solver iterations per axis (0 when not solved)
    d_hat: float                # z input disturbance estimate
    solve_time_c_us: float | None = None
    glitches_rejected: int = 0  # axes whose measurement this step was rejected as a glitch (0: none, or not checked)
    v: np.ndarray | None = None  # (4,) linear MPC: axis inputs x, y, z, yaw before the merge (None: not reported)


class Controller(Protocol):
    def reset(self) -> None: ...
    def set_estimator(self, enabled: bool) -> None: ...
    def step(self, x: np.ndarray, ref: np.ndarray) -> StepResult: ...
