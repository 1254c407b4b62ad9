"""Quadcopter model: nonlinear dynamics (CasADi and numpy), trim, linearization, ZOH, subsystems.

State x = [wx wy wz, roll pitch yaw, vx vy vz, px py pz] (rad/s, rad, m/s, m); input u = the four
rotor commands. Dynamics of SPEC §1: w' = I^-1(-w x Iw + M), theta' = W(theta) w, v' = (-m g e_z +
F R e_z)/m, p' = v, with [F; M] = G u. Two models (VEHICLE_MODELS) differ in R and W only:

- "seed", SPEC §1's course model and the design's: R = Rx(roll) Ry(pitch) Rz(yaw), so yaw never
  turns the thrust, and W = I (theta' = w).
- "rigid", the rigid body: body x forward, y left, z up, world z up, R = Rz(yaw) Ry(pitch) Rx(roll)
  body to world, w the body rates and W the Euler-rate map of that R.

At hover (yaw 0) both have the same Jacobians, so the design is the same with either.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.linalg

from .config import PlantConfig

STATE_NAMES = ("wx", "wy", "wz", "roll", "pitch", "yaw", "vx", "vy", "vz", "px", "py", "pz")
IDX = {name: i for i, name in enumerate(STATE_NAMES)}
VEHICLE_MODELS = ("seed", "rigid")

# Subsystems of SPEC §2: state indices into x (in subsystem order), rotor pattern T, output index.
# velocity: the state whose integral the output is (vx for px, wz for yaw).
SUBSYSTEMS = {
    "x": dict(states=("wy", "pitch", "vx", "px"), T=(-1.0, 0.0, 1.0, 0.0), output="px", velocity="vx"),
    "y": dict(states=("wx", "roll", "vy", "py"), T=(0.0, 1.0, 0.0, -1.0), output="py", velocity="vy"),
    "z": dict(states=("vz", "pz"), T=(1.0, 1.0, 1.0, 1.0), output="pz", velocity="vz"),
    "yaw": dict(states=("wz", "yaw"), T=(-1.0, 1.0, -1.0, 1.0), output="yaw", velocity="wz"),
}


def wrap_angle(a):
    """Angle(s) a (rad) wrapped to (-π, π]: yaw references and errors are compared modulo 2π."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def rotors(p: PlantConfig) -> tuple[np.ndarray, np.ndarray]:
    """The vehicle's rotors, SPEC §1's plus frame: positions (4, 2), m, (x forward, y left) from the
    centre of mass in the body frame, at (L, 0), (0, L), (-L, 0), (0, -L); and spins (4,): +1 for a
    rotor turning clockwise seen from above (its drag torque +k_M u about body z), -1 counter-clockwise."""
    L = p.arm
    return np.array([[L, 0.0], [0.0, L], [-L, 0.0], [0.0, -L]]), np.array([1.0, -1.0, 1.0, -1.0])


def mixing_matrix(p: PlantConfig) -> np.ndarray:
    """G (4, 4): [F; Mroll; Mpitch; Myaw] = G u, of the rotors (SPEC §1): F = Σ k_F u_i,
    M_roll = Σ y_i k_F u_i, M_pitch = -Σ x_i k_F u_i, M_yaw = Σ ±k_M u_i."""
    pos, spin = rotors(p)
    G = np.array([np.full(4, p.k_F), pos[:, 1] * p.k_F, -pos[:, 0] * p.k_F, spin * p.k_M])
    return G + 0.0      # + 0.0: the rotors on an axis give 0, not -0


def hover_input(p: PlantConfig) -> float:
    """Rotor command at hover, m g / (4 kF) (same on every rotor)."""
    return p.mass * p.gravity / (4.0 * p.k_F)


def _unknown(model: str) -> ValueError:
    return ValueError(f"vehicle model {model!r}; allowed: {', '.join(VEHICLE_MODELS)}")


def thrust_axis(roll, pitch, yaw, model: str, ops=np) -> tuple:
    """R e_z, body z in the world frame (3 scalars), of the Euler angles (rad); ops: the module
    whose sin and cos to use (numpy, or casadi for symbols). The third column of rotation()."""
    if model == "seed":
        # SPEC §1: [sin β, -sin α cos β, cos α cos β], written as the design's CasADi graph always was
        return ops.sin(pitch), -ops.sin(roll) * ops.cos(pitch), ops.cos(roll) * ops.cos(pitch)
    if model == "rigid":
        sr, cr = ops.sin(roll), ops.cos(roll)
        sp, cp = ops.sin(pitch), ops.cos(pitch)
        sy, cy = ops.sin(yaw), ops.cos(yaw)
        return cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr
    raise _unknown(model)


def euler_rates(w, roll, pitch, model: str, ops=np):
    """theta' = W(theta) w (3 scalars), rad/s, of the body rates w (3 scalars), rad/s; ops as in
    thrust_axis. seed: w itself; rigid: the Euler-rate map of R = Rz Ry Rx (singular at pitch ±90°)."""
    if model == "seed":
        return w
    if model == "rigid":
        sr, cr = ops.sin(roll), ops.cos(roll)
        turn = sr * w[1] + cr * w[2]        # the body rates about the axes the yaw and roll rates share
        return w[0] + turn * ops.tan(pitch), cr * w[1] - sr * w[2], turn / ops.cos(pitch)
    raise _unknown(model)


def rotation(roll: float, pitch: float, yaw: float, model: str) -> np.ndarray:
    """R (3, 3), body to world, of the Euler angles (rad): the product of the elementary rotations,
    rigid Rz(yaw) Ry(pitch) Rx(roll), seed Rx(roll) Ry(pitch) Rz(yaw)."""
    if model not in VEHICLE_MODELS:
        raise _unknown(model)
    c, s = np.cos((roll, pitch, yaw)), np.sin((roll, pitch, yaw))
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, c[0], -s[0]], [0.0, s[0], c[0]]])
    Ry = np.array([[c[1], 0.0, s[1]], [0.0, 1.0, 0.0], [-s[1], 0.0, c[1]]])
    Rz = np.array([[c[2], -s[2], 0.0], [s[2], c[2], 0.0], [0.0, 0.0, 1.0]])
    return Rz @ Ry @ Rx if model == "rigid" else Rx @ Ry @ Rz


def euler_angles(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) (3,), rad, of a rotation R (3, 3) = Rz(yaw) Ry(pitch) Rx(roll): the rigid
    model's angles, yaw and roll in (-π, π], pitch in [-π/2, π/2]."""
    return np.array([np.arctan2(R[2, 1], R[2, 2]), np.arctan2(-R[2, 0], np.hypot(R[2, 1], R[2, 2])),
                     np.arctan2(R[1, 0], R[0, 0])])


def dynamics_casadi(p: PlantConfig, model: str = "seed") -> ca.Function:
    """f(x[12], u[4]) -> xdot[12] as a CasADi Function named 'quad_f'; model: VEHICLE_MODELS (the
    design's is "seed")."""
    x = ca.SX.sym("x", 12)
    u = ca.SX.sym("u", 4)
    G = mixing_matrix(p)
    I = np.diag(p.inertia)
    Iinv = np.diag(1.0 / np.array(p.inertia))
    w, roll, pitch, yaw = x[0:3], x[3], x[4], x[5]
    FM = ca.mtimes(ca.DM(G), u)
    wdot = ca.mtimes(ca.DM(Iinv), -ca.cross(w, ca.mtimes(ca.DM(I), w)) + FM[1:4])
    Rez = ca.vertcat(*thrust_axis(roll, pitch, yaw, model, ca))
    vdot = FM[0] * Rez / p.mass - ca.DM([0.0, 0.0, p.gravity])
    xdot = ca.vertcat(wdot, *euler_rates(ca.vertsplit(w), roll, pitch, model, ca), vdot, x[6:9])
    return ca.Function("quad_f", [x, u], [xdot], ["x", "u"], ["xdot"])


def dynamics_numpy(p: PlantConfig, model: str = "seed"):
    """Fast numpy twin of dynamics_casadi: returns f(x (12,), u (4,)) -> xdot (12,)."""
    if model not in VEHICLE_MODELS:
        raise _unknown(model)
    G = mixing_matrix(p)
    Ix, Iy, Iz = p.inertia
    I = np.array(p.inertia, dtype=float)
    m, g = p.mass, p.gravity

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        FM = G @ u
        wx, wy, wz = x[0], x[1], x[2]
        # w x Iw written out: np.cross costs 15x more than the whole rest of f
        gyro = np.array([wy * wz * (Iz - Iy), wz * wx * (Ix - Iz), wx * wy * (Iy - Ix)])
        wdot = (FM[1:4] - gyro) / I
        vdot = FM[0] / m * np.array(thrust_axis(x[3], x[4], x[5], model))
        vdot[2] -= g
        return np.concatenate((wdot, euler_rates(x[0:3], x[3], x[4], model), vdot, x[6:9]))

    return f


def trim(p: PlantConfig) -> tuple[np.ndarray, np.ndarray]:
    """Hover trim (xs (12,), us (4,)): at rest at the origin, every rotor at m g / (4 kF)."""
    return np.zeros(12), np.full(4, hover_input(p))


def linearize(p: PlantConfig, xs: np.ndarray, us: np.ndarray, model: str = "seed") -> tuple[np.ndarray, np.ndarray]:
    """Continuous Jacobians (Ac (12, 12), Bc (12, 4)) of f (of `model`, VEHICLE_MODELS) at (xs, us), by CasADi AD."""
    f = dynamics_casadi(p, model)
    x = ca.SX.sym("x", 12)
    u = ca.SX.sym("u", 4)
    jac = ca.Function("quad_f_jac", [x, u], [ca.jacobian(f(x, u), x), ca.jacobian(f(x, u), u)])
    Ac, Bc = jac(xs, us)
    return np.array(Ac), np.array(Bc)


def c2d(Ac: np.ndarray, Bc: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretization: (A, B) = (e^{Ac Ts}, ∫_0^Ts e^{Ac t} dt Bc), exactly."""
    n, m = Bc.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = Ac
    M[:n, n:] = Bc
    E = scipy.linalg.expm(M * Ts)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True)
class Subsystem:
    """One decoupled subsystem at hover: x_i+ = A x_i + B v_i, y_i = C x_i, u = us + T^T v_i."""
    name: str
    states: tuple          # names of the subsystem states, in order
    index: tuple           # their indices in the 12-state vector
    T: np.ndarray          # (4,) rotor pattern
    A: np.ndarray          # (n, n) discrete
    B: np.ndarray          # (n, 1) discrete
    C: np.ndarray          # (1, n) output row
    output: int            # index of the output state in the subsystem state
    velocity: int          # index of the output's rate of change (vx for px, wz for yaw)
    Ac: np.ndarray         # (n, n) continuous
    Bc: np.ndarray         # (n, 1) continuous


def decompose(p: PlantConfig, Ts: float) -> dict:
    """Linearize at hover and split into the four subsystems of SPEC §2 (dict name -> Subsystem).

    Raises ValueError if the 12-state model does not split exactly (a coupling term survives).
    """
    xs, us = trim(p)
    Ac, Bc = linearize(p, xs, us)
    out = {}
    covered = []
    for name, spec in SUBSYSTEMS.items():
        idx = tuple(IDX[s] for s in spec["states"])
        T = np.array(spec["T"])
        Bc_i = Bc @ T[:, None]                      # continuous effect of the pattern on all states
        others = [i for i in range(12) if i not in idx]
        if np.abs(Bc_i[others]).max() > 1e-12 or np.abs(Ac[np.ix_(others, idx)]).max() > 1e-12:
            raise ValueError(f"subsystem {name} does not decouple at hover")
        Aci, Bci = Ac[np.ix_(idx, idx)], Bc_i[list(idx)]
        A, B = c2d(Aci, Bci, Ts)
        C = np.zeros((1, len(idx)))
        C[0, spec["states"].index(spec["output"])] = 1.0
        out[name] = Subsystem(name, spec["states"], idx, T, A, B, C, spec["states"].index(spec["output"]),
                              spec["states"].index(spec["velocity"]), Aci, Bci)
        covered += idx
    assert sorted(covered) == list(range(12))
    return out


def merge(p: PlantConfig, v: dict) -> np.ndarray:
    """Rotor commands u = us + sum_i T_i v_i (4,), unclipped, from subsystem inputs v[name]."""
    u = np.full(4, hover_input(p))
    for name, spec in SUBSYSTEMS.items():
        u += np.array(spec["T"]) * v[name]
    return u


def split(p: PlantConfig, u: np.ndarray) -> dict:
    """Inverse of merge: the subsystem inputs v[name] that produce rotor commands u (patterns are orthogonal)."""
    du = np.asarray(u, dtype=float) - hover_input(p)
    return {name: float(np.dot(spec["T"], du) / np.dot(spec["T"], spec["T"]))
            for name, spec in SUBSYSTEMS.items()}
