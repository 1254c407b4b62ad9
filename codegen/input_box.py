"""The box of subsystem inputs (v_x, v_y, v_z, v_yaw) and what it means for the rotors.

u = us + sum_i T_i v_i, so over a box of v the extreme rotor commands sit at its 16 corners. The
handout box is the config's per-axis numbers; the LP box (SPEC §2) is the largest box, x and y
symmetric, yaw fixed, z's lower bound fixed, whose every corner keeps all rotors in [u_min, u_max].
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from .config import AXES, Config, ConfigError
from .model import hover_input, patterns


@dataclass(frozen=True)
class InputBox:
    lo: dict             # axis -> lower bound of v (subsystem input units)
    hi: dict             # axis -> upper bound of v
    source: str          # "handout" or "lp"
    rotor_min: float     # smallest rotor command over the box's corners
    rotor_max: float     # largest rotor command over the box's corners


def _patterns(p) -> np.ndarray:
    """T (4 rotors, 4 axes): column a is the rotor pattern of axis a of the vehicle of [plant] p."""
    T = patterns(p)
    return np.array([T[a] for a in AXES]).T


def rotor_range(p, lo: dict, hi: dict) -> tuple[float, float]:
    """(min, max) rotor command over all corners of the box [lo, hi] (exact: u is affine in v), of
    the vehicle of [plant] p (its hover and patterns)."""
    us, T = hover_input(p), _patterns(p)
    corners = np.array(list(itertools.product(*[(lo[a], hi[a]) for a in AXES])))
    u = us + corners @ T.T
    return float(u.min()), float(u.max())


ROOM = 1e-9        # an LP bound not this far from hover leaves its axis no room (x/y, or z no way up)


def _corner_rows(p, us: np.ndarray, T: np.ndarray, yaw_lo: float, yaw_hi: float, z_lo: float):
    """(A_ub, b_ub) of the LP box in (a, z_hi): every corner's rotors within [u_min, u_max]."""
    rows, rhs = [], []
    for sx, sy, z_is_hi, yaw in itertools.product((-1, 1), (-1, 1), (False, True), (yaw_lo, yaw_hi)):
        for r in range(4):
            # rotor r = us + T[r,x] sx a + T[r,y] sy a + T[r,z] (z_hi or z_lo) + T[r,yaw] yaw
            coef = np.array([T[r, 0] * sx + T[r, 1] * sy, T[r, 2] if z_is_hi else 0.0])
            const = us[r] + (0.0 if z_is_hi else T[r, 2] * z_lo) + T[r, 3] * yaw
            rows += [coef, -coef]
            rhs += [p.u_max - const, const - p.u_min]
    return np.array(rows), np.array(rhs)


def _widest_xy(A_ub: np.ndarray, b_ub: np.ndarray):
    """The first LP: the widest x/y half-width a (z_hi >= 0 free)."""
    return linprog([-1.0, 0.0], A_ub=A_ub, b_ub=b_ub, bounds=[(0, None), (0, None)], method="highs")


def _workable(p, us, T, yaw_lo: float, yaw_hi: float, z_lo: float) -> str:
    """What would work when the yaw box and z's lower bound leave no LP box: the same bounds scaled
    down by the largest of a few round factors that leaves x/y a box at least as wide as yaw's."""
    for share in (0.75, 0.5, 0.4, 0.3, 0.2, 0.15, 0.1, 0.05, 0.02, 0.01):
        lo, hi, z = (float(f"{share * b:.2g}") for b in (yaw_lo, yaw_hi, z_lo))
        res = _widest_xy(*_corner_rows(p, us, T, lo, hi, z))
        if res.status == 0 and res.x[0] >= min(-lo, hi):
            return (f"e.g. 'axes.yaw.input_lo/input_hi' = [{lo:g}, {hi:g}] and 'axes.z.input_lo' = {z:g} leave "
                    f"x/y +-{res.x[0]:.3g}")
    return "no scaled-down yaw box and z bound leave x/y room either: check the rotors' k_F against the mass"


def lp_box(config: Config) -> tuple[dict, dict]:
    """SPEC §2's LP box: maximize the x/y half-width a, then z's upper bound, corners admissible.

    Yaw keeps its configured box and z its configured lower bound. Two LPs (HiGHS), variables
    (a, z_hi), one pair of inequalities per corner and rotor.
    """
    p = config.plant
    us, T = hover_input(p), _patterns(p)
    yaw_lo, yaw_hi = config.axes["yaw"].input_lo, config.axes["yaw"].input_hi
    z_lo = config.axes["z"].input_lo
    A_ub, b_ub = _corner_rows(p, us, T, yaw_lo, yaw_hi, z_lo)
    first = _widest_xy(A_ub, b_ub)
    if first.status != 0 or not first.x[0] > ROOM:
        raise ConfigError(f"'design.input_box' = 'lp': no box with room for x/y keeps every rotor in ['plant.u_min', "
                          f"'plant.u_max'] = [{p.u_min}, {p.u_max}] (hover at {', '.join(f'{u:.3g}' for u in us)}) "
                          f"with the yaw box 'axes.yaw.input_lo/input_hi' = [{yaw_lo}, {yaw_hi}] and z's lower "
                          f"bound 'axes.z.input_lo' = {z_lo}; {_workable(p, us, T, yaw_lo, yaw_hi, z_lo)}")
    a = first.x[0]
    second = linprog([0.0, -1.0], A_ub=A_ub, b_ub=b_ub, bounds=[(a, a), (0, None)], method="highs")
    if second.status != 0:
        raise ConfigError(f"'design.input_box' = 'lp': no admissible z upper bound ({second.message})")
    z_hi = second.x[1]
    if not z_hi > ROOM:
        # the rotors' room above hover binds: x/y took all of it, and z could never climb
        half = linprog([0.0, -1.0], A_ub=A_ub, b_ub=b_ub, bounds=[(a / 2, a / 2), (0, None)], method="highs").x[1]
        xy, z = (float(f"{v:.2g}") for v in (a / 2, 0.95 * half))
        raise ConfigError(f"'design.input_box' = 'lp': the x/y box +-{a:.3g} leaves z no room above hover (the "
                          f"rotors hover at {', '.join(f'{u:.3g}' for u in us)} of [{p.u_min}, {p.u_max}], and the "
                          f"room above binds); e.g. 'design.input_box' = 'handout' with 'axes.x/y.input_lo/input_hi' "
                          f"= [{-xy:g}, {xy:g}] and 'axes.z.input_hi' = {z:g}")
    lo = {"x": -a, "y": -a, "z": z_lo, "yaw": yaw_lo}
    hi = {"x": a, "y": a, "z": z_hi, "yaw": yaw_hi}
    return lo, hi


def input_box(config: Config) -> InputBox:
    """The input box the design uses (config.input_box) and its worst rotor excursion."""
    if config.input_box == "lp":
        lo, hi = lp_box(config)
    else:
        lo = {a: config.axes[a].input_lo for a in AXES}
        hi = {a: config.axes[a].input_hi for a in AXES}
    rmin, rmax = rotor_range(config.plant, lo, hi)
    return InputBox(lo, hi, config.input_box, rmin, rmax)
