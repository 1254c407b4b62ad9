"""The dual active-set QP solver (issue 12): its config, its least-distance data, the generated C
against its numpy twin (bit for bit in double and in float), both against DAQP (the exactness
oracle, primal_tol 1e-10) on random feasible parameters of every axis (the default QPs: soft state
constraints, so a diagonal Hessian, a linear term and slack variables; and the hard form), its caps
and the fallback, the generated tree.

The full 10^5 samples per axis run in `quadmpc bench --parts qp` (results/bench_qp_samples.json);
here SAMPLES per axis keep the suite fast.
"""
import shutil
import subprocess
from dataclasses import replace

import daqp
import numpy as np
import pytest
from conftest import SCENARIOS
from quadmpc.codegen import status as st
from quadmpc.codegen.active_set import active_set_qp
from quadmpc.codegen.config import AXES, ConfigError, load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.emit_linear import generate
from quadmpc.codegen.model import IDX
from quadmpc.firmware_sim.bench import qp as bench_qp
from quadmpc.firmware_sim.bench.qp_samples import FeasibleSampler
from quadmpc.firmware_sim.host.linear import CController, generated_dir
from quadmpc.firmware_sim.host.qp import ActiveSetC
from quadmpc.firmware_sim.loop.runner import fly
from quadmpc.firmware_sim.loop.scenario import load_scenario
from quadmpc.firmware_sim.reference import active_set as twin
from quadmpc.firmware_sim.reference.linear import ReferenceController, fallback, merge_and_clip

SAMPLES = 2000
# Measured on 1e5 samples per axis (results/bench_qp_samples.json, the soft-constrained default):
# the double build's plan within 3.1e-12 of DAQP's, every solve solved; the float build (its final
# check on the data's two parts, rows near their bound to tolerances.final = 1e-7) at p95 5.7e-8
# on x/y (the rounding of a plan entry near 1 to float), 2.1e-7 on z, 5.0e-8 on yaw, its largest
# 2.4e-7 on z and 6.0e-8 on yaw; on x/y a few ill-conditioned working sets (l2 = 3e5: multipliers up
# to 7e4) stay far off (largest 5.7e-3 / 5.5e-3) and 0.05 % of their solves fail (fallback). Before
# the two parts the float p95 was 2.4e-4 on x/y, 2.0e-6 on z, 3.5e-7 on yaw. The bounds below
# leave a factor of 2-4 over SAMPLES draws.
DOUBLE_TOL = 1e-9
FLOAT_P95 = {"x": 2e-7, "y": 2e-7, "z": 6e-7, "yaw": 2e-7}
FLOAT_MAX = {"x": 2e-3, "y": 2e-3, "z": 6e-7, "yaw": 2e-7}
FLOAT_SOLVED = {"x": 0.998, "y": 0.998, "z": 0.999, "yaw": 0.999}
# The flight profile's x/y (l2 = 1e3, l1 = 300), measured on 1e5 cold samples per axis (the "flight"
# rows): every solve solved in both builds; double within 6.0e-11; float p95 5.5e-8, largest 3.2e-6
# (x) and 1.4e-6 (y), the first input z0 within 6.0e-8. With the float data alone (M, the bounds'
# maps and the plan's map rounded to float, rows near their bound checked to the primal tolerance
# 3e-6, the state before the data's two parts): p95 3.0e-6 / 3.1e-6, largest 3.9e-4 / 5.5e-4, z0
# 2.0e-5 / 1.4e-4, which every float bound below fails.
FLIGHT_SAMPLES = 20_000
FLIGHT_P95 = {"double": DOUBLE_TOL, "float": 2e-7}
FLIGHT_MAX = {"double": DOUBLE_TOL, "float": 1e-5}
# the degraded-sensing QPs ([degraded], the angle rows at 0.07 rad): a worst case ten times the
# nominal QPs' (`quadmpc bench --parts qp`, 1e5 per axis: 2.9e-5 on x, p95 5.2e-8); the issue's
# float target, 1e-4, is the bound
FLIGHT_MAX_DEGRADED = {"double": DOUBLE_TOL, "float": 1e-4}
FLIGHT_Z0 = {"double": DOUBLE_TOL, "float": 2e-7}           # largest |z0 - z0*|
FLIGHT_Z0_P95 = {"double": DOUBLE_TOL, "float": 1.5e-7}
FLIGHT_SOLVED = {"double": 1.0, "float": 0.9995}


@pytest.fixture(scope="module")
def uncapped():
    """The active-set design with its caps lifted (the iteration counts are the solver's own)."""
    return design(bench_qp.uncapped_config())


@pytest.fixture(scope="module")
def builds(uncapped):
    return {real: ActiveSetC(generated_dir(uncapped.config, real)) for real in ("double", "float")}


@pytest.fixture(scope="module")
def samples(uncapped):
    """{axis: (sampler, theta, exact)}: SAMPLES feasible parameters per axis and DAQP's optimum."""
    out = {}
    for a in AXES:
        s = FeasibleSampler(uncapped, a, seed=7)
        theta, ex, _ = s.sample(SAMPLES)
        out[a] = (s, theta, ex)
    return out


def test_config_selects_and_validates_the_solver():
    assert load_config().qp_solver == "active_set" and load_config("osqp").qp_solver == "osqp"
    c = load_config(overrides={"active_set": {"max_iter": {"z": 7}}})
    assert c.qp_solver == "active_set" and c.active_set.max_iter["z"] == 7
    for over, words in [({"qp": {"solver": "daqp"}}, ["qp.solver", "'active_set'"]),
                        ({"active_set": {"max_iter": {"x": 0}}}, ["active_set.max_iter.x", "[1, 10000]"]),
                        ({"active_set": {"max_iter": {"w": 3}}}, ["active_set.max_iter.w", "allowed"]),
                        ({"active_set": {"float": {"primal": 0.0}}}, ["active_set.float.primal", "(0.0, 0.01]"])]:
        with pytest.raises(ConfigError) as err:
            load_config(overrides=over)
        assert all(w in str(err.value) for w in words), str(err.value)


def daqp_optimum(qp, theta: np.ndarray):
    q, l, u = qp.vectors(theta[:qp.n], theta[qp.n:2 * qp.n], theta[-1])
    z, _, flag, _ = daqp.solve(np.array(qp.P), q, qp.A, np.minimum(u, 1e30), np.maximum(l, -1e30),
                               np.zeros(qp.nc, dtype=np.int32), primal_tol=1e-10)
    return z, flag


def test_least_distance_form_refuses_what_it_cannot_take(default_design):
    qp = default_design.axes["x"].qp
    with pytest.raises(ValueError, match="diagonal"):
        active_set_qp(replace(qp, P=np.eye(qp.nz) + 0.1), 10, {})
    cl = qp.cl.copy()
    cl[0] = qp.cu[0]
    with pytest.raises(ValueError, match="equality"):
        active_set_qp(replace(qp, cl=cl), 10, {})
    Mu = qp.Mu.copy()
    Mu[0, 0] += 1.0
    with pytest.raises(ValueError, match="different maps"):
        active_set_qp(replace(qp, Mu=Mu), 10, {})


def test_cold_working_set_is_the_hover_plans(default_design):
    """Soft state constraints (the default): every slack sits at its bound 0 at hover, the rest is
    free; hard constraints: nothing binds at hover."""
    aq, qp = default_design.axes["x"].active_set, default_design.axes["x"].qp
    slack = qp.rows["slack"]
    assert (aq.cold[slack.start:slack.stop] == -1).all() and not np.delete(aq.cold, range(slack.start, slack.stop)).any()
    hard = design(load_config(overrides={"soft_constraints": {"enabled": False}}))
    assert not hard.axes["x"].active_set.cold.any()


@pytest.mark.parametrize("axis", AXES)
def test_double_build_is_exact_on_random_feasible_parameters(builds, samples, uncapped, axis):
    """Every sampled QP solved cold by the C double build: the plan within 1e-9 of DAQP's, and the
    same active set wherever the exact solution is not degenerate."""
    _, theta, ex = samples[axis]
    aq = uncapped.axes[axis].active_set
    r = builds["double"].solve(axis, theta)
    ok = r["status"] == st.SOLVED
    assert ok.all()
    assert np.abs(r["z"] - ex.z)[ok].max() <= DOUBLE_TOL
    assert np.abs(r["z0"] - ex.z[:, 0])[ok].max() <= DOUBLE_TOL
    signs, clear = bench_qp.exact_active_set(aq, theta, ex.z)
    clear &= ok
    assert clear.mean() > 0.9
    assert (r["set"][clear] == signs[clear]).all(axis=1).mean() >= 0.999


@pytest.mark.parametrize("axis", AXES)
def test_warm_starts_are_exact_too(builds, samples, uncapped, axis):
    """From the shifted working set of the QP one step earlier (the nominal successor) and of an
    unrelated sample (a reference jump): still DAQP's optimum to 1e-9."""
    sampler, theta, ex = samples[axis]
    qp = uncapped.axes[axis].qp
    c = builds["double"]
    cold = c.solve(axis, theta)
    warm = np.array([qp.shift(np.zeros(qp.nz), s)[1] for s in cold["set"]])
    nxt = sampler.successors(theta, ex)
    ex1 = sampler.oracle.exact(nxt)
    ok = ex1.flag == 1
    assert ok.mean() > 0.9            # the successor of a plan on the boundary may round outside
    r = c.solve(axis, nxt[ok], warm[ok])
    solved = r["status"] == st.SOLVED
    assert solved.mean() >= 0.999
    assert np.abs(r["z"] - ex1.z[ok])[solved].max() <= DOUBLE_TOL
    r = c.solve(axis, theta, np.roll(warm, 1, axis=0))
    solved = r["status"] == st.SOLVED
    assert solved.mean() >= 0.999
    assert np.abs(r["z"] - ex.z)[solved].max() <= DOUBLE_TOL


@pytest.mark.parametrize("axis", AXES)
def test_float_build_stays_close(builds, samples, uncapped, axis):
    _, theta, ex = samples[axis]
    r = builds["float"].solve(axis, theta)
    ok = r["status"] == st.SOLVED
    assert ok.mean() >= FLOAT_SOLVED[axis]
    err = np.abs(r["z"] - ex.z).max(axis=1)[ok]
    assert np.percentile(err, 95) <= FLOAT_P95[axis] and err.max() <= FLOAT_MAX[axis]


@pytest.mark.parametrize("degraded", [False, True])
@pytest.mark.parametrize("axis", ["x", "y"])
def test_flight_profile_float_build_is_accurate(axis, degraded):
    """The flight profile's soft x/y QPs (configs/flight.toml: l2_weight 1e3, whose working sets are
    well conditioned where 3e5's are not, and l1_weight 300, which bounds the slacks' multipliers),
    cold: the double build solves every one exactly (no exchange of nearly dependent rows ends it
    as a cycle), the float build almost every one, its plan at the p95 and its first input within
    the float rounding of DAQP's (the final check on the data's two parts, compensated). The same
    for its degraded-sensing QPs (quad_qp_x_degraded: the angle rows at 0.07 rad; the parameters
    feasible there), with a largest plan error within the issue's float target."""
    d = design(bench_qp.uncapped_config(load_config("flight").effective))
    view = bench_qp.degraded_view(d) if degraded else d
    theta, ex, _ = FeasibleSampler(view, axis, seed=7).sample(FLIGHT_SAMPLES)
    largest = FLIGHT_MAX_DEGRADED if degraded else FLIGHT_MAX
    for real in ("double", "float"):
        r = ActiveSetC(generated_dir(d.config, real)).solve(axis, theta, degraded=degraded)
        ok = r["status"] == st.SOLVED
        assert ok.mean() >= FLIGHT_SOLVED[real], real
        err = np.abs(r["z"] - ex.z).max(axis=1)[ok]
        assert err.max() <= largest[real] and np.percentile(err, 95) <= FLIGHT_P95[real], real
        e0 = np.abs(r["z0"] - ex.z[:, 0])[ok]
        assert e0.max() <= FLIGHT_Z0[real] and np.percentile(e0, 95) <= FLIGHT_Z0_P95[real], real


@pytest.mark.parametrize("real", ["double", "float"])
@pytest.mark.parametrize("axis", AXES)
def test_c_and_twin_take_the_same_steps(builds, samples, uncapped, axis, real):
    """The numpy twin in the build's real type: the same statuses, iterations, working sets and
    plans as the C, bit for bit, cold and warm (a sample of 200; 30 of the soft x/y QPs, whose
    cold starts run to 200 iterations of the Python loops)."""
    _, theta, _ = samples[axis]
    aq, qp = uncapped.axes[axis].active_set, uncapped.axes[axis].qp
    theta = theta[:30 if axis in ("x", "y") else 200]
    cold = builds[real].solve(axis, theta)
    warm = np.roll([qp.shift(np.zeros(qp.nz), s)[1] for s in cold["set"]], 1, axis=0)
    for w, r in ((None, cold), (warm, builds[real].solve(axis, theta, warm))):
        for i, t in enumerate(theta):
            sol = twin.solve(aq, t, None if w is None else w[i], real=real)
            assert (sol.status, sol.iterations) == (r["status"][i], r["iterations"][i])
            assert (sol.signs == r["set"][i]).all() and sol.z0 == r["z0"][i] and (sol.z == r["z"][i]).all()


def test_iteration_counts_stay_below_the_caps(builds, samples, uncapped):
    """Cold and warm from the previous step's plan (the nominal successor): the double build's
    counts below the host caps, which the 1e5 samples of the benchmark set with a margin
    (configs/osqp.toml, the design these samples are of); the float build's too wherever it solves
    (rounding can make it cycle, and the cap then ends the solve)."""
    caps = load_config("osqp").active_set.max_iter
    for a in AXES:
        sampler, theta, ex = samples[a]
        qp = uncapped.axes[a].qp
        for real, c in builds.items():
            cold = c.solve(a, theta)
            warm = np.array([qp.shift(np.zeros(qp.nz), s)[1] for s in cold["set"]])
            nxt = c.solve(a, sampler.successors(theta, ex), warm)
            for r in (cold, nxt):
                assert r["iterations"][r["status"] == st.SOLVED].max() < caps[a], (a, real)


def test_hard_form_is_exact_too():
    """With hard state constraints (soft_constraints.enabled = false: 20 variables, the identity
    Hessian, no linear term) the C double build gives DAQP's optimum to 1e-9 on x, cold and warm."""
    cfg = bench_qp.active_set_config({"soft_constraints": {"enabled": False},
                                      "active_set": {"max_iter": {a: 10000 for a in AXES}}})
    d = design(cfg)
    c = ActiveSetC(generated_dir(cfg, "double"))
    sampler = FeasibleSampler(d, "x", seed=3)
    theta, ex, _ = sampler.sample(500)
    qp = d.axes["x"].qp
    assert qp.nz == 20 and (np.diag(qp.P) == 1).all() and not qp.cq.any()
    r = c.solve("x", theta)
    assert (r["status"] == st.SOLVED).all()
    assert np.abs(r["z"] - ex.z).max() <= DOUBLE_TOL
    warm = np.roll([qp.shift(np.zeros(qp.nz), s)[1] for s in r["set"]], 1, axis=0)
    r = c.solve("x", theta, warm)
    assert np.abs(r["z"] - ex.z).max() <= DOUBLE_TOL


def test_refactorization_path_agrees(uncapped, samples, tmp_path):
    """A primal tolerance no factorization meets (1e-30) sends every solve down the drift path:
    refactor from scratch, then SOLVER_ERROR; the C and the twin take it identically."""
    cfg = bench_qp.active_set_config({"active_set": {"double": {"primal": 1e-30},
                                                     "max_iter": {a: 10000 for a in AXES}}})
    d = design(cfg)
    c = ActiveSetC(generated_dir(cfg, "double"))
    _, theta, _ = samples["x"]
    r = c.solve("x", theta[:50])
    assert (r["status"] == st.SOLVER_ERROR).any()
    refactored = 0
    for i, t in enumerate(theta[:50]):
        sol = twin.solve(d.axes["x"].active_set, t)
        assert (sol.status, sol.iterations) == (r["status"][i], r["iterations"][i])
        refactored += sol.refactorizations
    assert refactored > 0


def test_every_axis_at_its_cap_falls_back(default_design):
    """Caps of 1 and a step that needs more on every axis (1.5 m away in x, y and z, 1 rad in yaw):
    every axis reports MAX_ITER after exactly one iteration and applies the fallback, the saturated
    LQR law on the governed error: the C float build and the twin give the same rotor commands."""
    cfg = bench_qp.active_set_config({"active_set": {"max_iter": {a: 1 for a in AXES}}})
    d = design(cfg)
    c = CController(generated_dir(cfg, "float"))
    py = ReferenceController(d)
    x, ref = np.zeros(12), np.array([1.5, -1.5, 1.5, 1.0])
    rc, rp = c.step(x, ref), py.step(x, ref)
    assert list(rc.status) == list(rp.status) == [st.MAX_ITER] * 4
    assert list(rc.iterations) == [1] * 4
    v = []
    for a in AXES:
        ax = d.axes[a]
        xs, us, _ = ax.target(ref[ax.ref_index], 0.0)
        v.append(fallback(d, ax, x[list(ax.sub.index)], xs, us))
    u = merge_and_clip(d.patterns, d.us, np.array(v), d.config.plant.u_min, d.config.plant.u_max)
    assert np.abs(rc.u - u).max() <= 1e-6 and np.abs(rp.u - u).max() <= 1e-12
    assert np.abs(np.array(v)).min() > 0.01       # every axis commands a move: the fallback is live


def test_a_qp_longer_than_its_cap_continues_over_the_next_steps():
    """A vehicle at y = -1 m flying at -1.2 m/s towards a reference at -2 m must brake through the
    reference; the flight profile's y QP then needs more than its cap of 30 iterations. The capped
    solve's working set is the next step's warm start, so the axis solves from the second step on
    (measured: 30, 15, 7, 10, 10 iterations) and overshoots to -3.36 m, instead of falling back
    until the LQR law has slowed the vehicle (restarting from the first aged plan every step: the
    mutant "active set: a capped solve ages the plan" of `quadmpc mutate`). The twin and the C
    double build take the same statuses and counts, the float build the same statuses."""
    d = design(load_config("flight"))
    x0 = np.zeros(12)
    x0[IDX["py"]], x0[IDX["vy"]] = -1.0, -1.2
    sc = replace(load_scenario(SCENARIOS / "t1_y.toml"), x0=tuple(x0))
    runs = {kind: fly(sc, ctl, d)[0] for kind, ctl in (
        ("python", ReferenceController(d)), ("double", CController(generated_dir(d.config, "double"))),
        ("float", CController(generated_dir(d.config, "float"))))}
    y = AXES.index("y")
    status = runs["python"].status[:, y]
    assert status[0] == st.MAX_ITER and (status[1:] == st.SOLVED).all()
    assert runs["python"].iterations[0, y] == d.axes["y"].active_set.max_iter
    assert (runs["double"].status == runs["python"].status).all()
    assert (runs["double"].iterations == runs["python"].iterations).all()
    assert (runs["float"].status == runs["python"].status).all()
    assert runs["python"].x[:, IDX["py"]].min() > -3.6


def test_census_of_compared_dual_steps():
    """Why the iteration count is not certified over the parameter region (firmware_sim/bench/qp.py,
    census): on cold z solves of the flight profile the leaving constraint of a dual step is often
    chosen among two nonzero multipliers (a quadric boundary in theta; measured: 715 of 2000
    solves), on yaw never (0 of 2000): 200 samples each show at least 10 % and none."""
    c = bench_qp.census(design(load_config("flight")), count=200, axes=("z", "yaw"))
    assert c["z"]["with_compared_step"] >= 20 and c["z"]["compared_steps_max"] >= 2
    assert c["yaw"]["with_compared_step"] == 0
    assert c["z"]["iterations_max"] > 3 and c["yaw"]["iterations_max"] > 3     # real solves, not trivial


def test_certification_regions_give_the_twins_counts():
    """The certifier (firmware_sim/bench/certify.py) follows the cold yaw solve of the flight profile
    over its feasible set for 60 passes: at the Chebyshev center of every final region it found,
    the twin (double, caps lifted) solves with that region's status and iteration count, so its
    exact-arithmetic mirror takes the solver's decisions. It does not finish in 60 passes (nor in
    3000: `quadmpc bench --parts certify`)."""
    from quadmpc.firmware_sim.bench import certify
    d = design(load_config("flight"))
    c = certify.certify(d, "yaw", max_nodes=60)
    assert not c.certified and "passes" in c.why_not and len(c.leaves) >= 10
    sampler = FeasibleSampler(d, "yaw", seed=0)
    for H, h, iterations, status in c.leaves:
        p = certify.center(sampler, H, h)
        sol = twin.solve(d.axes["yaw"].active_set, sampler.T @ p, real="double", max_iter=10_000)
        assert (sol.iterations, sol.status) == (iterations, st.SOLVED if status == "solved" else st.SOLVER_ERROR)


@pytest.fixture(scope="module")
def as_trees(tmp_path_factory):
    base = tmp_path_factory.mktemp("as")
    cfg = bench_qp.active_set_config()
    return {"a": (base / "a", generate(cfg, base / "a")), "b": (base / "b", generate(cfg, base / "b")),
            "double": (base / "d", generate(cfg, base / "d", "double"))}


def test_generated_tree_needs_no_osqp_and_is_deterministic(as_trees):
    (a, ma), (b, mb) = as_trees["a"], as_trees["b"]
    assert not (a / "osqp").exists() and ma == mb
    assert {"quad_qp.h", "quad_qp.c", "quad_qp_data.c"} <= set(ma["files"])
    assert "osqp" not in ma
    assert ma["active_set"]["x"]["max_iter"] == bench_qp.active_set_config().active_set.max_iter["x"]
    for rel in ma["files"]:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel
    text = "".join((a / f).read_text() for f in ("quad_mpc.c", "quad_mpc.h", "Makefile"))
    assert "osqp" not in text.lower()


@pytest.mark.parametrize("which", ["a", "double"])
def test_generated_c_compiles_clean_and_uses_no_heap(as_trees, which, tmp_path):
    folder, _ = as_trees[which]
    for src in ("quad_mpc.c", "quad_qp.c", "quad_qp_data.c"):
        subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wshadow", "-pedantic",
                        *(["-Wdouble-promotion"] if which == "a" else []), "-O2", f"-I{folder}", "-c",
                        str(folder / src), "-o", str(tmp_path / (src + ".o"))], check=True)
    copy = tmp_path / "drop_in"
    shutil.copytree(folder, copy)
    subprocess.run(["make", "-s", "-C", str(copy)], check=True, capture_output=True)
    subprocess.run(["ld", "-r", "--whole-archive", str(copy / "build" / "libquad_mpc.a"), "-o", str(tmp_path / "all.o")],
                   check=True)
    undefined = subprocess.run(["nm", "-u", str(tmp_path / "all.o")], check=True, capture_output=True, text=True).stdout
    assert {line.split()[-1] for line in undefined.splitlines() if line.strip()} <= {
        "memset", "memcpy", "fmodf", "fmod", "fabsf", "fabs", "sqrtf", "sqrt", "fmaf", "fma"}


@pytest.mark.slow
@pytest.mark.parametrize("real", ["double", "float"])
def test_the_packed_gram_of_long_qps_takes_the_twins_steps(real):
    """Past 256 rows (the Crazyflie preset's 100 Hz terminal sets give its x/y QPs 345) the C keeps
    each Gram matrix once, its lower triangle packed by rows (the dense and sparse copies would not
    fit 1 MB of flash), the rows before the terminal ones sparse, and takes the terminal rows' values
    through the terminal state (every axis of the design): the same statuses, iterations, working
    sets and plans as the twin, which reads the full matrix, bit for bit, cold and warm (a few
    samples: the twin's loops are slow)."""
    d = design(bench_qp.uncapped_config(load_config("crazyflie").effective))
    gen = generated_dir(d.config, real)
    data = (gen / "quad_qp_data.c").read_text()
    assert max(d.axes[a].active_set.nc for a in AXES) > 256
    assert "lower triangle by rows" in data
    for a in AXES:
        t0 = d.axes[a].active_set.t0
        assert t0 < d.axes[a].active_set.nc and f"{a}_grow[{t0 + 1}]" in data and f"{a}_tg[" in data
    c = ActiveSetC(gen)
    for axis in ("x", "yaw"):
        aq, qp = d.axes[axis].active_set, d.axes[axis].qp
        theta, _, _ = FeasibleSampler(d, axis, seed=3).sample(8)
        cold = c.solve(axis, theta)
        warm = np.roll([qp.shift(np.zeros(qp.nz), s)[1] for s in cold["set"]], 1, axis=0)
        for w, r in ((None, cold), (warm, c.solve(axis, theta, warm))):
            assert (r["status"] == st.SOLVED).all()
            for i, t in enumerate(theta):
                sol = twin.solve(aq, t, None if w is None else w[i], real=real)
                assert (sol.status, sol.iterations) == (r["status"][i], r["iterations"][i])
                assert (sol.signs == r["set"][i]).all() and sol.z0 == r["z0"][i] and (sol.z == r["z"][i]).all()
                if real == "double":   # the factored values are G's: the twin on the plain Gram rows agrees
                    plain = twin.solve(replace(aq, t0=aq.nc, TG=aq.TG[:0], TC=aq.TC[:, :0]), t,
                                       None if w is None else w[i], real=real)
                    assert plain.status == st.SOLVED and np.abs(plain.z - sol.z).max() < 1e-9
