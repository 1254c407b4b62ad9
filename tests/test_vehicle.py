"""A vehicle is its rotors (issue 26 item 1): G, the axis patterns and the hover trim of any
four-rotor layout, the config's rotor tables and their errors, the plants flying them (item 5)."""
import dataclasses

import numpy as np
import pytest
from quadmpc.codegen.config import ConfigError, dump_toml, load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.emit_linear import render_context, write_tree
from quadmpc.codegen.nmpc_problem import nmpc_problem
from quadmpc.codegen.model import IDX, body_inertia, dynamics_numpy, hover_input, merge, split
from quadmpc.codegen.vehicle import mixing_matrix, patterns
from quadmpc.firmware_sim.controllers import make_controller
from quadmpc.firmware_sim.loop.disturbances import Mismatch
from quadmpc.firmware_sim.loop.mujoco_plant import MujocoPlant
from quadmpc.firmware_sim.loop.plant import Plant
from quadmpc.firmware_sim.loop.runner import fly

TS = 0.2
AXIS_ROW = {"x": 2, "y": 1, "z": 0, "yaw": 3}     # the force or moment each axis input makes
A = 0.2 / np.sqrt(2.0)                            # arm 0.2 m at 45 degrees


def rotor_tables(positions, directions=("cw", "ccw", "cw", "ccw"), k_F=(28.0,) * 4, k_M=(11.0,) * 4) -> dict:
    """Overrides giving [plant] one rotor table per position (x, y), m."""
    return {"plant": {"rotor": [dict(position=list(p), direction=d, k_F=f, k_M=m)
                                for p, d, f, m in zip(positions, directions, k_F, k_M)]}}


X_FRAME = rotor_tables([(A, A), (-A, A), (-A, -A), (A, -A)])
H_FRAME = rotor_tables([(0.1, 0.25), (-0.1, 0.25), (-0.1, -0.25), (0.1, -0.25)])
ASYMMETRIC = rotor_tables([(0.14, -0.18), (0.2, 0.15), (-0.16, 0.17), (-0.18, -0.12)],
                          k_F=(27.0, 28.0, 29.0, 28.5), k_M=(10.5, 11.0, 11.5, 11.2))


def test_the_seed_plus_frame_is_spec_exactly():
    p = load_config().plant
    kFL = 28.0 * 0.2        # k_F L: 5.6 to the last bit of today's G
    assert np.array_equal(mixing_matrix(p), [[28, 28, 28, 28], [0, kFL, 0, -kFL], [-kFL, 0, kFL, 0], [11, -11, 11, -11]])
    assert kFL == pytest.approx(5.6, abs=1e-15)
    T = patterns(p)
    # SPEC §2's table, yaw's sign flip included, to the bit
    for axis, pattern in {"x": [-1, 0, 1, 0], "y": [0, 1, 0, -1], "z": [1, 1, 1, 1], "yaw": [-1, 1, -1, 1]}.items():
        assert np.array_equal(T[axis], pattern), axis
    assert np.array_equal(hover_input(p), np.full(4, p.mass * p.gravity / (4 * p.k_F)))
    # the split of orthogonal patterns is T / (T . T), exactly
    d = design(load_config())
    for a, ax in d.axes.items():
        assert np.array_equal(ax.split, T[a] / float(T[a] @ T[a])), a


def test_an_x_frame_makes_each_force_and_moment_alone():
    p = load_config(overrides=X_FRAME).plant
    G = mixing_matrix(p)
    assert abs(np.linalg.det(G)) > 1.0
    T = patterns(p)
    assert np.array_equal(T["x"], [-1, 1, 1, -1]) and np.array_equal(T["y"], [1, 1, -1, -1])
    # each pattern: its own force or moment, positive (yaw's negative, SPEC §2), nothing else
    for axis, row in AXIS_ROW.items():
        FM = G @ T[axis]
        assert np.sign(FM[row]) == (-1 if axis == "yaw" else 1)
        assert np.abs(np.delete(FM, row)).max() < 1e-12 * abs(FM[row]), axis
    # merged inputs give the sum of the pure forces and moments; split inverts the merge
    v = {"x": 0.1, "y": -0.2, "z": 0.05, "yaw": 0.15}
    u = merge(p, v)
    FM = G @ (u - hover_input(p))
    expected = np.zeros(4)
    for axis, row in AXIS_ROW.items():
        expected[row] = (G @ T[axis])[row] * v[axis]
    np.testing.assert_allclose(FM, expected, rtol=0, atol=1e-12)
    assert split(p, u) == pytest.approx(v, abs=1e-15)
    assert G @ hover_input(p) == pytest.approx([p.mass * p.gravity, 0, 0, 0], abs=1e-12)


@pytest.mark.parametrize("layout", [H_FRAME, ASYMMETRIC], ids=["H", "asymmetric"])
def test_layouts_design_and_hover_holds(layout):
    cfg = load_config(overrides=layout)
    d = design(cfg)
    assert set(d.axes) == {"x", "y", "z", "yaw"}
    p = dataclasses.replace(cfg.plant, model="rigid")
    u = merge(p, {a: 0.0 for a in d.axes})
    assert np.array_equal(u, d.us)
    x = np.zeros(12)
    plant = Plant(p, TS)
    for k in range(25):     # 5 s from hover, zero axis inputs
        x = plant.step(x, u, k * TS)
    assert np.abs(x).max() < 1e-9


def test_an_asymmetric_layout_flies_its_own_hover_per_rotor(tmp_path):
    """Asymmetric arms and unequal k_F: a hover command per rotor. The linear C holds it per rotor
    (US_HOVER[4]) and flies t1_all on the rigid body as the seed's frame does (within 8 s, the tilt
    bound); the NMPC takes one hover for every rotor, so `generate --nmpc` leaves it out and says so."""
    cfg = load_config(overrides={**ASYMMETRIC, "design": {"input_box": "lp"}})
    d = design(cfg)
    assert np.ptp(d.us) > 0.05       # its hover differs per rotor
    ctx = render_context(d, "float")
    assert ctx["hover_r"] == "US_HOVER[r]" and len(ctx["us_hover"]) == 4
    assert render_context(design(load_config()), "float")["hover_r"] == "US_HOVER"     # the seed's one
    run, m = fly("t1_all", make_controller("c", d, "float"), d, "rigid")
    assert all(s is not None and s <= 8.0 for s in m["settling_time_s"].values()), m["settling_time_s"]
    assert max(m["max_abs_roll_rad"], m["max_abs_pitch_rad"]) <= 0.0351 and m["fallback_count"] == 0
    manifest = write_tree(d, tmp_path / "gen", "float", with_nmpc=True)
    assert "hover command differs per rotor" in manifest["nmpc_not_generated"]
    assert not (tmp_path / "gen" / "nmpc").exists() and "US_HOVER[4]" in (tmp_path / "gen" / "quad_mpc.c").read_text()
    with pytest.raises(ConfigError, match="'plant.rotor'.*the NMPC takes one hover command"):
        nmpc_problem(cfg)


@pytest.mark.parametrize("over, words", [
    (rotor_tables([(-0.2, 0.0), (-0.1, 0.0), (0.1, 0.0), (0.2, 0.0)]), ["'plant.rotor'", "condition number inf"]),
    (rotor_tables([(A, A), (-A, A), (-A, -A), (A, -A)], directions=("cw",) * 4), ["'plant.rotor'", "condition number"]),
    (rotor_tables([(A, A), (-A, A), (-A, -A), (A, -A)], k_F=(5.0,) * 4), ["plant.u_min/u_max", "hover", "3.924"]),
    (rotor_tables([(A, A), (-A, A), (-A, -A)]), ["'plant.rotor'", "4 [[plant.rotor]] tables", "got 3"]),
    (rotor_tables([(A, A), (-A, A), (-A, -A), (A, -A)], directions=("cw", "ccw", "cw", "up")),
     ["plant.rotor[3].direction", "'ccw'"]),
    (rotor_tables([(A, A), (-A, A), (-A, -A), (A, -A)], k_M=(11.0, 0.0, 11.0, 11.0)), ["plant.rotor[1].k_M"]),
    ({"plant": {**X_FRAME["plant"], "arm": 0.3}}, ["'plant.rotor'", "plant.arm", "both"]),
    ({"plant": {"true_inertia": [[10, 1, 0], [0, 10, 0], [0, 0, 15]]}}, ["plant.true_inertia", "symmetric"]),
    ({"plant": {"true_inertia": [11.0, 0.0, 0.0]}}, ["plant.true_inertia", "positive definite"]),
    ({"plant": {"true_inertia": [1.0, 2.0]}}, ["plant.true_inertia", "3 numbers"]),
])
def test_bad_vehicles_name_the_key(over, words):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=over)
    for w in words:
        assert w in str(err.value)


def test_rotor_tables_round_trip(tmp_path):
    """The effective config of a vehicle given by its rotors drops the shorthand and loads again."""
    c = load_config(overrides=ASYMMETRIC)
    assert "k_F" not in c.effective["plant"] and c.plant.k_F is None
    f = tmp_path / "shown.toml"
    f.write_text(dump_toml(c.effective))
    again = load_config(f)
    assert again.hash == c.hash and again.plant.rotors == c.plant.rotors
    with pytest.raises(ConfigError, match="'plant.k_F' is the plus-frame shorthand"):
        load_config(f, overrides={"plant": {"k_F": 20.0}})


def test_true_inertia_is_flown_and_the_design_keeps_its_own():
    products = [0.0, 1.5, -0.8]          # Ixy, Ixz, Iyz
    cfg = load_config(overrides={"plant": {"true_inertia": products}})
    J = body_inertia(cfg.plant)
    assert np.array_equal(J, [[10, 0, 1.5], [0, 10, -0.8], [1.5, -0.8, 15]])
    # a pure roll moment: the product of inertia also yaws the flown body
    u = merge(cfg.plant, {"x": 0.0, "y": 0.1, "z": 0.0, "yaw": 0.0})
    wdot = dynamics_numpy(cfg.plant, "rigid")(np.zeros(12), u)[0:3]
    M = (mixing_matrix(cfg.plant) @ u)[1:]
    np.testing.assert_allclose(wdot, np.linalg.solve(J, M), rtol=1e-14, atol=0)
    assert abs(wdot[2]) > 1e-3
    # the design never sees it: its numbers are the default's
    assert np.array_equal(design(cfg).axes["y"].K, design(load_config()).axes["y"].K)


def test_mujoco_agrees_with_the_rigid_body_on_an_x_frame_with_a_product_of_inertia():
    over = {"plant": {**X_FRAME["plant"], "true_inertia": [[10.0, 0.4, 1.2], [0.4, 9.0, -0.6], [1.2, -0.6, 15.0]]}}
    p = load_config(overrides=over).plant
    rng = np.random.default_rng(5)
    commands = hover_input(p) + rng.uniform(-0.045, 0.045, (25, 4))
    x0 = np.zeros(12)
    x0[IDX["yaw"]], x0[IDX["wz"]] = 2.0, 0.6
    mismatch = Mismatch(inertia=(1.1, 0.9, 1.05))
    flights = []
    for mm in (Mismatch(), mismatch):
        runs = []
        for model, cls in (("rigid", Plant), ("mujoco", MujocoPlant)):
            plant = cls(dataclasses.replace(p, model=model), TS, mismatch=mm)
            x, xs = plant.initial_state(x0), []
            for k, u in enumerate(commands):
                x = plant.step(x, u, k * TS)
                xs.append(x)
            runs.append(np.array(xs))
        ours, engine = runs
        assert np.abs(ours[:, 3:5]).max() > 0.03 and np.abs(ours[-1, 9:11]).max() > 0.3     # it flew
        assert np.abs(ours[:, 9:12] - engine[:, 9:12]).max() < 1e-8
        assert np.abs(ours[:, 3:6] - engine[:, 3:6]).max() < 1e-8
        flights.append(ours)
    assert np.abs(flights[0][:, 3:6] - flights[1][:, 3:6]).max() > 1e-4     # the mismatch scales the true body
    # and the check discriminates: the design's diagonal body flies elsewhere
    plain = Plant(dataclasses.replace(load_config(overrides=X_FRAME).plant, model="rigid"), TS, mismatch=mismatch)
    x = plain.initial_state(x0)
    for k, u in enumerate(commands):
        x = plain.step(x, u, k * TS)
    assert np.abs(x[3:6] - engine[-1, 3:6]).max() > 1e-3


def test_the_x_frame_config_is_the_x_frame_in_range():
    """configs/x_frame.toml: these rotors, and its LP box keeps every corner's rotors in range (the
    handout box would not: its x and y patterns move all four rotors)."""
    cfg = load_config("x_frame")
    assert cfg.plant.rotors == load_config(overrides=X_FRAME).plant.rotors
    d = design(cfg)
    assert cfg.plant.u_min - 1e-12 <= d.box.rotor_min and d.box.rotor_max <= cfg.plant.u_max + 1e-12
    assert design(load_config(overrides=X_FRAME)).box.rotor_max > 1.75
