"""The built-in vehicles (issue 26 items 2, 5): configs/crazyflie.toml (a 27 g Crazyflie 2.1 at
100 Hz) and configs/x500.toml (PX4's 2 kg x500 at 50 Hz), both X frames described by their rotor
tables; what their comments claim, and their flights with the generated C (float) on the rigid body
and on MuJoCo, a true body with products of inertia the design leaves out included."""
import numpy as np
import pytest
from quadmpc.codegen.config import ConfigError, load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.input_box import input_box
from quadmpc.codegen.model import hover_input
from quadmpc.firmware_sim.controllers import make_controller
from quadmpc.firmware_sim.loop.runner import fly
from test_heading_frame import assert_settles

PRESETS = ("crazyflie", "x500")


@pytest.fixture(scope="module")
def designs():
    cache = {}

    def get(name, overrides=None):
        key = (name, repr(overrides))
        if key not in cache:
            cache[key] = design(load_config(name, overrides))
        return cache[key]
    return get


def test_the_presets_hover_where_their_comments_say():
    """Hover m g / (4 k_F) of each, and the boxes the comments give: the Crazyflie's LP box +-0.0957
    with its boxes, +-0.0207 with the seed's yaw box and z bound; the x500's LP box (x/y +-0.121, z up
    to 0.066, room 0.049) and its own (rotors within [0.122, 0.992], z room 0.135)."""
    cf, x5 = load_config("crazyflie"), load_config("x500")
    assert hover_input(cf.plant) == pytest.approx([0.027 * 9.81 / 0.6] * 4, rel=1e-12)
    assert hover_input(x5.plant) == pytest.approx([2.0643 * 9.81 / (4 * 8.54858)] * 4, rel=1e-12)
    assert input_box(cf).hi["x"] == pytest.approx((0.027 * 9.81 / 0.6 - 0.15 - 0.1) / 2, rel=1e-9)
    seed_boxes = load_config("crazyflie", {"axes": {"yaw": {"input_lo": -0.2, "input_hi": 0.2}, "z": {"input_lo": -0.2}}})
    assert input_box(seed_boxes).hi["x"] == pytest.approx(0.0207, abs=5e-5)
    lp = input_box(load_config("x500", {"design": {"input_box": "lp"}}))
    assert lp.hi["x"] == pytest.approx(0.121, abs=5e-4) and lp.hi["z"] == pytest.approx(0.066, abs=5e-4)
    assert design(load_config("x500", {"design": {"input_box": "lp"}})).axes["z"].d_max == pytest.approx(0.049, abs=5e-4)
    box = input_box(x5)
    assert (box.rotor_min, box.rotor_max) == pytest.approx((0.122, 0.992), abs=5e-4)
    assert design(x5).axes["z"].d_max == pytest.approx(0.135, rel=1e-12)
    assert cf.target.budget_instructions == 840e3 and cf.Ts == 0.01 and x5.Ts == 0.02


def assert_flies(m):
    """Every axis within 8 s, the tilt within the seed's 0.035 rad bound the presets keep (as the
    heading-frame flights), and no QP left unsolved."""
    assert_settles(m)
    assert m["fallback_count"] == 0 and m["unsolved_fraction"] == 0.0, m["status_counts"]


@pytest.mark.slow
@pytest.mark.parametrize("plant", ["rigid", "mujoco"])
@pytest.mark.parametrize("preset", PRESETS)
def test_a_preset_flies_t1_all(designs, preset, plant):
    """T1 all (2 m in x, y, z and 45 degrees at once), the seed's headline scenario: each preset settles
    within 8 s, tilts within its bound and solves every QP, on the rigid body and on MuJoCo."""
    d = designs(preset)
    run, m = fly("t1_all", make_controller("c", d, "float"), d, plant)
    assert_flies(m)


@pytest.mark.slow
def test_an_x_layout_flies_a_true_body_with_products_of_inertia_on_mujoco(designs):
    """Issue 26's acceptance: the x500's rotor tables, MuJoCo applying each rotor's thrust at its
    position, and a true inertia with products of inertia of 4-9 % of the diagonal (a battery off
    centre) that the design never sees: the diagonal step with a 30 degree turn settles within 8 s."""
    products = [0.001, -0.002, 0.0015]          # kg m^2: Ixy, Ixz, Iyz
    d = designs("x500", {"plant": {"true_inertia": products}})
    assert np.array_equal(d.axes["x"].K, designs("x500").axes["x"].K)     # the design is the nominal one
    run, m = fly("t1_diag_yaw30", make_controller("c", d, "float"), d, "mujoco")
    assert_flies(m)
    assert max(m["final_error"].values()) < 0.01


def test_a_config_extends_another(tmp_path):
    """`extends` names the config a file starts from (a built-in's name, or a file beside it); the
    file's own keys apply on top, and a chain that comes back to itself is an error that says so."""
    (tmp_path / "base.toml").write_text('extends = "crazyflie"\n[axes.x]\nR = 7.0\n')
    (tmp_path / "mine.toml").write_text('extends = "base.toml"\n[axes.x]\nN = 15\n')
    mine = load_config(tmp_path / "mine.toml")
    assert (mine.axes["x"].N, mine.axes["x"].R, mine.Ts, mine.qp_solver) == (15, 7.0, 0.01, "active_set")
    assert mine.plant.rotors == load_config("crazyflie").plant.rotors
    (tmp_path / "a.toml").write_text('extends = "b.toml"\n')
    (tmp_path / "b.toml").write_text('extends = "a.toml"\n')
    with pytest.raises(ConfigError, match="'extends' comes back to itself"):
        load_config(tmp_path / "a.toml")
    (tmp_path / "c.toml").write_text('extends = 3\n')
    with pytest.raises(ConfigError, match="'extends' must name a config"):
        load_config(tmp_path / "c.toml")
