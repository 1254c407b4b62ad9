"""Model: trim, linearization, ZOH and the four subsystems pin SPEC §2's numbers."""
import numpy as np
import pytest
from quadmpc.codegen.config import load_config
from quadmpc.codegen.input_box import input_box, rotor_range
from quadmpc.codegen.model import c2d, decompose, dynamics_casadi, dynamics_numpy, hover_input, merge, split, trim


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def test_trim_is_an_equilibrium(cfg):
    xs, us = trim(cfg.plant)
    assert us == pytest.approx(np.full(4, 0.700714285714), abs=1e-12)
    assert np.abs(dynamics_numpy(cfg.plant)(xs, us)).max() < 1e-12
    xs[5] = 1.0   # any yaw
    assert np.abs(dynamics_numpy(cfg.plant)(xs, us)).max() < 1e-12


def test_numpy_twin_matches_casadi(cfg):
    rng = np.random.default_rng(0)
    f, fc = dynamics_numpy(cfg.plant), dynamics_casadi(cfg.plant)
    for _ in range(20):
        x, u = rng.normal(size=12), rng.uniform(0, 1.5, 4)
        assert np.allclose(f(x, u), np.array(fc(x, u)).ravel(), atol=1e-12, rtol=0)


def test_spec_discrete_x_system(cfg):
    """SPEC §2: with Ts = 0.2 the discrete x-system is exactly these (to the digits given)."""
    x = decompose(cfg.plant, 0.2)["x"]
    A = [[1, 0, 0, 0], [0.2, 1, 0, 0], [0.1962, 1.962, 1, 0], [0.01308, 0.1962, 0.2, 1]]
    assert np.allclose(x.A, A, atol=5e-6)
    assert np.allclose(x.B.ravel(), [0.224, 0.0224, 0.01465, 0.000732], atol=5e-6)


def test_continuous_input_rows(cfg):
    s = decompose(cfg.plant, 0.2)
    assert s["x"].Bc[0, 0] == pytest.approx(1.12) and s["y"].Bc[0, 0] == pytest.approx(1.12)
    assert s["z"].Bc[0, 0] == pytest.approx(14.0)
    assert s["yaw"].Bc[0, 0] == pytest.approx(-2.933333, abs=1e-6)
    assert s["x"].Ac[2, 1] == pytest.approx(9.81) and s["y"].Ac[2, 1] == pytest.approx(-9.81)


def test_zoh_of_double_integrator():
    A, B = c2d(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([[1.0], [0.0]]), 0.5)
    assert np.allclose(A, [[1, 0], [0.5, 1]]) and np.allclose(B.ravel(), [0.5, 0.125])


def test_merge_split_inverse(cfg):
    v = {"x": 0.1, "y": -0.2, "z": 0.05, "yaw": 0.15}
    u = merge(cfg.plant, v)
    assert split(cfg.plant, u) == pytest.approx(v)
    assert u == pytest.approx(hover_input(cfg.plant) + np.array([-0.1 + 0.05 - 0.15,
                                                                  -0.2 + 0.05 + 0.15,
                                                                  0.1 + 0.05 - 0.15,
                                                                  0.2 + 0.05 + 0.15]))


def test_handout_box_excursion(cfg):
    """SPEC §2: at one corner of the handout box a rotor reaches 1.50071."""
    b = input_box(cfg)
    assert b.rotor_max == pytest.approx(1.500714, abs=1e-6)


def test_lp_box():
    """SPEC §2: the LP box is ±0.3007, [-0.2, 0.2986], ±0.2 and every corner is admissible."""
    c = load_config(overrides={"design": {"input_box": "lp"}})
    b = input_box(c)
    assert b.hi["x"] == pytest.approx(0.3007, abs=1e-4) and b.lo["y"] == pytest.approx(-0.3007, abs=1e-4)
    assert b.lo["z"] == -0.2 and b.hi["z"] == pytest.approx(0.2986, abs=1e-4)
    assert (b.lo["yaw"], b.hi["yaw"]) == (-0.2, 0.2)
    lo, hi = rotor_range(c.plant, b.lo, b.hi)
    assert lo >= -1e-12 and hi <= 1.5 + 1e-12
    assert max(hi - 1.5, -lo) > -1e-9     # and it is the largest: some rotor touches a limit
