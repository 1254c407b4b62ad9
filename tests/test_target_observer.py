"""Steady-state targets, the estimators (a Kalman filter per axis, and z's observer) and the
ReferenceController's guard rails (SPEC §3, §6)."""
import numpy as np
import pytest
from conftest import INPUT_TOL, axis_boxes, bad_together, merged
from quadmpc.codegen import status as st
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.model import IDX
from quadmpc.firmware_sim.reference.linear import ReferenceController

AXES = ("x", "y", "z", "yaw")
YAW_PATTERN = np.array([-1.0, 1.0, -1.0, 1.0])   # SPEC §2: rotor pattern of the yaw input


@pytest.fixture(scope="module")
def d(default_design):
    return default_design


@pytest.fixture(scope="module")
def d_obs():
    """The design with estimator kind "observer": SPEC §3's pole-placement observer of z alone."""
    return design(load_config(overrides={"estimator": {"kind": "observer"}, "degraded": {"noise_level": 0}}))


def rotor_limits(d):
    return d.config.plant.u_min, d.config.plant.u_max


def assert_safe_command(d, res):
    """Finite axis inputs inside their boxes, rotor commands their unclipped merge: the rotor
    limits hold by what the controller computed, not by the final clip."""
    lo, hi = rotor_limits(d)
    vlo, vhi = axis_boxes(d)
    u = res.u
    assert u.shape == (4,) and np.all(np.isfinite(u)) and np.all(np.isfinite(res.v))
    assert np.all(res.v >= vlo - INPUT_TOL) and np.all(res.v <= vhi + INPUT_TOL)
    assert np.abs(u - merged(d, res.v)).max() <= 1e-12
    assert np.all(u >= lo) and np.all(u <= hi)


# ---------------------------------------------------------------- targets

@pytest.mark.parametrize("a", AXES)
def test_target_is_a_steady_state_on_the_reference(d, a):
    """Scenario: 50 random (ref, d) pairs, ref in [-3, 3], d in [-0.3, 0.3], on axis `a`.
    Property: the target is an equilibrium of the disturbed model, xs = A xs + B us + B d, and
    puts the output on the reference, C xs = ref, to 1e-9 (a 5x5 linear solve on O(1) data)."""
    ax = d.axes[a]
    A, B, C = ax.sub.A, ax.sub.B[:, 0], ax.sub.C[0]
    rng = np.random.default_rng(1)
    for _ in range(50):
        ref, dist = rng.uniform(-3.0, 3.0), rng.uniform(-0.3, 0.3)
        xs, us, _ = ax.target(ref, dist)
        assert np.abs(A @ xs + B * (us + dist) - xs).max() < 1e-9
        assert abs(C @ xs - ref) < 1e-9


@pytest.mark.parametrize("a", AXES)
def test_target_input(d, a):
    """Scenario: random references and random input disturbances d in [-d_max, d_max] (every axis
    estimates one).
    Property: the target input cancels the bias, us = -d, on every axis (holding a position or a
    yaw angle needs no input otherwise: double integrators behind the angle loop), to 1e-12, and
    the status is SOLVED since every such target lies inside the boxes."""
    ax = d.axes[a]
    rng = np.random.default_rng(2)
    assert ax.d_max > 0
    for _ in range(30):
        ref = rng.uniform(-np.pi, np.pi) if a == "yaw" else rng.uniform(-5.0, 5.0)
        dist = rng.uniform(-ax.d_max, ax.d_max)
        xs, us, status = ax.target(ref, dist)
        assert status == st.SOLVED
        assert abs(us + dist) < 1e-12
        # at rest: every velocity and rate of the target is zero
        assert np.abs(np.delete(xs, int(np.argmax(ax.sub.C[0])))).max() < 1e-12


def test_target_bounds_are_inclusive(d):
    """A target exactly on a state or input bound is reachable, one just beyond it is not (the
    map of the x axis with a position bound of 5 m, and the z input box at its edges)."""
    import dataclasses
    x = d.axes["x"].target
    bounded = dataclasses.replace(x, state_min=np.array([-np.inf, -0.035, -np.inf, -5.0]),
                                  state_max=np.array([np.inf, 0.035, np.inf, 5.0]))
    for ref, status in ((5.0, st.SOLVED), (-5.0, st.SOLVED), (5.0 + 1e-9, st.TARGET_UNREACHABLE),
                        (-5.0 - 1e-9, st.TARGET_UNREACHABLE)):
        assert bounded(ref, 0.0)[2] == status, ref
    z = d.axes["z"]
    for edge in (z.input_lo, z.input_hi):
        on_edge = dataclasses.replace(z.target, Md=z.target.Md / z.target.Md[-1])    # us = d exactly
        assert on_edge(1.0, edge)[1] == edge and on_edge(1.0, edge)[2] == st.SOLVED
        assert on_edge(1.0, edge * (1 + 1e-9))[2] == st.TARGET_UNREACHABLE


def test_design_results_are_frozen(d):
    """The design's results are immutable: a step cannot change what the C was generated from."""
    import dataclasses
    for obj, field in ((d, "us"), (d.axes["x"], "K"), (d.axes["z"].target, "Mr"), (d.axes["z"].estimator, "L"),
                       (d.axes["x"].Xf, "Xf")):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(obj, field, None)


def test_z_target_outside_the_input_box_is_unreachable(d):
    """Scenario: z biases whose compensation us = -d leaves the z box [-0.2, 0.3] (d = 0.25 and
    d = -0.35), next to biases just inside it (d = 0.19, d = -0.29).
    Property: outside -> TARGET_UNREACHABLE, inside -> SOLVED (exact comparisons, no tolerance)."""
    z = d.axes["z"]
    assert (z.input_lo, z.input_hi) == (-0.2, 0.3)
    for dist in (0.25, -0.35):
        assert z.target(1.0, dist)[2] == st.TARGET_UNREACHABLE
    for dist in (0.19, -0.29):
        assert z.target(1.0, dist)[2] == st.SOLVED


# ---------------------------------------------------------------- estimators

def test_observer_poles(d_obs):
    """Property: in predictor form (xa+ = Aa xa + Ba v + Aa L (y - Ca xa)) the error dynamics
    eig(Aa - Aa L Ca) of the augmented z observer are the configured poles (0.4, 0.5, 0.6), to 1e-9
    (distinct real poles of a 3x3 whose entries are rounded to 12 digits move by ~1e-11); the other
    axes have no estimator."""
    ob = d_obs.axes["z"].estimator
    assert tuple(d_obs.config.observer.poles) == (0.4, 0.5, 0.6) and ob.kind == "observer"
    eig = np.linalg.eigvals(ob.Aa - ob.Aa @ ob.L @ ob.Ca)
    assert np.abs(eig.imag).max() < 1e-9
    assert np.allclose(np.sort(eig.real), [0.4, 0.5, 0.6], atol=1e-9, rtol=0)
    assert all(d_obs.axes[a].estimator is None for a in ("x", "y", "yaw"))


@pytest.mark.parametrize("a", AXES)
def test_kalman_filter_is_the_stationary_one(d, a):
    """Property: the gain is a fixed point of the Riccati recursion: the prior covariance Pp
    recomputed from the design's sensor and process noise satisfies Pp = Aa P Aa' + W with
    P = (I - L Ca) Pp (so L is the stationary Kalman gain), and the filter is stable: spectral
    radius of (I - L Ca) Aa below 1."""
    from quadmpc.codegen.estimator import kalman_filter
    ax, cfg = d.axes[a], d.config
    est = ax.estimator
    sigma = np.array([cfg.sensors.sigma(s) for s in ax.sub.states])
    exact = kalman_filter(ax.sub.A, ax.sub.B, sigma, cfg.estimator.input_sigma, cfg.estimator.disturbance_sigma)
    assert np.allclose(est.L, exact.L, rtol=1e-10, atol=1e-13)
    n = ax.sub.A.shape[0]
    W = np.outer(est.Ba, est.Ba) * cfg.estimator.input_sigma ** 2
    W[n, n] = cfg.estimator.disturbance_sigma ** 2
    V = np.diag(sigma ** 2)
    Pp = np.eye(n + 1)
    for _ in range(2000):       # the Riccati recursion from any start converges to the stationary Pp
        L = Pp @ est.Ca.T @ np.linalg.inv(est.Ca @ Pp @ est.Ca.T + V)
        Pp = est.Aa @ (np.eye(n + 1) - L @ est.Ca) @ Pp @ est.Aa.T + W
    assert np.allclose(L, est.L, rtol=1e-6, atol=1e-9)
    assert max(abs(np.linalg.eigvals((np.eye(n + 1) - est.L @ est.Ca) @ est.Aa))) < 1


def _observe(d, a, command, feed, steps, dist=-0.1):
    """The linear model of axis a, x+ = A x + B (v + d), driven by v = clip(command(k)) to its box,
    from a state away from the estimate's start; the estimator starts from the first measurement
    (d = 0) and is fed feed(v_cmd, v). Returns (final estimate, number of clipped steps)."""
    ax = d.axes[a]
    A, B, est = ax.sub.A, ax.sub.B[:, 0], ax.estimator
    x = np.linspace(0.3, -1.0, len(ax.sub.states))
    xhat = est.start(x)
    clipped = 0
    for k in range(steps):
        v_cmd = command(k)
        v = min(max(v_cmd, ax.input_lo), ax.input_hi)
        clipped += v != v_cmd
        x = A @ x + B * (v + dist)
        prior = est.predict(xhat, feed(v_cmd, v))
        xhat = est.update(prior, est.innovation(prior, est.Ca[:, :-1] @ x))
    return xhat, clipped


def _estimators():
    return [("kalman", a) for a in AXES] + [("observer", "z")]


@pytest.mark.parametrize("kind, a", _estimators())
def test_estimator_converges_to_the_bias(d, d_obs, kind, a):
    """Scenario: constant bias d = -0.1 on the axis input (the observer: z), a small unsaturated
    input, noiseless measurements, 200 steps.
    Property: d_hat = d to 1e-9 (the error decays at most as 0.82^200 ~ 1e-17 from O(0.1), the
    slowest filter pole; what remains is the 12-digit rounding of the estimator matrices)."""
    xhat, clipped = _observe(d if kind == "kalman" else d_obs, a, lambda k: 0.05 * np.sin(0.9 * k),
                             lambda v_cmd, v: v, 200)
    assert clipped == 0
    assert abs(xhat[-1] - (-0.1)) < 1e-9


@pytest.mark.parametrize("kind, a", _estimators())
def test_estimator_is_not_wound_up_by_saturation(d, d_obs, kind, a):
    """Scenario: as above, but the command 0.8 sin(0.9 k) saturates the axis box on most steps; the
    plant and the estimator both get the clipped (applied) input.
    Property: d_hat = d to 1e-9 after 200 steps, as without saturation. Counter-check: feeding
    the estimator the unclipped command instead leaves an error above 1e-3, so the scenario
    really exercises saturation."""
    dd = d if kind == "kalman" else d_obs
    command = lambda k: 0.8 * np.sin(0.9 * k)      # noqa: E731
    xhat, clipped = _observe(dd, a, command, lambda v_cmd, v: v, 200)
    assert clipped >= 20
    assert abs(xhat[-1] - (-0.1)) < 1e-9
    wound, _ = _observe(dd, a, command, lambda v_cmd, v: v_cmd, 200)
    assert abs(wound[-1] - (-0.1)) > 1e-3


# ---------------------------------------------------------------- reference controller

def _biased_hover_run(d, ctrl, steps=8, dist=-0.1):
    """A few closed-loop steps near hover with the linear z model and a bias d on the z input,
    so that the observer holds a nonzero estimate. Returns the last 12-state."""
    z = d.axes["z"]
    A, B = z.sub.A, z.sub.B[:, 0]
    x = np.zeros(12)
    ref = np.zeros(4)
    for _ in range(steps):
        res = ctrl.step(x, ref)
        v = float(np.mean(res.u - d.us))
        x[[IDX["vz"], IDX["pz"]]] = A @ x[[IDX["vz"], IDX["pz"]]] + B * (v + dist)
    return x


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("state", ["wy", "pitch", "px", "roll", "vy", "vz", "pz", "wz", "yaw"])
def test_bad_state_entry(d, state, bad):
    """Scenario: after 8 biased closed-loop steps (d_hat != 0), one state entry is NaN or Inf.
    Property: exactly the axis owning that state reports BAD_INPUT (x and y together in the
    heading frame: conftest.bad_together), the others solve; the
    command is finite and inside the rotor limits [0, 1.5]. A bad z state leaves d_hat()
    exactly unchanged (the estimator skips the measurement and keeps its prediction, in which d
    is constant); a bad state of another axis does not disturb the z estimator: d_hat matches a twin controller given the clean state, to 1e-12 (the x, y, yaw
    rotor patterns sum to zero, so their inputs cannot leak into the applied z input)."""
    owner = next(a for a in AXES if IDX[state] in d.axes[a].sub.index)
    ctrl, twin = ReferenceController(d), ReferenceController(d)
    x = _biased_hover_run(d, ctrl)
    _biased_hover_run(d, twin)
    before = ctrl.d_hat()
    assert abs(before) > 1e-3
    xb = x.copy()
    xb[IDX[state]] = bad
    res = ctrl.step(xb, np.zeros(4))
    for i, a in enumerate(AXES):
        assert res.status[i] == (st.BAD_INPUT if a in bad_together(d, owner) else st.SOLVED), (a, res.status)
    assert_safe_command(d, res)
    if owner == "z":
        assert ctrl.d_hat() == before
    else:
        twin.step(x, np.zeros(4))
        assert abs(ctrl.d_hat() - twin.d_hat()) < 1e-12


def test_infeasible_state_falls_back_and_recovers(d):
    """Scenario: px = 50 m from a zero reference (plausible, so not BAD_INPUT, but no input
    sequence inside the box reaches Xf in N steps), then 30 good calls near hover.
    Property: the x axis does not solve (PRIMAL_INFEASIBLE, or MAX_ITER where the soft angle
    bounds delay OSQP's infeasibility certificate past the cap) while y, z, yaw solve; the (saturated LQR)
    command is finite and inside the rotor limits; once the state is good again every axis is
    SOLVED within 30 calls and stays so to the end."""
    ctrl = ReferenceController(d)
    x = np.zeros(12)
    x[IDX["px"]] = 50.0
    res = ctrl.step(x, np.zeros(4))
    assert res.status[0] in (st.PRIMAL_INFEASIBLE, st.MAX_ITER)
    assert list(res.status[1:]) == [st.SOLVED, st.SOLVED, st.SOLVED]
    assert_safe_command(d, res)
    rng = np.random.default_rng(3)
    solved = []
    for _ in range(30):
        res = ctrl.step(rng.normal(scale=1e-3, size=12), np.zeros(4))
        assert_safe_command(d, res)
        solved.append(bool(np.all(res.status == st.SOLVED)))
    assert any(solved)
    first = solved.index(True)
    assert all(solved[first:])


def _yaw_input(d, u):
    """The yaw input v from rotor commands: the axis patterns are orthogonal, |T_yaw|^2 = 4
    (valid while no rotor is clipped, which the near-hover cases below ensure)."""
    return float(YAW_PATTERN @ (u - d.us)) / 4.0


def test_yaw_reference_is_taken_modulo_2pi(d):
    """Scenario: yaw = -179 deg at rest, reference 179 deg; and the mirror, 179 deg -> -179 deg.
    Property: each is a 2 deg turn (the short way), not 358 deg: the yaw input equals, to 1e-9,
    that of a fresh controller turning 0 -> -2 deg (resp. 0 -> +2 deg). The sign is that of a
    decreasing yaw (wz' = -2.93 v, so v > 0), and the magnitude is below the 0.2 box, where a
    358 deg turn would saturate it."""
    deg = np.pi / 180.0
    for y0, ref, small in ((-179.0, 179.0, -2.0), (179.0, -179.0, 2.0)):
        x = np.zeros(12)
        x[IDX["yaw"]] = y0 * deg
        res = ReferenceController(d).step(x, np.array([0.0, 0.0, 0.0, ref * deg]))
        base = ReferenceController(d).step(np.zeros(12), np.array([0.0, 0.0, 0.0, small * deg]))
        assert res.status[3] == st.SOLVED and base.status[3] == st.SOLVED
        v, v_small = _yaw_input(d, res.u), _yaw_input(d, base.u)
        assert abs(v - v_small) < 1e-9
        assert np.sign(v) == -np.sign(small)
        assert 1e-3 < abs(v) < d.axes["yaw"].input_hi - 1e-3


def test_merge_gives_way_at_either_limit(d):
    """merge_and_clip on axis inputs beyond the box (which the controller never makes, but a
    mistake upstream could): yaw is scaled back exactly to the limit a rotor would cross, the
    upper or the lower one; a base already outside the limits takes yaw out entirely; then every
    rotor is clipped."""
    from quadmpc.firmware_sim.reference.linear import merge_and_clip
    P, us = d.patterns, d.us
    lo, hi = d.config.plant.u_min, d.config.plant.u_max
    for v, limit in (([0.3, 0.0, 0.45, -0.2], hi), ([-0.3, 0.0, -0.35, 0.2], lo)):
        v = np.array(v)
        base = us + v[:3] @ P[:3]
        u = merge_and_clip(P, us, v, lo, hi)
        scale = (u - base)[np.argmax(np.abs(P[3]))] / (P[3] * v[3])[np.argmax(np.abs(P[3]))]
        assert 0.0 < scale < 1.0 and np.isclose(u, base + scale * v[3] * P[3], atol=1e-15).all()
        assert np.isclose(u, limit, atol=1e-15).any() and (u >= lo).all() and (u <= hi).all()
    v = np.array([0.3, 0.0, 0.6, 0.2])          # rotor 3's base is above 1.5 already
    u = merge_and_clip(P, us, v, lo, hi)
    assert np.allclose(u, np.clip(us + v[:3] @ P[:3], lo, hi), atol=1e-15)


def test_fresh_controller_reports_no_disturbance(d):
    ctrl = ReferenceController(d)
    assert ctrl.d_hat() == 0.0 and ctrl.xhat == {}
