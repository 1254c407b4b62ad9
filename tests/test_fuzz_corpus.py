"""The committed fuzz corpus (tests/fuzz_corpus/<target>/: inputs `make fuzz` found interesting,
and every finding's input) replayed through the fuzz harness with gcc, AddressSanitizer and UBSan,
without libFuzzer: every call's output passes the harness' checks (firmware_sim/fuzz/fuzz_*.c).
And the harness bites: a controller that lets a NaN reference through fails the replay."""
import shutil
from pathlib import Path

import pytest
from quadmpc.firmware_sim.fuzz.run import replay
from quadmpc.firmware_sim.fuzz.targets import LINEAR_BACKENDS, TARGETS, by_name, generated_tree

CORPUS = Path(__file__).resolve().parent / "fuzz_corpus"
pytestmark = pytest.mark.slow


def inputs(target):
    return sorted((CORPUS / target.name).iterdir())


@pytest.mark.parametrize("target", TARGETS, ids=lambda t: t.name)
def test_corpus_replays_clean(target):
    files = inputs(target)
    assert len(files) >= 10, f"{target.name}: a corpus of {len(files)} inputs"
    proc = replay(target, files)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert f"replayed {len(files)} inputs" in proc.stdout


def test_every_linear_backend_is_fuzzed_under_its_own_name():
    """Each linear target's config selects the QP backend its name says (a flight profile brings
    its own: flight.toml flies the active set, flight_osqp.toml OSQP), and every backend has one."""
    fuzzed = set()
    for target in TARGETS:
        if target.api == "linear":
            backend = next(b for b in LINEAR_BACKENDS if target.name.startswith(f"linear_{b}_"))
            assert target.config().qp_solver == backend, target.name
            fuzzed.add(backend)
    assert fuzzed == set(LINEAR_BACKENDS)


@pytest.mark.parametrize("backend", LINEAR_BACKENDS)
def test_the_harness_catches_a_controller_that_lets_nan_through(backend, tmp_path):
    """The linear C with the finite check of its reference removed (a NaN compares false against
    the plausibility bound, so it passes): one step at hover whose x reference is NaN
    (fuzz_decode.h: a step, mode 0x80 "one special", 32 zero bytes of hover, then entry 12, the
    reference's px, set to special 0, NaN) replays clean on the generated C and aborts on the
    BAD_INPUT check of the copy."""
    target = by_name([f"linear_{backend}_float"])[0]
    nan_reference = tmp_path / "nan-reference"
    nan_reference.write_bytes(bytes([0x20, 0x80]) + bytes(32) + bytes([12, 0]))
    proc = replay(target, [nan_reference])
    assert proc.returncode == 0, proc.stderr[-4000:]
    broken = tmp_path / "broken"
    shutil.copytree(generated_tree(target), broken)
    source = broken / "quad_mpc.c"
    check = "if (!isfinite(ref) || QUAD_FABS(ref) > ax->ref_bound) {"
    text = source.read_text()
    assert check in text
    source.write_text(text.replace(check, "if (QUAD_FABS(ref) > ax->ref_bound) {"))
    proc = replay(target, [nan_reference], gen=broken)
    assert proc.returncode != 0
    assert "fuzz check failed: BAD_INPUT exactly when the axis' state or reference is non-finite" in proc.stderr
