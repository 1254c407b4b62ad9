"""Config: SPEC defaults load; every bad value is refused with the key named and the range given."""
import pytest
from quadmpc.codegen.config import ConfigError, dump_toml, load_config


def test_defaults_are_the_spec_numbers():
    c = load_config()
    assert c.plant.mass == 8.0 and c.plant.gravity == 9.81 and c.plant.inertia == (10.0, 10.0, 15.0)
    assert c.Ts == 0.2 and c.input_box == "handout"
    for a in ("x", "y", "z", "yaw"):
        assert c.axes[a].N == 20 and c.axes[a].R == 5.0
    assert (c.axes["x"].input_lo, c.axes["x"].input_hi) == (-0.3, 0.3)
    assert (c.axes["z"].input_lo, c.axes["z"].input_hi) == (-0.2, 0.3)
    assert c.axes["x"].state_max[1] == 0.035
    assert c.observer.poles == (0.4, 0.5, 0.6)
    # the flown plant: the seed model for now (issue 25), no lag, no drag, the generated MJCF
    assert (c.plant.model, c.plant.motor_time_constant_s, c.plant.mjcf) == ("rigid", 0.0, "")
    assert c.plant.drag_linear == c.plant.drag_quadratic == (0.0, 0.0, 0.0)
    assert c.plant.mjcf_actuators == ("rotor1", "rotor2", "rotor3", "rotor4")


def test_override_file(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("[design]\nTs = 0.02\n[axes.x]\nN = 30\n")
    c = load_config(f)
    assert c.Ts == 0.02 and c.axes["x"].N == 30 and c.axes["y"].N == 20
    assert c.hash != load_config().hash


@pytest.mark.parametrize("over, words", [
    ({"plant": {"masss": 1.0}}, ["plant.masss", "allowed", "mass"]),
    ({"axes": {"x": {"N": 0}}}, ["axes.x.N", "[1, 500]"]),
    ({"axes": {"x": {"Q": [1.0, 1.0]}}}, ["axes.x.Q", "4"]),
    ({"axes": {"z": {"Q": [[1.0, 2.0], [2.0, 1.0]]}}}, ["axes.z.Q", "positive semidefinite"]),
    ({"axes": {"yaw": {"R": 0.0}}}, ["axes.yaw.R", "(0.0"]),
    ({"axes": {"z": {"input_lo": 0.1}}}, ["axes.z.input_lo", "hover"]),
    ({"axes": {"x": {"state_max": [1.0, -0.01, 1.0, 1.0]}}}, ["axes.x.state_min/state_max", "hover"]),
    ({"plant": {"u_max": 0.5}}, ["plant.u_min/u_max", "hover"]),
    ({"design": {"input_box": "big"}}, ["design.input_box", "'lp'"]),
    ({"design": {"Ts": -1.0}}, ["design.Ts"]),
    ({"observer": {"poles": [0.4, 0.5, 1.2]}}, ["observer.poles", "unit circle"]),
    ({"axes": {"x": {"max_iter": 2.5}}}, ["axes.x.max_iter", "integer"]),
    ({"axes": {"w": {}}}, ["axes.w", "allowed"]),
    ({"plant": {"model": "mujuco"}}, ["plant.model", "'seed', 'rigid', 'mujoco'"]),
    ({"plant": {"motor_time_constant_s": -0.01}}, ["plant.motor_time_constant_s", "[0.0, 1.0]"]),
    ({"plant": {"drag_linear": [0.1, -0.1, 0.0]}}, ["plant.drag_linear", ">= 0"]),
    ({"plant": {"drag_quadratic": [0.1, 0.0]}}, ["plant.drag_quadratic", "3 numbers"]),
    ({"plant": {"mjcf": "no_such_quad.xml"}}, ["plant.mjcf", "MJCF file"]),
    ({"plant": {"mjcf_actuators": ["a", "b", "a", "c"]}}, ["plant.mjcf_actuators", "4 distinct"]),
    ({"nmpc": {"model": "quaternion"}}, ["nmpc.model", "'seed', 'rigid'"]),
    ({"axes": {"x": {"d_share": 1.0}}}, ["axes.x.d_share", "no input to steer with", "[0, 1)"]),
    ({"axes": {"x": {"d_share": -0.1}}}, ["axes.x.d_share", "[0.0, 1.0]"]),
    ({"axes": {"z": {"d_max": -0.1}}}, ["axes.z.d_max", "[0.0, inf]"]),
])
def test_bad_values_name_the_key(over, words):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=over)
    for w in words:
        assert w in str(err.value)


def test_bad_toml_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[design\nTs = 1")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(f)


@pytest.mark.parametrize("over", [{"axes": {"z": {"N": 12}}}, {"axes": {"x": {"d_max": 0.05}}}])
def test_show_round_trips(tmp_path, over):
    """The printed effective config is itself a valid config giving the same hash (a room given as
    d_max stays d_max, the other axes keep their d_share)."""
    c = load_config(overrides=over)
    f = tmp_path / "shown.toml"
    f.write_text(dump_toml(c.effective))
    again = load_config(f)
    assert again.hash == c.hash
    assert [again.axes[a].d_max for a in ("x", "y")] == [c.axes["x"].d_max, None]
