"""generated/: deterministic, pinned by the committed manifest, atomic, self-contained, boring C."""
import hashlib
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import MANIFEST_DOUBLE, MANIFEST_FLOAT, committed
from quadmpc.codegen import emit_linear as emit
from quadmpc.codegen import status as st
from quadmpc.codegen.config import load_config
from quadmpc.codegen.design import design
from quadmpc.codegen.emit_linear import generate
from quadmpc.codegen.pin import mismatches, settings

ROOT = Path(__file__).resolve().parent.parent
STANDARD_HEADERS = {"stddef.h", "stdint.h", "math.h"}


def generate_in_subprocess(out: Path, real: str, seed: int, **env) -> dict:
    """`quadmpc generate` in a fresh interpreter with PYTHONHASHSEED=seed (and `env`): set or dict
    order that depended on string hashing would change the bytes between processes. Returns the
    manifest; what the command printed is left in out/../<out's name>.log."""
    env = dict(os.environ, PYTHONHASHSEED=str(seed), **env)
    run = subprocess.run([sys.executable, "-m", "quadmpc", "generate", "--out", str(out), "--real", real],
                         check=True, capture_output=True, text=True, env=env)
    out.with_suffix(".log").write_text(run.stdout)
    return json.loads((out / "manifest.json").read_text())


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    """The default config generated as `quadmpc generate` does (linear and NMPC), float and
    double: in this process, and in two other processes with other hash seeds; and the linear C
    with OSQP (configs/osqp.toml), float."""
    base = tmp_path_factory.mktemp("gen")
    cfg = load_config()
    return {"a": (base / "a", generate(cfg, base / "a", with_nmpc=True)),
            "osqp": (base / "o", generate(load_config("osqp"), base / "o")),
            "double": (base / "d", generate(cfg, base / "d", "double", with_nmpc=True)),
            "a-seed": (base / "as", generate_in_subprocess(base / "as", "float", 1)),
            "double-seed": (base / "ds", generate_in_subprocess(base / "ds", "double", 2))}


@pytest.mark.parametrize("real", ["a", "double"])
def test_generation_is_byte_identical_across_processes(trees, real):
    """Two generations, here and in a process with another hash seed: the same files, byte for byte."""
    (a, ma), (b, mb) = trees[real], trees[f"{real}-seed"]
    assert ma == mb
    files = sorted(p.relative_to(a).as_posix() for p in a.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(b).as_posix() for p in b.rglob("*") if p.is_file())
    for rel in files:
        assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


REGENERATE = ("regenerate and commit both pins: rm -r generated/* build/generated-double; "
              ".venv/bin/quadmpc generate && .venv/bin/quadmpc generate --real double --out build/generated-double "
              f"&& cp build/generated-double/manifest.json {MANIFEST_DOUBLE}")
PINS = [("float", MANIFEST_FLOAT), ("double", MANIFEST_DOUBLE)]


@pytest.mark.parametrize("real, pin", PINS)
def test_committed_manifest_pins_the_generation(trees, real, pin):
    """The generation of another process is pinned by the committed manifest (as git's HEAD has
    it): the same config, tools and sizes, every file's text the same and its numbers within the
    pin's tolerance (codegen.pin)."""
    pinned = json.loads(committed(pin))
    folder, manifest = trees["a-seed" if real == "float" else "double-seed"]
    assert pinned["config_hash"] == load_config().hash and pinned["real"] == real
    assert settings(manifest) == settings(pinned), f"{pin} (HEAD) is not what the generator makes: {REGENERATE}"
    assert mismatches(pinned["files"], folder) == [], f"{pin} (HEAD) does not pin the generation: {REGENERATE}"


# OpenBLAS kernels every x86-64 CPU of this project's machines runs (Haswell needs AVX2); on this
# machine's CPU they sum in different orders and move some design numbers in their 12th digit.
BLAS_KERNELS = ("Haswell", "Sandybridge", "Nehalem")


@pytest.fixture(scope="module")
def kernel_trees(tmp_path_factory):
    """`quadmpc generate` of both pinned real types under each BLAS kernel, each into a folder that
    holds only the committed manifest, as a fresh clone's generated/ does."""
    base = tmp_path_factory.mktemp("kernels")
    out = {}
    for real, pin in PINS:
        for kernel in BLAS_KERNELS:
            folder = base / f"{real}-{kernel}"
            folder.mkdir()
            (folder / "manifest.json").write_text(committed(pin))
            generate_in_subprocess(folder, real, 0, OPENBLAS_CORETYPE=kernel)
            out[real, kernel] = folder
    return out


@pytest.mark.parametrize("real, pin", PINS)
def test_the_pin_holds_under_other_blas_kernels(kernel_trees, real, pin):
    """Under every kernel the committed pin holds and generation leaves it byte for byte as it was
    (so `make generate` leaves git status clean), although the kernels do move numbers: the trees
    they make are not all byte-identical."""
    trees = [kernel_trees[real, k] for k in BLAS_KERNELS]
    pinned = json.loads(committed(pin))["files"]
    for folder in trees:
        assert (folder / "manifest.json").read_text() == committed(pin), folder.name
        assert mismatches(pinned, folder) == [], folder.name
        moved = hashlib.sha256((folder / "quad_mpc.c").read_bytes()).hexdigest() != pinned["quad_mpc.c"]["sha256"]
        assert ("quad_mpc.c" in folder.with_suffix(".log").read_text()) == moved, "the command names what moved"
    assert len({(folder / "quad_mpc.c").read_bytes() for folder in trees}) > 1


def test_no_paths_or_timestamps(trees):
    folder, manifest = trees["a"]
    for rel in manifest["files"]:
        text = (folder / rel).read_text()
        assert str(folder) not in text and "/work/" not in text, rel
        assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", text), rel


def test_manifest_contents(trees):
    _, m = trees["a"]
    assert m["real"] == "float" and set(m["tools"]) == set(emit.PINNED)
    folder, mo = trees["osqp"]
    for a, qp in mo["qp"].items():
        # nnz_A as OSQP stored it: the length of the axis workspace's constraint matrix values
        workspace = (folder / "osqp" / f"{a}_workspace.c").read_text()
        stored = int(re.search(rf"OSQPFloat {a}_data_A_csc_x\[(\d+)\]", workspace).group(1))
        assert qp["nnz_A"] == stored, a
    # x: 20 inputs + 19 pitch slacks; 20 input rows, 2 x 19 soft pitch rows, 19 slack rows, then Xf's
    qp = design(load_config()).axes["x"]
    assert m["qp"]["x"]["variables"] == 20 + 19 == qp.qp.nz
    assert m["qp"]["x"]["constraints"] == 20 + 2 * 19 + 19 + qp.Xf.Xf.H.shape[0] == qp.qp.nc
    assert all(f["bytes"] > 0 and len(f["sha256"]) == 64 for f in m["files"].values())


def test_header_names_are_unique_and_public_header_is_standard_only(trees):
    folder, _ = trees["a"]
    names = [p.name for p in folder.rglob("*.h")]
    assert len(names) == len(set(names))
    includes = re.findall(r'#include\s*[<"]([^>"]+)[>"]', (folder / "quad_mpc.h").read_text())
    assert set(includes) <= STANDARD_HEADERS
    text = (folder / "quad_mpc.h").read_text()
    assert "typedef float quad_real;" in text and "not reentrant" in text.replace("NOT", "not")
    assert "typedef double quad_real;" in (trees["double"][0] / "quad_mpc.h").read_text()
    for tree, cfg in ((trees["a"][0], load_config()), (trees["osqp"][0], load_config("osqp"))):
        text = (tree / "quad_mpc.h").read_text()
        for a in ("x", "y", "z", "yaw"):      # the caps the header states are the solver's, from the config
            cap = cfg.axes[a].max_iter if cfg.qp_solver == "osqp" else cfg.active_set.max_iter[a]
            assert re.search(rf"#define QUAD_MPC_ITER_CAP_{a.upper()} {cap}\n", text), a


@pytest.mark.parametrize("which", ["a", "double"])
def test_glue_compiles_clean(trees, which, tmp_path):
    folder, _ = trees[which]
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wdouble-promotion" if which == "a" else "-Wshadow",
                    "-pedantic", "-O2", f"-I{folder}", f"-I{folder}/osqp", f"-I{folder}/osqp/inc/public", "-c",
                    str(folder / "quad_mpc.c"), "-o", str(tmp_path / "q.o")], check=True)


def test_makefile_builds_a_copy_with_gcc_alone(trees, tmp_path):
    """The folder copied elsewhere builds libquad_mpc.a with make + gcc; a user program links with -lm
    only, steps once from hover, and gets hover back (every axis solved)."""
    folder, _ = trees["a"]
    copy = tmp_path / "drop_in"
    shutil.copytree(folder, copy)
    subprocess.run(["make", "-s", "-C", str(copy), "CFLAGS=-O2"], check=True, capture_output=True)
    lib = copy / "build" / "libquad_mpc.a"
    assert lib.exists()
    main = tmp_path / "main.c"
    main.write_text(
        '#include "quad_mpc.h"\n'
        "int main(void) {\n"
        "  quad_real x[12] = {0}, ref[4] = {0}, u[4];\n"
        "  quad_mpc_info info;\n"
        "  quad_mpc_init();\n"
        "  int r = quad_mpc_step(x, ref, u, &info);\n"
        "  for (int i = 0; i < 4; i++) if (!(u[i] > 0.70f && u[i] < 0.701f)) return 10 + i;\n"
        "  return r;\n"
        "}\n")
    exe = tmp_path / "main"
    subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", f"-I{copy}", str(main), str(lib), "-lm",
                    "-o", str(exe)], check=True)
    assert subprocess.run([str(exe)]).returncode == 0


def test_no_heap_no_stdio(trees, tmp_path):
    """The library references no allocator and no stdio: nothing but libm and memset/memcpy."""
    folder, _ = trees["a"]
    build = tmp_path / "b"
    subprocess.run(["make", "-s", "-C", str(folder), f"BUILD={build}"], check=True, capture_output=True)
    # one relocatable object of the whole library: what it still needs from outside
    subprocess.run(["ld", "-r", "--whole-archive", str(build / "libquad_mpc.a"), "-o", str(build / "all.o")],
                   check=True)
    undefined = subprocess.run(["nm", "-u", str(build / "all.o")], check=True, capture_output=True,
                               text=True).stdout
    symbols = {line.split()[-1] for line in undefined.splitlines() if line.strip()}
    forbidden = {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "puts", "putchar", "sprintf"}
    assert not symbols & forbidden
    assert symbols <= {"memset", "memcpy", "fmodf", "fmod", "fabsf", "fabs", "sqrtf", "sqrt"}, symbols


def test_failed_generation_leaves_previous_output(tmp_path, monkeypatch):
    out = tmp_path / "gen"
    cfg = load_config()
    generate(cfg, out)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}

    def broken(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(emit, "render_context", broken)
    with pytest.raises(RuntimeError, match="disk full"):
        generate(load_config(overrides={"axes": {"x": {"N": 10}}}), out)
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert [p.name for p in tmp_path.iterdir()] == ["gen"]     # no temporary folder left behind


def test_bad_real_type(tmp_path):
    with pytest.raises(ValueError, match="float' or 'double"):
        generate(load_config(), tmp_path / "g", "half")


def test_generate_warns_when_the_tools_differ_from_the_pins(tmp_path, monkeypatch):
    """The venv runs exactly the pinned tools (make setup installs codegen/constraints.txt), so there
    is nothing to warn about; a pin that differs from what runs is named, with both versions."""
    assert emit.tool_mismatches() == []
    pins = emit.CONSTRAINTS.read_text().replace("osqp==", "osqp==0.0.1+")
    (tmp_path / "constraints.txt").write_text(pins)
    monkeypatch.setattr(emit, "CONSTRAINTS", tmp_path / "constraints.txt")
    (warning,) = emit.tool_mismatches()
    assert warning.startswith("osqp 1.1.1 is installed, 0.0.1+1.1.1 is pinned")


def test_only_solved_is_applied(trees):
    """The status map, Python's and the generated C's alike: OSQP's SOLVED alone maps to ours
    (0, the first input applied); solved-inaccurate (reported at the cap) and every infeasible
    status fall back, and any status OSQP may add maps to a solver error in C."""
    import osqp
    from quadmpc.codegen.osqp_setup import OSQP_STATUS
    assert [s for s, code in OSQP_STATUS.items() if code == st.SOLVED] == [osqp.SolverStatus.OSQP_SOLVED]
    assert OSQP_STATUS[osqp.SolverStatus.OSQP_SOLVED_INACCURATE] == st.MAX_ITER
    text = (trees["osqp"][0] / "quad_mpc.c").read_text()
    cases = dict(re.findall(r"case (OSQP_\w+): return (\d+);", text))
    assert cases == {s.name: str(code) for s, code in OSQP_STATUS.items()}
    assert re.search(r"default: return QUAD_MPC_SOLVER_ERROR;", text)
