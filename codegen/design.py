"""The whole offline design: config -> four subsystem MPCs and their estimators, as frozen data.

Per axis: ZOH model, LQR terminal law and cost, estimator (a Kalman filter of the state and an input
disturbance, or z's observer), maximal invariant terminal set, steady-state target map and the
condensed QP. Every number that later enters a QP or the C is rounded to
config.round_digits significant digits here, once, so Python and C read the same values.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from .active_set import LONG_QP, ActiveSetQp, active_set_qp, factored
from .config import AXES, Config, ConfigError, override
from .estimator import Estimator, kalman_filter, output_observer
from .input_box import InputBox, input_box
from .invariant_set import InvariantSetResult, NotFinitelyDetermined, max_invariant_set
from .lqr import dlqr
from .model import Subsystem, decompose, hover_input, split_rows
from .mpc_qp import MpcQp, build_qp, round_sig
from .osqp_setup import osqp_settings
from .polytope import Polytope, box
from .steady_state import TargetMap, target_map


@dataclass(frozen=True, eq=False)
class AxisDesign:
    name: str
    sub: Subsystem
    N: int
    max_iter: int              # ADMM iteration cap per control step
    reference_step: float      # governor: largest move of the reference per step (m, rad); 0 = off
    Q: np.ndarray              # (n, n)
    R: float
    K: np.ndarray              # (1, n), LQR law v = K x
    P: np.ndarray              # (n, n), DARE solution, terminal cost
    input_lo: float            # box of v the MPC uses
    input_hi: float
    state_min: np.ndarray      # (n,) as configured (the QP uses them tightened by state_margin)
    state_max: np.ndarray
    state_margin: np.ndarray   # (n,) tightening of the state box in the QP: angle_margin, plus
                               # angle_margin_sigmas sigma of the estimate where the MPC solves from it
    estimator: Estimator | None    # on [x; d] (kalman: every axis; observer: z only)
    d_max: float               # largest abs(d) the target compensates (0 without an estimator)
    tightening: float          # largest abs(us) the target may demand; Xf is designed for it
    Xf: InvariantSetResult     # terminal set in deviation coordinates
    target: TargetMap
    qp: MpcQp
    osqp: dict                 # the OSQP settings its solver carries (codegen.osqp_setup)
    active_set: ActiveSetQp    # the QP as the dual active-set solver takes it, its cap and tolerances
    bounds: np.ndarray         # (n,) plausibility limit per state (config [limits]); beyond: bad input
    ref_bound: float           # plausibility limit of the axis reference
    wraps: bool                # the output is an angle, compared modulo 2π (yaw)
    ref_index: int             # the axis' entry in the reference [px, py, pz, yaw]
    split: np.ndarray          # (4,) the axis input in rotor deviations, v = split · (u − us): the
                               # axis' row of the merge's inverse (codegen.model.split_rows)
    degraded: ActiveSetQp | None = None    # the active-set QP with config [degraded]'s angle bound
                                           # (x, y: the same rows and matrices, other el / eu); None: off
    degraded_level: int = 0    # the estimator's gain level (Estimator.update) from which it solves
    degraded_hold: int = 0     # and down to which it keeps solving it, once entered (degraded_now)
    degraded_qp: MpcQp | None = None       # the QP `degraded` is the active-set form of

    def degraded_now(self, level: int, before: bool) -> bool:
        """Whether the axis solves its degraded QP after an update at gain `level` (before: whether
        it did): from degraded_level on, and once there down to degraded_hold. Under steady noise the
        adaptation's level dips by one for a few samples at a time; each return to the nominal bound
        would take away the tilt that braking needs."""
        return self.degraded is not None and (level >= self.degraded_level or (before and level >= self.degraded_hold))

    @property
    def pattern(self) -> np.ndarray:
        """(4,) rotor pattern T: u = us + T v."""
        return self.sub.T

    def planned_outputs(self, x0: np.ndarray, xs: np.ndarray, z: np.ndarray) -> np.ndarray:
        """(N-1,) the output at x_1..x_{N-1} of the plan z (the QP's solution) from x0 to the target
        xs, by the model: dx+ = A dx + B (K dx + c)."""
        A, B, K = self.sub.A, self.sub.B[:, 0], self.K[0]
        dx = np.asarray(x0, dtype=float) - xs
        out = np.empty(self.qp.N - 1)
        for k in range(self.qp.N - 1):
            dx = A @ dx + B * (K @ dx + z[k])
            out[k] = dx[self.sub.output] + xs[self.sub.output]
        return out


@dataclass(frozen=True, eq=False)
class Design:
    config: Config
    us: np.ndarray             # (4,) hover rotor commands
    box: InputBox
    axes: dict                 # axis -> AxisDesign
    delay_steps: int           # samples between computing a command and the rotors receiving it

    @property
    def decoupling(self) -> tuple[float, float]:
        """(cx, cy): the x and y inputs that cancel the body's turning, v_x += cx wz wx and v_y += cy wz
        wy (wz the yaw rate, wx wy the body rates about x and y, rad/s).

        Yawing at wz, a rigid body's rates about x and y turn in its own frame (Euler's equations:
        wx' = (Iyy - Izz) / Ixx wy wz, wy' = (Izz - Ixx) / Iyy wx wz) and the body frame turns
        under them: seen from a frame that does not turn, the tilt rates of the x and y models spin
        at about Izz / Ixx wz, and the two axes exchange their tilt. These inputs make the body rates
        about x and y keep their direction in the world instead (wx' = wz wy, wy' = -wz wx in the
        body), so x and y stay two independent subsystems in the frame of the heading at each solve,
        however fast the vehicle yaws. The design's diagonal inertia."""
        ixx, iyy, izz = self.config.plant.inertia
        bx, by = (float(self.axes[a].sub.Bc[0, 0]) for a in ("x", "y"))
        return -(iyy + izz - ixx) / iyy / bx, (ixx - iyy + izz) / ixx / by

    @property
    def patterns(self) -> np.ndarray:
        """(4 axes, 4 rotors) rotor patterns in AXES order: u = us + patterns' v."""
        return np.array([self.axes[a].pattern for a in AXES])


# A planned turn below this (rad) shrinks no tilt box: it would by under 0.1 % (3.5e-5 rad of the
# seed's 2 deg), far inside the bound's tightening by the angle estimate's sigma, and the C skips
# the work of moving the bounds in the steps that hold a heading.
TURN_NEGLIGIBLE = 1e-3


def heading_shrink(turns: np.ndarray) -> np.ndarray:
    """(N-1,) the share of their tilt box the x and y QPs keep at x_1..x_{N-1} while the heading turns
    by `turns` (rad, from the heading they solve in): 1 / (|cos| + |sin|), the largest box whose
    turned copy stays inside the body's box of roll and pitch; 1 below TURN_NEGLIGIBLE."""
    t = np.asarray(turns, dtype=float)
    share = 1.0 / np.sqrt(1.0 + np.abs(np.sin(2.0 * t)))    # (|cos| + |sin|)^2 = 1 + |sin 2t|: one sine
    return np.where(np.abs(t) < TURN_NEGLIGIBLE, 1.0, share)


def plausibility_bounds(config: Config, sub: Subsystem) -> tuple[np.ndarray, float]:
    """(limit per state of the subsystem (n,), limit of its reference) from config [limits]:
    finite input beyond them is rejected as bad input."""
    lim = config.limits
    by_kind = {"w": lim.max_abs_rate, "v": lim.max_abs_velocity, "p": lim.max_abs_position}
    bounds = []
    for s in sub.states:
        if s in ("roll", "pitch"):
            bounds.append(lim.max_abs_angle)
        elif s == "yaw":
            bounds.append(lim.max_abs_yaw)
        else:
            bounds.append(by_kind[s[0]])
    ref_bound = lim.max_abs_yaw if sub.name == "yaw" else lim.max_abs_position
    return np.array(bounds), ref_bound


def _estimator(config: Config, sub: Subsystem) -> Estimator | None:
    """The axis' estimator, its matrices rounded like every design result (None: kind "observer"
    on an axis other than z)."""
    es, sensors = config.estimator, config.sensors
    sensor_sigma = np.array([sensors.sigma(s) for s in sub.states])
    if es.kind == "kalman":
        e = kalman_filter(sub.A, sub.B, sensor_sigma, es.input_sigma, es.disturbance_sigma)
    elif sub.name == "z":
        e = output_observer(sub.A, sub.B, sub.C, config.observer.poles, sensor_sigma[sub.output],
                            es.input_sigma, es.disturbance_sigma)
    else:
        return None
    r = lambda m: round_sig(m, config.round_digits)      # noqa: E731
    wrap = sub.output if sub.states[sub.output] == "yaw" else -1
    sigma = r(e.innovation_sigma)
    gate = np.where(e.Ca[:, sub.output] != 0, r(es.gate_sigmas * sigma), np.inf)    # the output's innovation
    est = Estimator(e.kind, r(e.Aa), r(e.Ba), r(e.Ca), r(e.L), e.posterior_sigma, sigma, wrap, gate,
                    es.reinit_after)
    noise_levels = es.noise_levels if sub.velocity != 0 else 0     # x, y: an angle, a velocity and a position
    if es.kind != "kalman" or sub.states[0] not in ("wx", "wy", "wz") or not es.rate_levels + noise_levels:
        return est
    # the gains at the rate sigma x 2^j (j >= 1; e is j = 0), then at every sigma x 2^j with d's
    # random walk x 2^(j/2); the rate levels' predicted rate innovation variances, the noise levels'
    # innovation variances over the angle, velocity and position rows, relative to e's
    scale = np.ones(len(sub.states))
    rate_banks = []
    for j in range(1, es.rate_levels + 1):
        scale[0] = 2.0 ** j
        rate_banks.append(kalman_filter(sub.A, sub.B, scale * sensor_sigma, es.input_sigma, es.disturbance_sigma))
    noise_banks = [kalman_filter(sub.A, sub.B, 2.0 ** j * sensor_sigma, es.input_sigma,
                                 es.disturbance_sigma * 2.0 ** (j / 2)) for j in range(1, noise_levels + 1)]
    m = len(sigma)
    weight = np.concatenate(([0.0], 1.0 / ((m - 1) * sigma[1:] ** 2)))
    return replace(est, bank_L=r(np.array([b.L for b in rate_banks + noise_banks])),
                   rate_threshold=r(np.array([b.innovation_sigma[0] for b in rate_banks]) ** 2),
                   noise_threshold=r(np.array([np.mean((b.innovation_sigma[1:] / sigma[1:]) ** 2)
                                               for b in noise_banks])),
                   noise_weight=r(weight), forgetting=es.rate_forgetting)


STABLE = 1.0 - 1e-9        # largest closed-loop spectral radius that counts as stabilizing


def _lqr(sub: Subsystem, Q: np.ndarray, R: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(K, P, closed-loop spectral radius) of the axis LQR; a ConfigError naming Q and R when no
    stabilizing LQR exists (a zero weight on a state that the other weights do not observe)."""
    keys = f"'axes.{sub.name}.Q' / 'axes.{sub.name}.R'"
    try:
        K, P = dlqr(sub.A, sub.B, Q, np.array([[R]]))
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ConfigError(f"{keys}: axis {sub.name} has no stabilizing LQR ({exc}); Q must weight the "
                          "output (position or yaw) so that every mode is seen") from exc
    finite = bool(np.all(np.isfinite(K)) and np.all(np.isfinite(P)))
    radius = float(np.abs(np.linalg.eigvals(sub.A + sub.B @ K)).max()) if finite else math.inf
    if radius >= STABLE:
        raise ConfigError(f"{keys}: the LQR of axis {sub.name} does not stabilize it (closed-loop spectral "
                          f"radius {radius:.6g}); Q must weight the output (position or yaw) so that every "
                          "mode is seen")
    return K, P, radius


def disturbance_room(config: Config, name: str, lo: float, hi: float) -> float:
    """d_max of axis `name`, input units: [axes] d_max, else d_share of the axis box [lo, hi] the design
    uses (min(-lo, hi), rounded like every design number). A ConfigError naming the key, its value and
    the largest workable one when the target would need the whole box to hold the disturbance."""
    ac = config.axes[name]
    room = min(-lo, hi)
    if ac.d_max is None:
        return float(round_sig(ac.d_share * room, config.round_digits))
    if ac.d_max >= room:
        source = "the LP box of 'design.input_box' = 'lp'" if config.input_box == "lp" else f"'axes.{name}.input_lo/input_hi'"
        raise ConfigError(f"'axes.{name}.d_max' = {ac.d_max!r} leaves no input to steer with: the axis box is "
                          f"[{lo:.6g}, {hi:.6g}] ({source}), so d_max must be below "
                          f"{room:.6g}; e.g. d_share = 0.33 gives {round_sig(room / 3, 3):g} (or raise the box)")
    return ac.d_max


def _workable_Ts(config: Config, name: str) -> str:
    """', e.g. 'design.Ts' = T' with the smallest T of a few steps of 1.5x above config.Ts at which
    axis `name`'s terminal set is determined, else ''."""
    for k in range(1, 7):
        Ts = float(f"{config.Ts * 1.5 ** k:.2g}")
        trial = override(config, {"design": {"Ts": Ts}})
        ib = input_box(trial)
        try:
            _axis(trial, decompose(trial.plant, Ts)[name], float(ib.lo[name]), float(ib.hi[name]), np.zeros(4),
                  suggest=False)
        except ConfigError:
            continue
        return f", e.g. 'design.Ts' = {Ts:g}"
    return ""


def _axis(config: Config, sub: Subsystem, lo: float, hi: float, split: np.ndarray,
          suggest: bool = True) -> AxisDesign:
    """One axis' design; suggest: a terminal set too slow to determine names a Ts that works (the
    trials of that search do not search again)."""
    ac = config.axes[sub.name]
    digits = config.round_digits
    est = _estimator(config, sub)
    d_max = disturbance_room(config, sub.name, lo, hi) if est is not None else 0.0
    Q = ac.Q_matrix
    K, P, radius = _lqr(sub, Q, ac.R)
    K, P = round_sig(K, digits), round_sig(P, digits)
    smin, smax = np.array(ac.state_min), np.array(ac.state_max)
    tmap = target_map(sub.A, sub.B, sub.C, 1.0, smin, smax, lo, hi)
    if abs(tmap.Mr[-1]) > 1e-12:
        raise ValueError(f"axis {sub.name}: holding a reference needs input; Xf tightening undefined")
    # us = Md_u d: an axis with a disturbance estimate needs up to this much input at steady state.
    tightening = abs(tmap.Md[-1]) * d_max
    margin = np.full(len(sub.states), config.osqp.angle_margin)
    if est is not None and est.kind == "kalman":
        margin = round_sig(margin + config.estimator.angle_margin_sigmas * est.posterior_sigma[:-1], digits)
    tight = [j for j in range(len(sub.states)) if not smin[j] + margin[j] < 0.0 < smax[j] - margin[j]]
    if tight:
        j = tight[0]
        raise ConfigError(f"'axes.{sub.name}.state_min/state_max'[{j}] = [{smin[j]:g}, {smax[j]:g}] ({sub.states[j]}) "
                          f"leaves nothing inside the QP's margin of {margin[j]:.6g} ('osqp.angle_margin' plus "
                          f"'estimator.angle_margin_sigmas' sigma of the estimate): widen it beyond +-{margin[j]:.3g}")
    # Xf inside the QP's (tightened) state box: the fallback's governed LQR keeps the estimate there
    X = box(smin + margin, smax - margin).intersect(
        Polytope(np.vstack((K, -K)), np.array([hi - tightening, -(lo + tightening)])))
    try:
        Xf = max_invariant_set(sub.A + sub.B @ K, X)
    except NotFinitelyDetermined as exc:
        raise ConfigError(f"'axes.{sub.name}.Q' / 'axes.{sub.name}.R' / 'design.Ts': the terminal set of axis "
                          f"{sub.name} cannot be computed ({exc}): its LQR closed loop is too slow (spectral "
                          f"radius {radius:.6g} at Ts = {config.Ts:.6g} s); weight Q more against R, or raise "
                          f"Ts{_workable_Ts(config, sub.name) if suggest else ''}") from exc
    Hf, hf = round_sig(Xf.Xf.H, digits), round_sig(Xf.Xf.h, digits)
    Xf = InvariantSetResult(Polytope(Hf, hf), Xf.iterations, Xf.rows_before, Xf.rows_after, Xf.lp_count)
    weight = float(ac.R + (sub.B.T @ P @ sub.B)[0, 0])
    qp = build_qp(sub.name, round_sig(sub.A, digits), round_sig(sub.B, digits), K, ac.N,
                  lo, hi, smin + margin, smax - margin, Xf.Xf, weight, config.soft.weights, digits)
    step = ac.reference_rate * config.Ts if math.isfinite(ac.reference_rate) else 0.0
    bounds, ref_bound = plausibility_bounds(config, sub)
    cap, tolerances = config.active_set.max_iter[sub.name], config.active_set.tolerances
    nominal = active_set_qp(qp, cap, tolerances)
    degraded = wide_qp = None
    if config.degraded.noise_level and est is not None and est.noise_levels:
        # the same QP with the angle rows at the degraded bound; Xf, inside the nominal box, stays
        # admissible and invariant inside the wider one, so only the rows' bounds change
        angle = [j for j, s in enumerate(sub.states) if s in ("roll", "pitch")]
        wide = config.degraded.max_abs_angle
        if wide < max(np.max(-smin[angle]), np.max(smax[angle])):
            raise ConfigError(f"'degraded.max_abs_angle' = {wide!r} must be at least the angle bound of "
                              f"'axes.{sub.name}.state_min' / 'state_max' ({np.max(smax[angle]):g}): it widens it")
        wmin, wmax = smin.copy(), smax.copy()
        wmin[angle], wmax[angle] = -wide, wide
        wide_qp = build_qp(sub.name, round_sig(sub.A, digits), round_sig(sub.B, digits), K, ac.N,
                           lo, hi, wmin + margin, wmax - margin, Xf.Xf, weight, config.soft.weights, digits)
        degraded = active_set_qp(wide_qp, cap, tolerances)
        if not all(np.array_equal(getattr(degraded, f), getattr(nominal, f)) for f in ("G", "M", "E", "rinv", "zc")):
            raise ValueError(f"axis {sub.name}: the degraded QP's rows differ from the nominal one's")
    return AxisDesign(sub.name, sub, ac.N, ac.max_iter, step, Q, ac.R, K, P, lo, hi, smin, smax, margin, est,
                      d_max, tightening, Xf, tmap, qp, osqp_settings(config, sub.name), nominal,
                      bounds, ref_bound, wraps=sub.states[sub.output] == "yaw", ref_index=AXES.index(sub.name),
                      split=split, degraded=degraded, degraded_qp=wide_qp,
                      degraded_level=est.rate_levels + config.degraded.noise_level if degraded else 0,
                      degraded_hold=est.rate_levels + config.degraded.hold_level if degraded else 0)


def design(config: Config) -> Design:
    """Run the full offline design for `config`."""
    subs = decompose(config.plant, config.Ts)
    ib = input_box(config)
    S = split_rows(np.array([subs[a].T for a in AXES]))
    axes = {a: _axis(config, subs[a], float(ib.lo[a]), float(ib.hi[a]), S[i]) for i, a in enumerate(AXES)}
    if max(ax.active_set.nc for ax in axes.values()) > LONG_QP:
        axes = {a: replace(ax, active_set=factored(ax.active_set, ax.qp),
                           degraded=ax.degraded and factored(ax.degraded, ax.degraded_qp)) for a, ax in axes.items()}
    return Design(config, hover_input(config.plant), ib, axes, config.delay_steps)


def _list(a) -> list:
    return np.asarray(a, dtype=float).tolist()


def to_json(d: Design) -> dict:
    """design.json: every artefact a user inspects, matrices as nested lists (SPEC units)."""
    axes = {}
    for name, ax in d.axes.items():
        S = box(ax.state_min, ax.state_max)
        axes[name] = {
            "states": list(ax.sub.states),
            "rotor_pattern": _list(ax.sub.T),
            "A": _list(round_sig(ax.sub.A, d.config.round_digits)),
            "B": _list(round_sig(ax.sub.B, d.config.round_digits)),
            "C": _list(ax.sub.C),
            "Q": _list(ax.Q), "R": [[ax.R]], "N": ax.N,
            "K": _list(ax.K), "P": _list(ax.P),
            "input_box": {"lo": ax.input_lo, "hi": ax.input_hi},
            "state_constraints": {"H": _list(S.H), "h": _list(S.h)},
            "Xf": {"H": _list(ax.Xf.Xf.H), "h": _list(ax.Xf.Xf.h),
                   "stats": ax.Xf.stats, "input_tightening": ax.tightening},
            "target": {"Mr": _list(ax.target.Mr), "Md": _list(ax.target.Md)},
            "qp": {"variables": ax.qp.nz, "constraints": ax.qp.nc,
                   "rows": {k: [b.start, b.stop] for k, b in ax.qp.rows.items()},
                   "state_margin": _list(ax.state_margin)},
            "estimator": None if ax.estimator is None else {
                "kind": ax.estimator.kind, "states": list(ax.sub.states) + ["d"], "d_max": ax.d_max,
                "A": _list(ax.estimator.Aa), "B": _list(ax.estimator.Ba), "C": _list(ax.estimator.Ca),
                "L": _list(ax.estimator.L), "posterior_sigma": _list(ax.estimator.posterior_sigma),
                "innovation_sigma": _list(ax.estimator.innovation_sigma),
                "bank_L": _list(ax.estimator.bank_L) if ax.estimator.levels else [],
                "rate_threshold": _list(ax.estimator.rate_threshold) if ax.estimator.levels else [],
                "noise_threshold": _list(ax.estimator.noise_threshold) if ax.estimator.levels else [],
                "noise_weight": _list(ax.estimator.noise_weight) if ax.estimator.levels else []},
        }
    return {
        "config_hash": d.config.hash,
        "Ts": d.config.Ts,
        "hover_input": _list(d.us),
        "input_box": {"source": d.box.source, "lo": {k: float(v) for k, v in d.box.lo.items()},
                      "hi": {k: float(v) for k, v in d.box.hi.items()},
                      "rotor_min": d.box.rotor_min, "rotor_max": d.box.rotor_max},
        "delay_steps": d.delay_steps,
        "axes": axes,
    }
