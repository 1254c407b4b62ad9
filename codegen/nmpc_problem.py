"""Nonlinear MPC of SPEC §4: the problem, built once in CasADi (the IPOPT reference controller that
solves it from Python is quadmpc.firmware_sim.reference.ipopt).

    min  sum_{k<N} (x_k - x_ref)' Q (x_k - x_ref) + (u_k - us)' R (u_k - us)  [+ w sum_k (s_k roll + s_k pitch)]
    s.t. x_{k+1} = RK4(f, x_k, u_k, h),  x_0 = measured state,  u_min <= u_k <= u_max
         [soft roll/pitch: abs(angle of x_k) <= limit + s_k, s_k >= 0, k = 1..N-1; off when w = 0]

x_ref = [0..0, yaw at index 5, px py pz at 9..11] from ref = [px, py, pz, yaw]; the yaw reference is
first moved to the equivalent nearest the measured yaw (SPEC §3: yaw compared modulo 2π), and each
position reference is clamped to within max_position_error of the measured position (a reference
governor: farther references are approached at the pace of a max_position_error step; from hover,
IPOPT needs ~100 iterations for a 20 m error and does not converge in 200 for a 100 m one). There is
no terminal cost, so x_N enters nothing and is not a variable, and u_{N-1} (which only moves x_N)
is at hover in every solution.

Multiple shooting, one NLP for every solver that reads it (IPOPT here, the generated sqpmethod in
codegen.emit_nmpc):

    w = [u_0, x_1, u_1, x_2, ..., u_{N-2}, x_{N-1}, u_{N-1}, s_1 .. s_{N-1} (soft limits only)]
    g = [x_{k+1} - RK4(x_k, u_k), k = 0..N-2;  angle - s <= limit, angle + s >= -limit (soft only)]
    p = [x_0 (12), the reference the NLP sees (4)]  (nlp_parameter: positions clamped, yaw moved)

The dynamics enter through `map` of one RK4 stage, so the derivatives (and the generated C) are
loops over the stages rather than N copies of the RK4 expression.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from .config import Config, ConfigError, LimitsConfig, NmpcConfig, NmpcEkfConfig, PlantConfig
from .model import IDX, STATE_NAMES, common_hover, dynamics_casadi, wrap_angle

NX, NU = len(STATE_NAMES), 4
NP = NX + 4                      # parameters: x_0 and the reference [px, py, pz, yaw]
YAW, ROLL, PITCH = IDX["yaw"], IDX["roll"], IDX["pitch"]
POSITION = slice(IDX["px"], IDX["pz"] + 1)


@dataclass(frozen=True, eq=False)
class NmpcProblem:
    """The NLP of SPEC §4 as numbers: everything the IPOPT reference and the generated C share."""
    plant: PlantConfig
    limits: LimitsConfig         # plausibility limits of the input check (config [limits])
    N: int                       # number of inputs u_0..u_{N-1}
    h: float                     # s, RK4 step of the prediction
    Ts: float                    # s, control sample time (the warm start shifts by one stage per sample)
    Q: np.ndarray                # (12,) diagonal state weight
    R: np.ndarray                # (4,) diagonal input weight
    us: float                    # hover rotor command
    u_min: float                 # rotor limits
    u_max: float
    soft_weight: float           # exact-penalty weight of the soft roll/pitch limits; 0 = off
    soft_limit: float            # rad
    max_position_error: float    # m, per axis: the position reference the NLP sees is clamped to it
    settings: NmpcConfig         # config [nmpc]: the solvers read their settings (qp_*, sqp_*, ipopt_*) here
    model: str = "seed"          # the prediction model ([nmpc] model): "seed" or "rigid"
    delay_steps: int = 0         # [design] delay_steps: 1, the rti C plans from the state the command in
                                 # flight reaches a sample from now
    ekf: NmpcEkfConfig | None = None  # [nmpc] estimator = "ekf": the rti C plans from its EKF's estimate

    @property
    def soft(self) -> bool:
        return self.soft_weight > 0.0

    @property
    def nw(self) -> int:
        """Number of NLP variables."""
        return NU * self.N + NX * (self.N - 1) + (2 * (self.N - 1) if self.soft else 0)

    @property
    def ng(self) -> int:
        """Number of NLP constraint rows."""
        return NX * (self.N - 1) + (4 * (self.N - 1) if self.soft else 0)


def nmpc_problem(config: Config, N: int | None = None) -> NmpcProblem:
    """The NMPC problem of config [nmpc]; N overrides the horizon (tests use short ones)."""
    nm = config.nmpc
    N = nm.N if N is None else int(N)
    if N < 2:
        raise ValueError(f"NMPC horizon N = {N}: need N >= 2 (one state variable at least)")
    p = config.plant
    if config.delay_steps and nm.h != config.Ts:
        raise ConfigError(f"'design.delay_steps' = {config.delay_steps} with 'nmpc.h' = {nm.h} s: the NMPC predicts "
                          f"the command in flight over one RK4 step, so h must be the sample time ({config.Ts} s)")
    return NmpcProblem(plant=p, limits=config.limits, N=N, h=nm.h, Ts=config.Ts,
                       Q=np.full(NX, nm.Q), R=np.full(NU, nm.R), us=common_hover(p),
                       u_min=p.u_min, u_max=p.u_max, soft_weight=nm.soft_angle_weight,
                       soft_limit=nm.soft_angle_limit,
                       max_position_error=nm.max_position_error,
                       settings=nm, model=nm.model, delay_steps=config.delay_steps, ekf=config.nmpc_ekf)


def rk4(plant: PlantConfig, h: float, model: str = "seed") -> ca.Function:
    """One RK4 step of the dynamics of `model` (codegen.model.VEHICLE_MODELS: "seed", SPEC §1's;
    "rigid"): 'quad_nmpc_rk4'(x[12], u[4]) -> x_next[12], h in s."""
    f = dynamics_casadi(plant, model)
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    k1 = f(x, u)
    k2 = f(x + 0.5 * h * k1, u)
    k3 = f(x + 0.5 * h * k2, u)
    k4 = f(x + h * k3, u)
    xn = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("quad_nmpc_rk4", [x, u], [xn], ["x", "u"], ["x_next"])


NS = NX + NU                     # EKF state: [x (12), d (4)], d the input disturbance of each rotor


def ekf_prediction(plant: PlantConfig, Ts: float, model: str = "seed") -> ca.Function:
    """The EKF's prediction over one sample on the NMPC's model: 'quad_nmpc_ekf_predict'(s[16], u[4])
    -> (s_next[16], F[16x16] dense column-major), s = [x; d], the plant seeing u + d (a rotor bias or
    gain error) and d constant: s_next = [RK4(x, u + d, Ts); d], F = d s_next / d s."""
    F = rk4(plant, Ts, model)
    s = ca.SX.sym("s", NS)
    u = ca.SX.sym("u", NU)
    d = s[NX:]
    sn = ca.vertcat(F(s[:NX], u + d), d)
    return ca.Function("quad_nmpc_ekf_predict", [s, u], [sn, ca.densify(ca.jacobian(sn, s))], ["s", "u"],
                       ["s_next", "F"])


@dataclass(frozen=True)
class AEntry:
    """One structural nonzero A[row, col] of the RK4 state Jacobian: either varying, stored at a[var]
    of the linearization's output, or a constant `value` (the identity of the angle, velocity and
    position integrators, h on the position-velocity coupling) that is never computed or stored."""
    row: int
    col: int
    var: int | None
    value: float | None


def rk4_jacobian(plant: PlantConfig, h: float, model: str = "seed") -> tuple[ca.Function, tuple[AEntry, ...]]:
    """'quad_nmpc_rk4_jac'(x[12], u[4]) -> (x_next[12], a[na], B[12x4] dense column-major), and the
    structure of A = d x_next / d x (its structural nonzeros in column-major order): a holds the
    varying ones. The dynamics chain integrators (angles from rates, positions from velocities) and
    on the seed model yaw enters nothing, so A has 58 structural nonzeros of 144, 12 of them constant
    (on the rigid body the yaw turns the thrust and the Euler rates couple: more)."""
    F = rk4(plant, h, model)
    x = ca.SX.sym("x", NX)
    u = ca.SX.sym("u", NU)
    xn = F(x, u)
    A = ca.jacobian(xn, x)
    B = ca.densify(ca.jacobian(xn, u))
    rows, cols = A.sparsity().row(), A.sparsity().get_col()
    entries, varying = [], []
    for n in range(A.nnz()):
        e = A.nz[n]
        if e.is_constant():
            entries.append(AEntry(int(rows[n]), int(cols[n]), None, float(ca.DM(e))))
        else:
            entries.append(AEntry(int(rows[n]), int(cols[n]), len(varying), None))
            varying.append(e)
    fun = ca.Function("quad_nmpc_rk4_jac", [x, u], [xn, ca.vertcat(*varying), B], ["x", "u"], ["x_next", "a", "B"])
    return fun, tuple(entries)


def dense_a(structure: tuple[AEntry, ...], a) -> np.ndarray:
    """A (12, 12) from the varying nonzeros `a` of rk4_jacobian and its structure."""
    a = np.asarray(a, dtype=float).ravel()
    A = np.zeros((NX, NX))
    for e in structure:
        A[e.row, e.col] = e.value if e.var is None else a[e.var]
    return A


@dataclass(frozen=True, eq=False)
class Nlp:
    """The multiple-shooting NLP (layout in the module docstring) with its bounds."""
    problem: NmpcProblem
    nlp: dict                    # CasADi {'x', 'p', 'f', 'g'} (MX)
    lbw: np.ndarray              # (nw,)
    ubw: np.ndarray
    lbg: np.ndarray              # (ng,)
    ubg: np.ndarray
    kkt: ca.Function             # 'quad_nmpc_kkt'(w, p, lam_w, lam_g) -> KKT residual (inf-norm)


def layout(prob: NmpcProblem) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Index arrays into w: U (N, 4), X (N-1, 12) (x_1..x_{N-1}), S (N-1, 2) (empty when not soft)."""
    N = prob.N
    stage = np.arange(N - 1)[:, None] * (NU + NX)
    U = np.vstack((stage + np.arange(NU), [(N - 1) * (NU + NX) + np.arange(NU)]))
    X = stage + NU + np.arange(NX)
    base = NU * N + NX * (N - 1)
    S = base + np.arange(2 * (N - 1)).reshape(N - 1, 2) if prob.soft else np.zeros((0, 2), int)
    return U, X, S


def build_nlp(prob: NmpcProblem) -> Nlp:
    """The NLP of the module docstring for `prob`."""
    N = prob.N
    F = rk4(prob.plant, prob.h, prob.model)
    p = ca.MX.sym("p", NP)
    Z = ca.MX.sym("z", NU + NX, N - 1)           # column k: [u_k; x_{k+1}], k = 0..N-2
    u_last = ca.MX.sym("u_last", NU)
    U = ca.horzcat(Z[:NU, :], u_last)             # (4, N)
    X = Z[NU:, :]                                 # (12, N-1): x_1..x_{N-1}
    Xall = ca.horzcat(p[:NX], X)                  # (12, N):   x_0..x_{N-1}
    xref = ca.vertcat(ca.DM.zeros(YAW), p[15], ca.DM.zeros(9 - YAW - 1), p[12:15])
    E = Xall - ca.repmat(xref, 1, N)
    J = ca.sum2(ca.mtimes(ca.DM(prob.Q).T, E * E)) + ca.sum2(ca.mtimes(ca.DM(prob.R).T, (U - prob.us) ** 2))
    g = [ca.vec(X - F.map(N - 1)(Xall[:, :N - 1], U[:, :N - 1]))]
    w = [ca.vec(Z), u_last]
    ng_dyn = NX * (N - 1)
    lbg, ubg = [np.zeros(ng_dyn)], [np.zeros(ng_dyn)]
    if prob.soft:
        S = ca.MX.sym("s", 2, N - 1)
        ang = X[ROLL:PITCH + 1, :]
        J += prob.soft_weight * ca.sum1(ca.sum2(S))
        g += [ca.vec(ang - S), ca.vec(ang + S)]
        n = 2 * (N - 1)
        lbg += [np.full(n, -np.inf), np.full(n, -prob.soft_limit)]
        ubg += [np.full(n, prob.soft_limit), np.full(n, np.inf)]
        w.append(ca.vec(S))
    wv = ca.vertcat(*w)
    gv = ca.vertcat(*g)
    lbw = np.full(prob.nw, -np.inf)
    ubw = np.full(prob.nw, np.inf)
    iu, _, isl = layout(prob)
    lbw[iu.ravel()], ubw[iu.ravel()] = prob.u_min, prob.u_max
    lbw[isl.ravel()] = 0.0
    lbg, ubg = np.concatenate(lbg), np.concatenate(ubg)
    nlp = {"x": wv, "p": p, "f": J, "g": gv}
    return Nlp(prob, nlp, lbw, ubw, lbg, ubg, _kkt_function(nlp, lbw, ubw, lbg, ubg))


def _kkt_function(nlp: dict, lbw, ubw, lbg, ubg) -> ca.Function:
    """KKT residual max(stationarity, primal violation, complementarity), inf-norms, CasADi signs.

    Multipliers as IPOPT and sqpmethod return them: lam > 0 on an active upper bound, < 0 on a
    lower one. Complementarity is counted on finite bounds only.
    """
    w, p, g = nlp["x"], nlp["p"], nlp["g"]
    lam_w = ca.MX.sym("lam_w", w.shape[0])
    lam_g = ca.MX.sym("lam_g", g.shape[0])
    grad = ca.gradient(nlp["f"], w) + ca.jtimes(g, w, lam_g, True) + lam_w
    parts = [ca.norm_inf(grad)]

    def bounded(v, lam, lo, hi):
        out = []
        lo_f, hi_f = np.isfinite(lo), np.isfinite(hi)
        if lo_f.any():
            i = np.flatnonzero(lo_f).tolist()
            out += [ca.mmax(ca.fmax(lo[i] - v[i], 0)), ca.mmax(ca.fmax(-lam[i], 0) * ca.fabs(v[i] - lo[i]))]
        if hi_f.any():
            i = np.flatnonzero(hi_f).tolist()
            out += [ca.mmax(ca.fmax(v[i] - hi[i], 0)), ca.mmax(ca.fmax(lam[i], 0) * ca.fabs(hi[i] - v[i]))]
        eq = np.flatnonzero(lo_f & hi_f & (lo == hi)).tolist()
        if eq:
            out.append(ca.norm_inf(v[eq] - lo[eq]))
        return out

    parts += bounded(w, lam_w, lbw, ubw) + bounded(g, lam_g, lbg, ubg)
    r = parts[0]
    for part in parts[1:]:
        r = ca.fmax(r, part)
    return ca.Function("quad_nmpc_kkt", [w, p, lam_w, lam_g], [r], ["w", "p", "lam_w", "lam_g"], ["kkt"])


def nlp_parameter(prob: NmpcProblem, x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """p (16,) = [x (12), ref (4)] with the yaw reference moved to the equivalent nearest x's yaw and
    each position reference clamped to within prob.max_position_error (m) of x's position."""
    p = np.concatenate((np.asarray(x, dtype=float), np.asarray(ref, dtype=float)))
    pos = p[POSITION]
    D = prob.max_position_error
    p[12:15] = pos + np.clip(p[12:15] - pos, -D, D)
    p[15] = p[YAW] + float(wrap_angle(p[15] - p[YAW]))
    return p


def input_ok(limits: LimitsConfig, x: np.ndarray, ref: np.ndarray) -> bool:
    """x (12,) and ref (4,) finite and inside the plausibility limits of config [limits]."""
    x = np.asarray(x, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(ref))):
        return False
    bound = state_bounds(limits)
    return bool(np.all(np.abs(x) <= bound) and np.all(np.abs(ref) <= reference_bounds(limits)))


def state_bounds(limits: LimitsConfig) -> np.ndarray:
    """(12,) plausibility bound on abs(x) per state (rad/s, rad, m/s, m)."""
    L = limits
    return np.array([L.max_abs_rate] * 3 + [L.max_abs_angle, L.max_abs_angle, L.max_abs_yaw]
                    + [L.max_abs_velocity] * 3 + [L.max_abs_position] * 3)


def reference_bounds(limits: LimitsConfig) -> np.ndarray:
    """(4,) plausibility bound on abs(ref): positions in m, yaw in rad."""
    L = limits
    return np.array([L.max_abs_position] * 3 + [L.max_abs_yaw])


def hover_guess(prob: NmpcProblem, x: np.ndarray) -> np.ndarray:
    """Initial w (nw,): every input at hover, every state at x, slacks 0."""
    w = np.zeros(prob.nw)
    iu, ix, _ = layout(prob)
    w[iu] = prob.us
    w[ix] = np.asarray(x, dtype=float)
    return w


def shift(prob: NmpcProblem, w: np.ndarray, lam_w: np.ndarray, lam_g: np.ndarray):
    """The plan one sample later: every stage moves one forward; the new last input is hover with a
    zero multiplier, the new last state (and its slack, multipliers) repeats the old last one.

    The generated C shifts exactly the same way. Returns (w, lam_w, lam_g) as new arrays.
    """
    N = prob.N
    iu, ix, isl = layout(prob)
    w, lam_w, lam_g = w.copy(), lam_w.copy(), lam_g.copy()
    for idx in (iu, ix, isl):
        if len(idx):
            w[idx[:-1]] = w[idx[1:]]
            lam_w[idx[:-1]] = lam_w[idx[1:]]
    w[iu[-1]] = prob.us
    lam_w[iu[-1]] = 0.0
    blocks = [(0, NX)]
    if prob.soft:
        blocks += [(NX * (N - 1), 2), (NX * (N - 1) + 2 * (N - 1), 2)]
    for start, size in blocks:
        rows = lam_g[start:start + size * (N - 1)].reshape(N - 1, size)
        rows[:-1] = rows[1:].copy()
    return w, lam_w, lam_g


def first_input(prob: NmpcProblem, w: np.ndarray) -> np.ndarray:
    """u_0 (4,) of a solution w."""
    return np.asarray(w[:NU], dtype=float).copy()


def plan_inputs(prob: NmpcProblem, w: np.ndarray) -> np.ndarray:
    """u_0..u_{N-1} (N, 4) of w."""
    iu, _, _ = layout(prob)
    return np.asarray(w, dtype=float)[iu]


def ipopt_solver(nlp: Nlp, tol: float, max_iter: int) -> ca.Function:
    """IPOPT on the NLP, set up for warm starts from a shifted primal-dual solution.

    expand=True evaluates the NLP in CasADi's SX virtual machine (same function, faster).
    """
    opts = {
        "expand": True, "print_time": False, "error_on_fail": False,
        "ipopt": {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter,
                  "warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
                  "warm_start_bound_frac": 1e-9, "warm_start_slack_bound_push": 1e-9,
                  "warm_start_slack_bound_frac": 1e-9, "warm_start_mult_bound_push": 1e-9,
                  "mu_init": 1e-6},
    }
    return ca.nlpsol("quad_nmpc_ipopt", "ipopt", nlp.nlp, opts)
