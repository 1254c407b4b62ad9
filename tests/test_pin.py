"""codegen.pin: a generated file is pinned by its text and by its numbers to a tolerance, so the
same generation on another BLAS kernel matches its pin and a real change does not."""
import json

import pytest
from quadmpc.codegen import pin
from quadmpc.codegen.config import load_config
from quadmpc.codegen.emit_linear import generate

# Lines as the generated C has them: names, integers, float literals, a rounding residue near zero.
TEXT = ("static const quad_real x_L[4] = { 0.195661619607f, -0.00375538100278f, 1e+30f, 120.5f };\n"
        "static const quad_real yaw_Md[3] = { 3.469446951953614e-17f, 0.0f, -0.9999999999999999f };\n"
        "#define QUAD_MPC_ITER_CAP_X 25\n")


def check(tmp_path, text: str, pinned: str = TEXT) -> list:
    """mismatches() of a tree of one file holding `text`, against the pin of `pinned`."""
    (tmp_path / "quad_mpc.c").write_text(text)
    return pin.mismatches({"quad_mpc.c": pin.pin_text(pinned)}, tmp_path)


@pytest.mark.parametrize("old, new", [
    ("0.195661619607f", "0.195661619608f"),                  # the 12th digit, as another kernel moves it
    ("-0.00375538100278f", "-0.00375538100279f"),
    ("120.5f", f"{120.5 * (1 + 0.2 * pin.RTOL)!r}f"),       # a fifth of the tolerance, relative
    ("3.469446951953614e-17f", "-2e-17f"),                   # a residue near zero, within ATOL
    ("-0.9999999999999999f", "-1.0f"),
])
def test_a_move_within_a_quarter_of_the_tolerance_matches(tmp_path, old, new):
    assert check(tmp_path, TEXT.replace(old, new)) == []


@pytest.mark.parametrize("old, new", [
    ("120.5f", f"{120.5 * (1 + pin.RTOL)!r}f"),              # one whole tolerance
    ("0.195661619607f", "0.19566162f"),                      # rounded to float's 8 digits: far beyond it
    ("3.469446951953614e-17f", "2e-12f"),                    # twice ATOL
    ("= { 0.195661619607f, -", "= { -0.195661619607f, -"),   # a sign
    ("CAP_X 25", "CAP_X 26"),                                # an integer is a number too
])
def test_a_move_of_the_tolerance_or_more_does_not(tmp_path, old, new):
    (problem,) = check(tmp_path, TEXT.replace(old, new))
    assert "off its pinned value" in problem


@pytest.mark.parametrize("old, new", [
    ("x_L[4]", "x_K[4]"),                      # a name
    ("0.0f, ", ""),                            # a number fewer
    ("120.5f", "120.5"),                       # the float suffix is text
    ("#define", "#undef"),
])
def test_any_other_change_does_not(tmp_path, old, new):
    (problem,) = check(tmp_path, TEXT.replace(old, new))
    assert "text" in problem


def test_numbers_beyond_the_double_range_are_pinned_too(tmp_path):
    """A config hash such as 001e074278401817 reads as a number beyond the double range: it is
    text, pinned exactly; the largest doubles overflow the grid's scaling and are numbers still."""
    text = 'hash "001e074278401817", max 1.7976931348623157e+308'
    assert check(tmp_path, text, pinned=text) == []
    (problem,) = check(tmp_path, text.replace("001e074278401817", "001e074278401818"), pinned=text)
    assert "text" in problem
    (problem,) = check(tmp_path, text.replace("e+308", "e+307"), pinned=text)
    assert "off its pinned value" in problem


@pytest.mark.parametrize("k", range(8))
def test_the_chosen_grid_keeps_every_value_a_quarter_cell_from_an_edge(tmp_path, k):
    """Wherever a value lies in its cell (eighths of a cell apart here), moves of just under a
    quarter of the tolerance either way keep it in its cell on the grid the pin chose for it."""
    v = 1.0 + k * pin.RTOL / 8
    for step in (-0.24, 0.24):
        assert check(tmp_path, repr(v * (1 + step * pin.RTOL)), pinned=repr(v)) == [], step


def test_files_are_named_when_added_or_missing(tmp_path):
    (tmp_path / "a.c").write_text("1.5")
    (tmp_path / "manifest.json").write_text("{}")           # derived: not pinned itself
    assert pin.mismatches({"b.c": pin.pin_text("1.5")}, tmp_path) == ["a.c: not in the pin", "b.c: missing"]


def test_generation_keeps_a_previous_manifest_only_while_it_pins(tmp_path):
    """A manifest that pins the new tree is left byte for byte (written with other whitespace here,
    so that keeping it shows); one that does not (a number of its pin moved) is replaced."""
    out = tmp_path / "gen"
    cfg = load_config(overrides={"axes": {a: {"N": 8} for a in ("x", "y", "z", "yaw")}})
    manifest = generate(cfg, out)
    kept = json.dumps(manifest, indent=3)
    (out / "manifest.json").write_text(kept)
    generate(cfg, out)
    assert (out / "manifest.json").read_text() == kept
    entry = manifest["files"]["quad_mpc.c"]
    entry["cells"] = "0" * 64
    (out / "manifest.json").write_text(json.dumps(manifest, indent=3))
    assert generate(cfg, out)["files"]["quad_mpc.c"]["cells"] != "0" * 64
    assert pin.mismatches(json.loads((out / "manifest.json").read_text())["files"], out) == []
