"""Quadcopter model: nonlinear dynamics (CasADi and numpy), trim, linearization, ZOH, subsystems.

State x = [wx wy wz, roll pitch yaw, vx vy vz, px py pz] (rad/s, rad, m/s, m); input u = the four
rotor commands. Dynamics of SPEC §1: w' = I^-1(-w x Iw + M), theta' = W(theta) w, v' = (-m g e_z +
F R e_z)/m, p' = v, with [F; M] = G u of the vehicle's rotors (codegen.vehicle; the plants fly the
body of [plant] true_inertia, body_inertia). Two models (VEHICLE_MODELS) differ in R and W only:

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

from .config import ConfigError, PlantConfig
from .vehicle import hover_input, mixing_matrix, patterns

STATE_NAMES = ("wx", "wy", "wz", "roll", "pitch", "yaw", "vx", "vy", "vz", "px", "py", "pz")
IDX = {name: i for i, name in enumerate(STATE_NAMES)}
VEHICLE_MODELS = ("seed", "rigid")

# Subsystems of SPEC §2: state indices into x (in subsystem order), output index (the rotor
# pattern of each is the vehicle's, codegen.vehicle.patterns). velocity: the state whose integral
# the output is (vx for px, wz for yaw).
SUBSYSTEMS = {
    "x": dict(states=("wy", "pitch", "vx", "px"), output="px", velocity="vx"),
    "y": dict(states=("wx", "roll", "vy", "py"), output="py", velocity="vy"),
    "z": dict(states=("vz", "pz"), output="pz", velocity="vz"),
    "yaw": dict(states=("wz", "yaw"), output="yaw", velocity="wz"),
}


def wrap_angle(a):
    """Angle(s) a (rad) wrapped to (-π, π]: yaw references and errors are compared modulo 2π."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


def body_inertia(p: PlantConfig) -> np.ndarray:
    """The inertia (3, 3), kg m^2, of the body the plants fly: [plant] true_inertia, else the
    design's diagonal inertia."""
    return np.array(p.true_inertia) if p.true_inertia else np.diag(p.inertia)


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
    """Fast numpy twin of dynamics_casadi, of the body the plants fly (body_inertia: [plant]
    true_inertia, else the design's): returns f(x (12,), u (4,)) -> xdot (12,)."""
    if model not in VEHICLE_MODELS:
        raise _unknown(model)
    G = mixing_matrix(p)
    J = body_inertia(p)
    diagonal = not np.any(J - np.diag(np.diag(J)))
    Jinv = np.linalg.inv(J)
    I = np.diag(J)
    Ix, Iy, Iz = I
    m, g = p.mass, p.gravity

    def f(x: np.ndarray, u: np.ndarray) -> np.ndarray:
        FM = G @ u
        wx, wy, wz = x[0], x[1], x[2]
        # w x Iw written out: np.cross costs 15x more than the whole rest of f
        if diagonal:    # the design's body (and 2x faster): (M - w x Iw) / I
            gyro = np.array([wy * wz * (Iz - Iy), wz * wx * (Ix - Iz), wx * wy * (Iy - Ix)])
            wdot = (FM[1:4] - gyro) / I
        else:
            h = J @ x[0:3]
            gyro = np.array([wy * h[2] - wz * h[1], wz * h[0] - wx * h[2], wx * h[1] - wy * h[0]])
            wdot = Jinv @ (FM[1:4] - gyro)
        vdot = FM[0] / m * np.array(thrust_axis(x[3], x[4], x[5], model))
        vdot[2] -= g
        return np.concatenate((wdot, euler_rates(x[0:3], x[3], x[4], model), vdot, x[6:9]))

    return f


def trim(p: PlantConfig) -> tuple[np.ndarray, np.ndarray]:
    """Hover trim (xs (12,), us (4,)): at rest at the origin, the rotors at hover_input."""
    return np.zeros(12), hover_input(p)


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
    T: np.ndarray          # (4,) rotor pattern (codegen.vehicle.patterns)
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
        T = patterns(p)[name]
        Bc_i = Bc @ T[:, None]                      # continuous effect of the pattern on all states
        others = [i for i in range(12) if i not in idx]
        # the pattern's force or moment on another axis: its rounding's (codegen.vehicle), relative
        if np.abs(Bc_i[others]).max() > 1e-10 * np.abs(Bc_i).max() or np.abs(Ac[np.ix_(others, idx)]).max() > 1e-12:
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


def common_hover(p: PlantConfig) -> float:
    """The one hover command of every rotor (the NMPC's): a vehicle whose hover differs per rotor (an
    asymmetric layout) gets the linear MPCs (their US_HOVER per rotor), not the NMPC yet."""
    us = hover_input(p)
    if np.any(us != us[0]):
        raise ConfigError(f"'plant.rotor': the hover command differs per rotor ({', '.join(f'{u:.6g}' for u in us)}); "
                          "the NMPC takes one hover command for every rotor: use a layout whose hover is the "
                          "same on every rotor (symmetric about the centre of mass, equal k_F) to fly it")
    return float(us[0])


def merge(p: PlantConfig, v: dict) -> np.ndarray:
    """Rotor commands u = us + sum_i T_i v_i (4,), unclipped, from subsystem inputs v[name]."""
    T = patterns(p)
    return hover_input(p) + sum(T[name] * v[name] for name in SUBSYSTEMS)


def split(p: PlantConfig, u: np.ndarray) -> dict:
    """Inverse of merge: the subsystem inputs v[name] that produce rotor commands u (4,)."""
    T = patterns(p)
    S = split_rows(np.array([T[name] for name in SUBSYSTEMS]))
    v = S @ (np.asarray(u, dtype=float) - hover_input(p))
    return {name: float(v[i]) for i, name in enumerate(SUBSYSTEMS)}


def split_rows(P: np.ndarray) -> np.ndarray:
    """S (4 axes, 4 rotors) with v = S (u - us), the inverse of the merge u - us = P^T v, P the
    patterns (4 axes, 4 rotors): S = (P P^T)^-1 P. For orthogonal patterns (the plus frame's) P P^T
    is diagonal and S is T_a / (T_a . T_a) exactly."""
    return np.linalg.solve(P @ P.T, P)
