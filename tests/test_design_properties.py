"""Property tests of the design layer on random configurations (hypothesis).

Configurations: Ts in [0.05, 0.5] s, per axis N in [5, 40], a diagonal Q with entries in
[1e-2, 1e2] (log-uniform; one entry in ten 0, so that some LQRs cannot exist) and R in [1e-2, 1e2],
the handout or the LP input box. Properties:
- design succeeds when every axis' LQR exists (the Hautus test: Q sees every mode of the
  integrator chain, whose eigenvalues are all 1) and its terminal set is finitely determined;
  otherwise it fails with a ConfigError naming the axis' Q (and, for the terminal set, Ts);
- every terminal set designed is invariant and admissible, proved by LP (tests/xf_proofs.py);
- the condensed QP agrees with the independent sparse formulation, both solved exactly
  (tests/sparse_mpc.py), on random feasible states of every axis;
- generating the C twice gives byte-identical trees;
- any vehicle (mass over three decades, its inertia and arms, plus or X rotor tables, Ts from 5 ms
  to 0.2 s, the LP box) either designs with certified terminal sets or stops with a ConfigError
  that names the key to change and a value that would work (issue 26 item 4).
The examples are derandomized (CI runs the same ones every time) and few: a design takes ~0.5 s,
a generation ~2 s.
"""
import re

import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as hs
from quadmpc.codegen.config import AXES, AXIS_STATES, ConfigError, load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.emit_linear import generate
from quadmpc.codegen.model import decompose
from sparse_mpc import Sparse, assert_agree, draw
from xf_proofs import assert_admissible_and_bounded, assert_invariant

DRAWS = 6                  # feasible states per axis and config for the QP comparison
PROPERTY = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


def weight():
    """Log-uniform in [1e-2, 1e2]."""
    return hs.floats(-2.0, 2.0).map(lambda e: float(10.0 ** e))


@hs.composite
def configs(draw_, zeros=True):
    """Config overrides; zeros: some Q entries are 0 (one in ten)."""
    q_entry = hs.integers(0, 9).flatmap(lambda k: hs.just(0.0) if zeros and k == 0 else weight())
    axes = {a: {"N": draw_(hs.integers(5, 40)), "R": draw_(weight()),
                "Q": [draw_(q_entry) for _ in range(AXIS_STATES[a])]} for a in AXES}
    return {"design": {"Ts": draw_(hs.floats(0.05, 0.5)), "input_box": draw_(hs.sampled_from(["handout", "lp"]))},
            "axes": axes}


def detectable(sub, Q):
    """Hautus test at the subsystem's eigenvalue 1 (every eigenvalue of an integrator chain):
    rank [A - I; Q] = n."""
    n = sub.A.shape[0]
    return np.linalg.matrix_rank(np.vstack((sub.A - np.eye(n), Q))) == n


@pytest.mark.slow
@PROPERTY
@given(configs())
def test_random_designs(overrides):
    cfg = load_config(overrides=overrides)
    subs = decompose(cfg.plant, cfg.Ts)
    undetectable = [a for a in AXES if not detectable(subs[a], cfg.axes[a].Q_matrix)]
    try:
        d = design(cfg)
    except ConfigError as exc:
        msg = str(exc)
        named = [a for a in AXES if f"'axes.{a}.Q'" in msg]
        assert len(named) == 1, msg
        if "terminal set" in msg:          # a closed loop too slow for Gilbert-Tan's 200 iterations
            assert "'design.Ts'" in msg, msg
            event("terminal set not determined: ConfigError")
        else:
            assert named[0] in undetectable, f"a design that should exist failed: {msg}"
            event("no LQR: ConfigError")
        return
    event("designed")
    assert not undetectable, f"axes {undetectable} have no stabilizing LQR, yet the design succeeded"
    rng = np.random.default_rng(0)
    for a in AXES:
        ax = d.axes[a]
        assert_invariant(ax)
        assert_admissible_and_bounded(ax)
        sp = Sparse(d, ax)
        feasible = 0
        for k in range(10 * DRAWS):
            feasible += assert_agree(ax, sp, *draw(ax, rng, k, ax.d_max)) is not None
            if feasible == DRAWS:
                break
        assert feasible == DRAWS, f"axis {a}: only {feasible} feasible draws"


@pytest.mark.slow
@settings(PROPERTY, max_examples=3)
@given(configs(zeros=False), hs.sampled_from(["float", "double"]))
def test_random_generation_is_byte_identical(tmp_path_factory, overrides, real):
    cfg = load_config(overrides=overrides)
    base = tmp_path_factory.mktemp("gen")
    ma = generate(cfg, base / "a", real)
    mb = generate(cfg, base / "b", real)
    assert ma == mb
    for rel in ma["files"]:
        assert (base / "a" / rel).read_bytes() == (base / "b" / rel).read_bytes(), rel


def test_too_slow_a_closed_loop_is_a_config_error_that_names_a_workable_Ts():
    """At Ts = 5 ms the default weights give closed loops so slow (spectral radius 0.996) that the
    terminal set is not determined within 200 Gilbert-Tan iterations: a ConfigError naming the keys."""
    with pytest.raises(ConfigError, match=r"'axes\.x\.Q' / 'axes\.x\.R' / 'design\.Ts'.*e\.g\. 'design\.Ts' = "
                                          r"(\S+)$") as err:
        design(load_config(overrides={"design": {"Ts": 0.005}}))
    Ts = float(str(err.value).rsplit(" ", 1)[1])
    assert 0.005 < Ts <= 0.02
    design(load_config(overrides={"design": {"Ts": Ts}}))


def test_an_lp_box_that_cannot_exist_is_a_config_error():
    """A yaw box of +-0.8 leaves no x/y room inside the rotor limits: a ConfigError naming the keys."""
    with pytest.raises(ConfigError, match=r"'design\.input_box' = 'lp'.*'axes\.yaw\.input_lo/input_hi'"):
        design(load_config(overrides={"design": {"input_box": "lp"},
                                      "axes": {"yaw": {"input_lo": -0.8, "input_hi": 0.8}}}))


@hs.composite
def vehicles(draw_):
    """Config overrides of a vehicle: mass 0.02..20 kg, arm 0.02..0.5 m (plus or X rotor tables),
    inertia m L^2 x 0.3..1.5 (Izz 0.6..1 of Ixx + Iyy), hover at 0.3..0.7 of commands in [0, 1], drag
    torque 0.005..0.05 m of each rotor's thrust, Ts 5 ms..0.2 s (log-uniform), the LP box."""
    log = lambda lo, hi: draw_(hs.floats(np.log10(lo), np.log10(hi))).__rpow__(10.0)    # noqa: E731
    m, L, Ts = log(0.02, 20.0), log(0.02, 0.5), log(0.005, 0.2)
    ixx = m * L * L * draw_(hs.floats(0.3, 1.5))
    iyy = ixx * draw_(hs.floats(0.8, 1.25))
    k_F = m * 9.81 / (4.0 * draw_(hs.floats(0.3, 0.7)))
    k_M = k_F * draw_(hs.floats(0.005, 0.05))
    a = L / np.sqrt(2.0)
    frame = draw_(hs.sampled_from(["plus", "x"]))
    positions = [(L, 0), (0, L), (-L, 0), (0, -L)] if frame == "plus" else [(a, a), (-a, a), (-a, -a), (a, -a)]
    rotors = [dict(position=[float(c) for c in pos], direction=d, k_F=k_F, k_M=k_M)
              for pos, d in zip(positions, ("cw", "ccw", "cw", "ccw"))]
    return {"plant": {"mass": m, "inertia": [ixx, iyy, (ixx + iyy) * draw_(hs.floats(0.6, 1.0))],
                      "u_min": 0.0, "u_max": 1.0, "rotor": rotors},
            "design": {"Ts": Ts, "input_box": "lp"}}


WORKABLE = re.compile(r"^'(plant|design|axes)\.[A-Za-z_.]+'.*e\.g\. '(plant|design|axes)\.[A-Za-z_./]+' = ")


@pytest.mark.slow
@settings(PROPERTY, max_examples=25)
@given(vehicles())
def test_any_vehicle_designs_or_says_what_would_work(overrides):
    try:
        d = design(load_config(overrides=overrides))
    except ConfigError as exc:
        msg = str(exc)
        assert WORKABLE.match(msg), f"a design error that does not name its key and a workable value: {msg}"
        event(f"ConfigError: {msg.split(':')[0]}")
        return
    event("designed")
    for ax in d.axes.values():
        assert_invariant(ax)
        assert_admissible_and_bounded(ax)
        assert ax.Xf.Xf.h.min() > 0, f"axis {ax.name}: the target sits on the terminal set's boundary"


CRAZYFLIE_LIKE = {"plant": {"mass": 0.030, "inertia": [1.4e-5, 1.4e-5, 2.2e-5], "k_F": 0.15, "k_M": 9e-4,
                            "arm": 0.0325, "u_min": 0.0, "u_max": 1.0},
                  "design": {"Ts": 0.02, "input_box": "lp"}}


def test_the_disturbance_room_scales_with_the_box():
    """A 30 g vehicle's LP box is +-0.0905 in x and y, less than the seed's d_max of 0.1: as a share
    of the box (the default) its room is a third of it, and the seed keeps its 0.1 / 0.15 / 0.05."""
    seed = design(load_config())
    assert [seed.axes[a].d_max for a in AXES] == [0.1, 0.1, 0.15, 0.05]
    small = design(load_config(overrides=CRAZYFLIE_LIKE))
    assert small.axes["x"].input_hi == pytest.approx(0.0905, abs=1e-12)
    assert small.axes["x"].d_max == pytest.approx(0.0905 / 3, rel=1e-11)
    assert small.axes["x"].tightening == pytest.approx(small.axes["x"].d_max, rel=1e-9)


def test_a_disturbance_room_beyond_the_box_says_what_fits():
    over = {**CRAZYFLIE_LIKE, "axes": {"x": {"d_max": 0.1}}}
    with pytest.raises(ConfigError, match=r"^'axes\.x\.d_max' = 0\.1 .*below 0\.0905; e\.g\. d_share = 0\.33 "
                                          r"gives 0\.0302") as err:
        design(load_config(overrides=over))
    assert "\n" not in str(err.value)
    workable = {**CRAZYFLIE_LIKE, "axes": {"x": {"d_max": 0.0302}}}
    assert design(load_config(overrides=workable)).axes["x"].d_max == 0.0302
    with pytest.raises(ConfigError, match=r"'axes\.x\.d_share' and 'axes\.x\.d_max' are both given"):
        load_config(overrides={"axes": {"x": {"d_max": 0.05, "d_share": 0.2}}})


def test_the_lp_box_error_names_bounds_that_work():
    """A vehicle hovering at a third of its command range has no room for the seed's yaw box and z
    bound below hover: the error names scaled-down ones, and those design."""
    over = {**CRAZYFLIE_LIKE, "plant": {**CRAZYFLIE_LIKE["plant"], "k_F": 0.22}}
    with pytest.raises(ConfigError, match=r"e\.g\. 'axes\.yaw\.input_lo/input_hi' = \[(\S+), (\S+)\] and "
                                          r"'axes\.z\.input_lo' = (\S+) leave") as err:
        design(load_config(overrides=over))
    lo, hi, z = re.search(r"= \[(\S+), (\S+)\] and 'axes\.z\.input_lo' = (\S+) ", str(err.value)).groups()
    fixed = {**over, "axes": {"yaw": {"input_lo": float(lo), "input_hi": float(hi)}, "z": {"input_lo": float(z)}}}
    d = design(load_config(overrides=fixed))
    assert d.box.rotor_min >= -1e-12 and d.box.rotor_max <= 1.0 + 1e-12


def test_a_state_box_inside_the_margin_is_a_config_error():
    with pytest.raises(ConfigError, match=r"'axes\.x\.state_min/state_max'\[1\] = \[-0\.001, 0\.035\] \(pitch\) "
                                          r"leaves nothing inside the QP's margin"):
        design(load_config(overrides={"axes": {"x": {"state_min": [-np.inf, -0.001, -np.inf, -np.inf]}}}))


def test_an_lp_box_that_leaves_z_no_way_up_is_a_config_error():
    """A vehicle hovering at 0.7 of its command range: the LP box gives x/y all the room above hover and z
    none (a terminal set with the target on its boundary, a z that can never climb). The error names
    a handout box that works, and it designs with the target inside every terminal set."""
    over = {**CRAZYFLIE_LIKE, "plant": {**CRAZYFLIE_LIKE["plant"], "k_F": 0.030 * 9.81 / (4 * 0.7)}}
    with pytest.raises(ConfigError, match=r"leaves z no room above hover") as err:
        design(load_config(overrides=over))
    xy, z = re.search(r"input_hi' = \[-(\S+), \S+\] and 'axes\.z\.input_hi' = (\S+)$", str(err.value)).groups()
    box = {"input_lo": -float(xy), "input_hi": float(xy)}
    d = design(load_config(overrides={**over, "design": {"Ts": 0.02, "input_box": "handout"},
                                      "axes": {"x": box, "y": box, "z": {"input_hi": float(z)}}}))
    assert min(ax.Xf.Xf.h.min() for ax in d.axes.values()) > 0
    assert d.box.rotor_max <= 1.0 and d.box.rotor_min >= 0.0
