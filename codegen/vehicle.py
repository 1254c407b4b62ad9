"""A vehicle is its rotors (SPEC §1): the mixing matrix G, the axis input patterns and the hover trim.

Rotor i sits at (x_i, y_i) m from the centre of mass in the body frame (x forward, y left), gives
thrust k_F,i u_i along body z and a drag torque spin_i k_M,i u_i about body z (spin +1: the rotor
turns clockwise seen from above, which turns the body counter-clockwise; -1: counter-clockwise).
[F; M_roll; M_pitch; M_yaw] = G u with F = Σ k_F,i u_i, M_roll = Σ y_i k_F,i u_i, M_pitch =
-Σ x_i k_F,i u_i, M_yaw = Σ spin_i k_M,i u_i.

Each axis input v_a is a rotor pattern T_a added to hover (u = u_s + Σ T_a v_a): the column of G^-1
that makes the axis' force or moment alone (x: the pitch moment, y: roll, z: thrust, yaw: the yaw
moment), scaled so that its largest |entry| is 1 and signed so that the input drives its force or
moment positive, except yaw, whose input drives the yaw moment negative (SPEC §2's sign flip). One
unit of an axis input therefore moves the busiest rotor of its pattern by one unit of command and
gives the axis the force or moment (G T_a)_row; on the seed's plus frame this is SPEC §2's table
exactly ([-1, 0, 1, 0], [0, 1, 0, -1], [1, 1, 1, 1], [-1, 1, -1, 1]; 11.2 N m, 11.2 N m, 112 N,
-44 N m per unit): there G^-1's columns are those patterns times 1/(2 k_F L), 1/(2 k_F L),
1/(4 k_F), 1/(4 k_M). G^-1's arithmetic leaves an ulp here and there (-0.9999999999999999 for -1),
so a pattern is rounded to PATTERN_DECIMALS decimals of its largest entry, as every design number
that enters the C is rounded; its force or moment on the other axes is then below 1e-12 of its own.

This module takes a PlantConfig (codegen.config) by its attributes only, so that the config can
check a vehicle without importing the model.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# axis -> (its row of G, the sign of that force or moment per unit of input), in AXES order
AXIS_INPUTS = {"x": (2, 1.0), "y": (1, 1.0), "z": (0, 1.0), "yaw": (3, -1.0)}
SPINS = {"cw": 1.0, "ccw": -1.0}
MAX_CONDITION = 1e8     # of G with each row scaled to a largest |entry| of 1 (units cancel)
PATTERN_DECIMALS = 12   # decimals of a rotor pattern, whose largest |entry| is 1


@dataclass(frozen=True)
class Rotor:
    """One rotor: position (x, y) m in the body frame from the centre of mass; spin +1 (cw seen from
    above) or -1 (ccw); k_F, N of thrust per unit command; k_M, N m of drag torque per unit command."""
    position: tuple
    spin: float
    k_F: float
    k_M: float


def plus_frame(k_F: float, k_M: float, arm: float) -> tuple:
    """The seed's plus frame (SPEC §1) as four Rotors: at (L, 0), (0, L), (-L, 0), (0, -L) m,
    spinning cw, ccw, cw, ccw, each with k_F (N) and k_M (N m) per unit command."""
    return tuple(Rotor(pos, spin, k_F, k_M)
                 for pos, spin in zip(((arm, 0.0), (0.0, arm), (-arm, 0.0), (0.0, -arm)), (1.0, -1.0, 1.0, -1.0)))


def rotors(p) -> tuple:
    """The vehicle's Rotors of PlantConfig p: its [[plant.rotor]] tables, else the plus-frame
    shorthand k_F, k_M, arm."""
    return p.rotors or plus_frame(p.k_F, p.k_M, p.arm)


def mixing_matrix(p) -> np.ndarray:
    """G (4, 4): [F (N); M_roll; M_pitch; M_yaw (N m)] = G u, u the rotor commands, of the rotors."""
    rs = rotors(p)
    k_F = np.array([r.k_F for r in rs])
    pos = np.array([r.position for r in rs], dtype=float)
    G = np.array([k_F, pos[:, 1] * k_F, -pos[:, 0] * k_F, np.array([r.spin * r.k_M for r in rs])])
    return G + 0.0      # + 0.0: the rotors on an axis give 0, not -0


def condition(G: np.ndarray) -> float:
    """Condition number of G (4, 4) with each row scaled to a largest |entry| of 1, so that N and
    N m do not count; inf for a zero row (no rotor makes that moment)."""
    scale = np.abs(G).max(axis=1)
    if not np.all(scale > 0):
        return np.inf
    return float(np.linalg.cond(G / scale[:, None]))


def patterns(p) -> dict:
    """axis -> its rotor pattern T_a (4,) (module docstring): G^-1's column of the axis' force or
    moment, divided by its largest |entry|, times the axis' sign, rounded to PATTERN_DECIMALS. G
    must be invertible."""
    Ginv = np.linalg.solve(mixing_matrix(p), np.eye(4))
    return {axis: np.round(sign * Ginv[:, row] / np.abs(Ginv[:, row]).max(), PATTERN_DECIMALS) + 0.0
            for axis, (row, sign) in AXIS_INPUTS.items()}


def hover_input(p) -> np.ndarray:
    """Hover trim u_s (4,): F = m g, no moment, u_s = G^-1 [m g, 0, 0, 0], written as the z pattern
    (G^-1's thrust column) times m g over that pattern's thrust. So a layout whose z pattern is
    [1, 1, 1, 1] (plus, X, H with equal k_F) hovers on one command, m g / (4 k_F) to the last bit;
    the moments left are those of the pattern's rounding, below 1e-12 of the thrust's."""
    T_z = patterns(p)["z"]
    return T_z * (p.mass * p.gravity / float(mixing_matrix(p)[0] @ T_z))
