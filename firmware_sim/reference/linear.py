"""The Python reference controller: the four linear MPCs stepped exactly as the generated C steps them.

One step, per axis: check the input, update the axis' estimator (a Kalman filter of the state and
an input disturbance, or z's observer; see codegen.estimator), form the steady-state target with
the disturbance estimate (yaw modulo 2π), predict one sample ahead when the command acts one
sample late (delay_steps), fill q, l, u from the QP's affine maps, solve with OSQP (or, with
[qp] solver = "active_set", the numpy twin of the generated dual active-set solver,
reference/active_set.py) warm-started from the last solution shifted one stage (MpcQp.shift), and
apply the first input if and only if the solver reports solved. Anything else applies the saturated LQR law on an error governed into the
terminal set (see fallback) and reports why. Then merge into rotor commands (yaw gives way first
when a rotor would leave its limits), clip, and feed each axis' estimator the input it applied.

The generated C implements this same step; parity tests pin the two together.
"""
from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np
from quadmpc.codegen import status as st
from quadmpc.codegen.config import AXES
from quadmpc.codegen.design import AxisDesign, Design, heading_shrink
from quadmpc.codegen.model import IDX, wrap_angle
from quadmpc.codegen.osqp_setup import OSQP_STATUS, make_solver
from quadmpc.firmware_sim.protocol import StepResult
from quadmpc.firmware_sim.reference import active_set


def input_ok(bounds: np.ndarray, ref_bound: float, xa: np.ndarray, ref: float) -> bool:
    """Finite and within the plausibility limits (NaN fails every comparison)."""
    return bool(np.all(np.abs(xa) <= bounds) and abs(ref) <= ref_bound)


def rotated(a: float, b: float, angle: float) -> tuple[float, float]:
    """(a, b) turned by -angle (rad): a world pair into a frame `angle` ahead."""
    c, s = math.cos(angle), math.sin(angle)
    return c * a + s * b, c * b - s * a


def clamp_into_slice(H: np.ndarray, h: np.ndarray, e: np.ndarray, k: int, cap: float) -> None:
    """Clamp e[k] into the slice {e_k : H e <= h} of the polytope at the other entries of e, and
    into [-cap, cap]; an empty slice sets e[k] = 0. In place."""
    others = e.copy()
    others[k] = 0.0
    room = h - H @ others                 # row j: H_jk e_k <= room_j
    lo, hi = -cap, cap
    for Hk, r in zip(H[:, k], room):
        if Hk > 0.0:
            hi = min(hi, r / Hk)
        elif Hk < 0.0:
            lo = max(lo, r / Hk)
    e[k] = min(max(e[k], lo), hi) if lo <= hi else 0.0


def governed_error(design: Design, ax: AxisDesign, xa: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """The error the fallback acts on (n,): e = x - xs with its output entry (position or yaw
    error) clamped into the slice of Xf at the other entries of e and to +-fallback_max_error, then
    its velocity entry (vx, vz, wz) into the slice at the result.

    An empty slice takes that entry's error as zero: a vehicle too fast for any position error in
    Xf (the position slice is empty) is slowed at the pace Xf allows (the velocity is clamped into
    the slice at zero position error); angles or rates outside Xf's projection (the velocity slice
    empty too) leave the LQR law to recover the attitude first.
    """
    e = xa - xs
    H, h = ax.Xf.Xf.H, ax.Xf.Xf.h
    clamp_into_slice(H, h, e, ax.sub.output, design.config.limits.fallback_max_error)
    clamp_into_slice(H, h, e, ax.sub.velocity, np.inf)
    return e


def fallback(design: Design, ax: AxisDesign, xa: np.ndarray, xs: np.ndarray, us: float) -> float:
    """Saturated LQR on the governed error (governed_error): v = clip(us + K e).

    Inside Xf the LQR law is admissible and Xf is invariant, so the fallback keeps the state and
    input constraints while it closes in on the target at the rate Xf allows, however far the
    target.
    """
    v = us + float(ax.K[0] @ governed_error(design, ax, xa, xs))
    return min(max(v, ax.input_lo), ax.input_hi)


def merge_and_clip(patterns: np.ndarray, us_hover: np.ndarray, v: np.ndarray, u_min: float,
                   u_max: float) -> np.ndarray:
    """Rotor commands from v (4,) in axis order with the rotor patterns (4 axes, 4 rotors) about the
    hover commands us_hover (4,); yaw is scaled back first, then every rotor clipped."""
    base = us_hover + patterns[:3].T @ v[:3]
    yaw = patterns[3] * v[3]
    scale = 1.0
    for b, y in zip(base, yaw):
        if b < u_min or b > u_max:
            scale = 0.0
        elif y > 0.0:
            scale = min(scale, (u_max - b) / y)
        elif y < 0.0:
            scale = min(scale, (u_min - b) / y)
    u = np.clip(base + scale * yaw, u_min, u_max)
    return np.where(np.isfinite(u), u, us_hover)     # last line of defence: NaN passes np.clip


RATE = 0     # the x and y models' first state: their body rate (wy, wx)


class ReferenceController:
    """The four linear MPCs and their estimators, stepped with OSQP from Python."""

    name = "python"

    def __init__(self, design: Design):
        self.design = design
        self.reset()

    def reset(self, in_flight: bool = False) -> None:
        """Back to the start, as the C's quad_mpc_init (power-up: the vehicle at rest) or, in_flight,
        quad_mpc_init_in_flight (a handover: the first measurement believed whole)."""
        d = self.design
        self.at_rest = not in_flight
        self.active_set = d.config.qp_solver == "active_set"
        self.solvers = {} if self.active_set else {a: make_solver(d.axes[a].qp, d.axes[a].osqp) for a in AXES}
        for a in self.solvers:
            self.solvers[a].warm_start(x=np.zeros(d.axes[a].qp.nz), y=d.axes[a].qp.y_rest)
        self.estimator = True
        self.xhat = {}                    # axis -> estimate [x; d], once a good measurement came
        self.prior = {}                   # axis -> its prediction for the next sample
        self.rejected = {a: 0 for a in AXES}    # axis -> measurements rejected in a row (glitches)
        self.means = {}                   # axis -> running means of squared innovations (rate adaptation)
        self.level = {a: 0 for a in AXES}       # axis -> rate-noise level of its last update (0: nominal gain)
        self.degraded = {a: False for a in AXES}    # axis -> solves its degraded QP ([degraded])
        self.pending = {a: 0.0 for a in AXES}   # axis input in flight (delay_steps = 1)
        self.us_last = {a: 0.0 for a in AXES}
        self.ref_gov = {}                 # axis -> governed reference (reference_rate), once started
        self.last_theta = {}              # axis -> QP parameters [x0, xs, us] of its last solve
        self.last_v = {}                  # axis -> input applied from its last successful solve
        self.plan = {}                    # axis -> (z, y) of its last successful solve
        self.plan_age = {}                # axis -> control steps since that solve
        self.psi_frame = 0.0              # xy_frame "heading": the heading x and y last worked in
        self.wz_frame = 0.0               # and the yaw axis' rate with it
        self.shrink = None                # (N-1,) x/y tilt box shares this step (heading_shrink); None: 1
        self.rates = {}                   # x, y -> the body rate each solved from this step (decoupling)

    def set_estimator(self, enabled: bool) -> None:
        self.estimator = bool(enabled)

    def d_hat(self, a: str = "z") -> float:
        """The input disturbance estimate of an axis (0 before its first good measurement)."""
        return float(self.xhat[a][-1]) if a in self.xhat else 0.0

    def estimate(self, a: str, xa: np.ndarray, good: bool) -> bool:
        """The axis' estimate from its measured state xa: initialized from the first good one,
        then the filter's update of its prior; a bad measurement is skipped, and so is a glitch
        (an innovation beyond the gate: the prior stands) unless reinit_after came in a row, when
        the state restarts from the measurement. Returns whether xa was rejected as a glitch."""
        est = self.design.axes[a].estimator
        if est is None:
            return False
        if a not in self.xhat:
            if good:
                self.xhat[a] = est.start(xa, self.at_rest)
                self.means[a] = est.running_means()
            return False
        prior = self.prior[a]
        if not good:
            self.xhat[a] = prior
            return False
        e = est.innovation(prior, est.Ca[:, :-1] @ xa)
        if est.plausible(e):
            self.rejected[a] = 0
            self.level[a] = est.adapt(self.means[a], e)
            self.degraded[a] = self.design.axes[a].degraded_now(self.level[a], self.degraded[a])
            self.xhat[a] = est.update(prior, e, self.level[a])
            return False
        if self.rejected[a] >= est.reinit_after:
            self.rejected[a] = 0
            self.xhat[a] = np.concatenate((est.start(xa)[:-1], prior[-1:]))
            return False
        self.rejected[a] += 1
        self.xhat[a] = prior
        return True

    def solve_axis(self, a: str, x0: np.ndarray, ref: float, dist: float) -> tuple[float, int, int]:
        """(v, status, iterations) for one axis with good input, from state x0 and disturbance dist."""
        ax = self.design.axes[a]
        xs, us, status = ax.target(ref, dist)
        if status != st.SOLVED:
            return self.fall_back(a, x0, xs, us), status, 0
        self.us_last[a] = us
        theta = self.last_theta[a] = ax.qp.theta(x0, xs, us)
        if self.active_set:
            z, y, status, iterations = self.solve_active_set(a, theta)
        else:
            q, l, u = (ax.degraded_qp if self.degraded[a] else ax.qp).vectors(x0, xs, us)
            if self.shrinks(a):
                dl, du = ax.qp.shrunk_state_rows(self.shrink)
                l, u = l + dl, u + du
            solver = self.solvers[a]
            solver.update(q=q, l=l, u=u)
            if a in self.plan:
                z_ws, y_ws = ax.qp.shift(*self.plan[a], self.plan_age[a] + 1)
                solver.warm_start(x=z_ws, y=y_ws)
            res = solver.solve(raise_error=False)
            z, y, iterations = res.x, res.y, int(res.info.iter)
            status = OSQP_STATUS.get(res.info.status_val, st.SOLVER_ERROR)
        if status == st.SOLVED:
            v = ax.qp.first_input(theta, z)
            if math.isfinite(v) and st.within_input_box(v, ax.input_lo, ax.input_hi):
                if not self.active_set:     # ADMM keeps the box to its eps; the applied input keeps it
                    v = min(max(v, ax.input_lo), ax.input_hi)
                self.last_v[a] = v
                self.plan[a] = (z.copy(), y.copy())
                self.plan_age[a] = 0
                return v, status, iterations
            status = st.SOLVER_ERROR
        elif status == st.MAX_ITER and self.active_set:
            # the dual iterate at the cap is no plan, but its working set is where the dual ascent
            # got to: the next solve continues from it (shifted), so a QP longer than the cap
            # solves over a few steps instead of restarting from the same aged plan every step
            self.plan[a] = (z.copy(), y.copy())
            self.plan_age[a] = 0
            return fallback(self.design, ax, x0, xs, us), status, iterations
        return self.fall_back(a, x0, xs, us), status, iterations

    def solve_active_set(self, a: str, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, int, int]:
        """(z, working set, status, iterations) of the dual active-set twin, warm-started from the
        last plan's working set shifted one stage (MpcQp.shift: freed slack rows at rest, i.e. at
        their bound; without a plan the QP's cold working set); in degraded sensing (config
        [degraded], AxisDesign.degraded_now) the QP with the wider angle rows. z: the full plan, as the C
        computes it."""
        ax = self.design.axes[a]
        warm = ax.qp.shift(*self.plan[a], self.plan_age[a] + 1)[1] if a in self.plan else None
        qp = ax.degraded if self.degraded[a] else ax.active_set
        if self.shrinks(a):
            dl, du = ax.qp.shrunk_state_rows(self.shrink)
            qp = replace(qp, el=qp.el + qp.row_scale * dl, eu=qp.eu + qp.row_scale * du)
        sol = active_set.solve(qp, theta, warm)
        return sol.z.copy(), sol.signs, sol.status, sol.iterations

    def shrinks(self, a: str) -> bool:
        """Whether axis a solves with its tilt box shrunk this step (x and y while the yaw axis plans)."""
        return a in ("x", "y") and self.shrink is not None

    def govern(self, a: str, r: float, y: float) -> float:
        """Reference governor: the reference the axis tracks moves towards r by at most
        reference_step (reference_rate * Ts) per step, starting from the measured output y. Off
        when the rate is inf (step 0).

        Small moves of the target keep every QP close to the last one, so its shifted warm start
        stays nearly optimal: with a rate the quad can follow, each solve takes an iteration or
        two (see configs/flight.toml) instead of the 50-130 a large step costs ADMM.
        """
        step = self.design.axes[a].reference_step
        if step <= 0.0:
            return r
        g = self.ref_gov.get(a, y)
        if self.design.axes[a].wraps:          # re-anchor near the measurement, compare modulo 2π
            g = y + float(wrap_angle(g - y))
            dr = float(wrap_angle(r - g))
        else:
            dr = r - g
        g = g + min(max(dr, -step), step)
        self.ref_gov[a] = g
        return g

    def fall_back(self, a: str, x0: np.ndarray, xs: np.ndarray, us: float) -> float:
        """The fallback input of a non-solved axis. Its plan ages one step; without a plan the
        unsolved iterate is no warm start, and the next solve begins from rest."""
        ax = self.design.axes[a]
        if a in self.plan:
            self.plan_age[a] += 1
        elif not self.active_set:
            self.solvers[a].warm_start(x=np.zeros(ax.qp.nz), y=ax.qp.y_rest)
        return fallback(self.design, ax, x0, xs, us)

    def initial_state(self, a: str, xa: np.ndarray, glitch: bool) -> tuple[np.ndarray, float]:
        """(x0, d): the state the axis MPC solves from and the disturbance its target removes.

        x0 is the estimate (kind "kalman", or a measurement rejected as a glitch: the prediction)
        or the measurement; d the estimate of the input
        disturbance (0 with the estimator switched off), clamped to d_max. With delay_steps = 1
        the command computed now acts one sample later: x0 is predicted one sample ahead with the
        command in flight (x+ = A x0 + B (v_pending + d)), so the MPC plans from where it acts.
        """
        ax = self.design.axes[a]
        est, xhat = ax.estimator, self.xhat.get(a)
        x0 = xhat[:-1] if est is not None and (est.kind == "kalman" or glitch) else xa
        dist = min(max(float(xhat[-1]), -ax.d_max), ax.d_max) if est is not None and self.estimator else 0.0
        if self.design.delay_steps:
            x0 = ax.sub.A @ x0 + ax.sub.B[:, 0] * (self.pending[a] + dist)
        return x0, dist

    def to_heading(self, ya: np.ndarray, good: bool, glitch: bool, xf: np.ndarray, rf: np.ndarray) -> None:
        """x and y into the frame of the present heading, in place: their velocity and position in xf
        (12,) and reference in rf (4,) turned by -psi. x and y predict in this frame as if it did
        not turn (their models are exact there at hover on a rigid body, SPEC §1): the tilt is the
        roll and pitch, the tilt rates the body rates, which Design.decoupling keeps from spinning
        while the vehicle yaws, and the heading the yaw axis plans shrinks their tilt box
        (planned_shrink).

        psi and the yaw rate are what the yaw axis solves from (its filter's estimate, or its
        prediction over a glitch, else the measurement ya), held while its input is bad, so a yaw
        glitch cannot corrupt x and y. What x and y keep from the last sample is in the last psi's
        frame and turns by the change: their priors' body rates, tilt, velocity and position
        (jointly: each pair spans both axes; the tilt as the thrust's direction, (pitch, -roll)) and
        the governed references. Their disturbances are body-frame inputs and stay; plans hold no
        position.
        """
        yaw, ax, ay = (self.design.axes[a] for a in ("yaw", "x", "y"))
        psi = self.psi_frame
        if good:
            filtered = yaw.estimator is not None and (yaw.estimator.kind == "kalman" or glitch)
            e = self.xhat["yaw"] if filtered else ya
            psi, self.wz_frame = float(e[yaw.sub.output]), float(e[yaw.sub.velocity])
        turn = psi - self.psi_frame
        if "x" in self.prior and "y" in self.prior:      # a lone prior has no partner to turn with
            px, py = self.prior["x"], self.prior["y"]
            for i, j in ((ax.sub.velocity, ay.sub.velocity), (ax.sub.output, ay.sub.output)):
                px[i], py[j] = rotated(px[i], py[j], turn)
            # the tilt (pitch, -roll) and its rate (wy, -wx) turn as world pairs
            for i, j in ((ax.sub.states.index("pitch"), ay.sub.states.index("roll")), (RATE, RATE)):
                px[i], py[j] = rotated(px[i], py[j], -turn)
        if "x" in self.ref_gov and "y" in self.ref_gov:
            self.ref_gov["x"], self.ref_gov["y"] = rotated(self.ref_gov["x"], self.ref_gov["y"], turn)
        self.psi_frame = psi
        for i, j in (("vx", "vy"), ("px", "py")):
            xf[IDX[i]], xf[IDX[j]] = rotated(xf[IDX[i]], xf[IDX[j]], psi)
        rf[ax.ref_index], rf[ay.ref_index] = rotated(rf[ax.ref_index], rf[ay.ref_index], psi)

    def planned_shrink(self, x0: np.ndarray, ref: float, dist: float) -> np.ndarray:
        """(N-1,) the share of their tilt box x and y keep at x_1..x_{N-1}: heading_shrink of the
        turn the yaw axis' plan (just solved from x0) makes from now to each stage, so that a tilt x
        and y plan in the present heading's frame stays within the body's roll and pitch box in the
        heading of its stage."""
        ax = self.design.axes["yaw"]
        xs, _, _ = ax.target(ref, dist)
        turns = ax.planned_outputs(x0, xs, self.plan["yaw"][0]) - x0[ax.sub.output]
        return heading_shrink(turns)

    def decoupling(self) -> np.ndarray:
        """(4,) the axis inputs that cancel the body's turning (Design.decoupling) from the yaw rate
        of the frame and the body rates x and y solved from; 0 where either is missing (bad input)."""
        out = np.zeros(4)
        if "x" in self.rates and "y" in self.rates:
            cx, cy = self.design.decoupling
            out[AXES.index("x")] = cx * self.wz_frame * self.rates["y"]
            out[AXES.index("y")] = cy * self.wz_frame * self.rates["x"]
        return out

    def step(self, x: np.ndarray, ref: np.ndarray) -> StepResult:
        d = self.design
        x = np.asarray(x, dtype=float)
        ref = np.asarray(ref, dtype=float)
        v = np.zeros(4)
        status = np.zeros(4, dtype=int)
        iters = np.zeros(4, dtype=int)
        self.axis_us = [0.0] * 4          # wall time of each axis' solve, for benchmarks
        glitches = 0
        # plausibility of the values as measured: no frame turns a plausible state into an implausible one
        good = {a: input_ok(d.axes[a].bounds, d.axes[a].ref_bound, x[list(d.axes[a].sub.index)],
                            ref[d.axes[a].ref_index]) for a in AXES}
        heading = d.config.xy_frame == "heading"
        if heading:
            good["x"] = good["y"] = good["x"] and good["y"]      # either mixes both
        xf, rf = x.copy(), ref.copy()
        self.shrink = None
        for k in range(len(AXES)):
            i = (k + AXES.index("yaw")) % len(AXES)      # yaw first: x and y may work in its heading
            a = AXES[i]
            ax = d.axes[a]
            xa = xf[list(ax.sub.index)]
            r = rf[ax.ref_index]
            glitch = self.estimate(a, xa, good[a])
            glitches += glitch
            if heading and a == "yaw":
                self.to_heading(xa, good[a], glitch, xf, rf)
            if not good[a]:
                v[i], status[i] = self.us_last[a], st.BAD_INPUT
                if a in self.plan:
                    self.plan_age[a] += 1     # the plan stays aligned with time
                continue
            x0, dist = self.initial_state(a, xa, glitch)
            y = float(x0[ax.sub.output])
            if ax.wraps:
                r = y + float(wrap_angle(r - y))
            r = self.govern(a, r, y)
            t0 = time.perf_counter_ns()
            v[i], status[i], iters[i] = self.solve_axis(a, x0, r, dist)
            self.axis_us[i] = (time.perf_counter_ns() - t0) / 1e3
            if heading and a == "yaw":
                self.shrink = self.planned_shrink(x0, r, dist) if status[i] == st.SOLVED else None
            elif heading and a in ("x", "y"):
                self.rates[a] = float(x0[RATE])
        turning = self.decoupling() if heading else np.zeros(4)
        self.rates = {}
        v = v + turning
        u = merge_and_clip(d.patterns, d.us, v, d.config.plant.u_min, d.config.plant.u_max)
        for a in AXES:
            ax = d.axes[a]
            # the axis input the rotors receive, but what cancels the turning: what the models see
            applied = float(ax.split @ (u - d.us)) - turning[AXES.index(a)]
            acting = self.pending[a] if d.delay_steps else applied
            if a in self.xhat:
                self.prior[a] = ax.estimator.predict(self.xhat[a], acting)
            self.pending[a] = applied
        return StepResult(u, status, iters, self.d_hat(), glitches_rejected=glitches, v=v)
