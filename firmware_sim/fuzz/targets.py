"""The fuzz targets: each generated controller the fuzzer drives, and how it is built.

A target is one controller API (linear: quad_mpc.h, per QP backend; nmpc: quad_nmpc.h, rti) in one
real type, generated from the default config or the backend's flight profile, with the backend's
overrides and the fuzz caps (CAPS) on top. It is built two ways from the same harness
(fuzz_linear.c or fuzz_nmpc.c, with fuzz_decode.h) and the library the generated Makefile builds:
    fuzzer   clang -fsanitize=fuzzer,address,undefined: libFuzzer's coverage-guided main
    replay   gcc (or clang) -fsanitize=address,undefined with corpus_main.c: runs saved inputs
Each build also gets fuzz_limits.h, written from the design: the plausibility bounds of config
[limits] (and, linear, which axis each state and reference entry belongs to) and the number of
status codes, so the harness checks against the numbers the C was generated from.
"""
from __future__ import annotations

import hashlib
import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

from quadmpc.codegen import status as st
from quadmpc.codegen.config import AXES, Config, load_config, override
from quadmpc.codegen.design import design
from quadmpc.codegen.nmpc_problem import reference_bounds, state_bounds
from quadmpc.codegen.output import c_number, file_hashes
from quadmpc.firmware_sim.host import linear, nmpc
from quadmpc.firmware_sim.paths import cache_dir

HERE = Path(__file__).resolve().parent
REALS = ("float", "double")
# The controllers' solvers: name -> (the built-in config that flies it, None: the default; its flight
# profile or None). Fuzzing another linear QP backend is one more entry here. The NMPC has no flight
# target: flight.toml's [nmpc] sets only what CAPS set.
LINEAR_BACKENDS = {"osqp": ("osqp", "flight_osqp"), "active_set": (None, "flight")}
NMPC_SOLVERS = {"rti": (None, None)}
# What every target is built with, on top of its profile: caps under which a sanitized step takes
# well under a millisecond and each of its outcomes is still reached, sooner instead of slowly.
#   N = 4 (linear and NMPC): a QP's work grows with the horizon, its code paths do not; and from
#     many states the terminal set is out of reach in four steps, so infeasible QPs are common
#     (the active set proves it within its cap; OSQP's detection needs many more iterations than
#     its cap, and takes the same fallback as MAX_ITER);
#   OSQP 2 ADMM iterations: a warm start near its plan solves in one, anything else hits the cap;
#   active set 4: warm starts and small working-set changes solve, the rest hits the cap and goes
#     on from its working set the next step;
#   NMPC 12 ADMM iterations, rho updated once after 4: steps near the last plan solve, the others
#     fall back to the plan, then (N steps on) to hover;
#   reinit_after 1: an estimator restarts on the second glitch in a row, within fuzz_linear.c's
#     budget of solves.
CAPS = {"axes": {a: {"N": 4, "max_iter": 2} for a in AXES},
        "active_set": {"max_iter": {a: 4 for a in AXES}},
        "nmpc": {"N": 4, "qp_max_iter": 12, "qp_rho_check": 4, "qp_rho_updates": 1},
        "estimator": {"reinit_after": 1}}
HARNESS = {"linear": "fuzz_linear.c", "nmpc": "fuzz_nmpc.c"}
LIBRARY = {"linear": "libquad_mpc.a", "nmpc": "libquad_nmpc.a"}
SANITIZERS = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer")
CFLAGS = ("-O2", "-g") + SANITIZERS
# The controller library gets edge coverage but no comparison tracing: its comparisons are loop
# bounds and tests of computed reals, which guide no mutation of the input's bytes, and their hooks
# made a step several times slower (most of a solve's time in `perf record`). The harness, whose
# comparisons decode the bytes, keeps them.
LIB_COVERAGE = ("-fsanitize=fuzzer-no-link", "-fno-sanitize-coverage=trace-cmp")


@dataclass(frozen=True)
class Target:
    name: str
    api: str                                        # "linear" or "nmpc"
    real: str                                       # "float" or "double"
    profile: str | None = None                      # a built-in config (None: the default), under CAPS

    def config(self) -> Config:
        return override(load_config(self.profile), CAPS)


def _targets() -> tuple:
    """Every solver in both real types on the default config, and on its flight profile (reference
    governor, and for the active set degraded sensing) in float, the type it flies in."""
    targets = []
    for api, solvers in (("linear", LINEAR_BACKENDS), ("nmpc", NMPC_SOLVERS)):
        for solver, (profile, flight) in solvers.items():
            targets += [Target(f"{api}_{solver}_{real}", api, real, profile) for real in REALS]
            if flight:
                targets.append(Target(f"{api}_{solver}_flight_float", api, "float", flight))
    return tuple(targets)


TARGETS = _targets()


def by_name(names) -> tuple:
    """The targets named (all when names is empty); an unknown name raises ValueError."""
    known = {t.name: t for t in TARGETS}
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown fuzz target(s) {unknown}; known: {', '.join(known)}")
    return tuple(known[n] for n in names) if names else TARGETS


def generated_tree(target: Target) -> Path:
    """The generated C of the target (build cache), the folder its Makefile is in."""
    if target.api == "linear":
        return linear.generated_dir(target.config(), target.real)
    return nmpc.generated_dir(target.config(), "rti", target.real)


def limits_header(target: Target) -> str:
    """fuzz_limits.h of the target: FUZZ_BOUND[16] (x then ref), FUZZ_STATUS_COUNT, and for the
    linear API FUZZ_STATE_AXIS[12], FUZZ_REF_AXIS[4] and FUZZ_XY_TOGETHER (1 in the heading frame,
    where bad input of x or y makes both bad: each mixes both)."""
    cfg = target.config()
    num = lambda v: c_number(v, target.real)        # noqa: E731
    lines = ["/* fuzz_limits.h - written by quadmpc.firmware_sim.fuzz.targets from the design */",
             f"#define FUZZ_STATUS_COUNT {len(st.NAMES)}"]
    if target.api == "linear":
        d = design(cfg)
        bound, state_axis, ref_axis = [0.0] * 12, [0] * 12, [0] * 4
        ref_bound = [0.0] * 4
        for a, name in enumerate(AXES):
            ax = d.axes[name]
            for i, b in zip(ax.sub.index, ax.bounds):
                bound[i], state_axis[i] = b, a
            ref_bound[ax.ref_index], ref_axis[ax.ref_index] = ax.ref_bound, a
        bound += ref_bound
        lines += [f"static const int FUZZ_STATE_AXIS[12] = {{ {', '.join(map(str, state_axis))} }};",
                  f"static const int FUZZ_REF_AXIS[4] = {{ {', '.join(map(str, ref_axis))} }};",
                  f"#define FUZZ_XY_TOGETHER {int(cfg.xy_frame == 'heading')}"]
    else:
        bound = list(state_bounds(cfg.limits)) + list(reference_bounds(cfg.limits))
    lines.append(f"static const quad_real FUZZ_BOUND[16] = {{ {', '.join(num(b) for b in bound)} }};")
    return "\n".join(lines) + "\n"


def build(target: Target, kind: str, cc: str = "gcc", gen: Path | None = None) -> Path:
    """The executable of `target`: kind 'fuzzer' (clang, libFuzzer) or 'replay' (cc; gcc by
    default); gen: the generated C to build (default: the target's, generated_tree). Cached by
    the generated sources, the harness and the flags."""
    if kind not in ("fuzzer", "replay"):
        raise ValueError(f"kind must be 'fuzzer' or 'replay', got {kind!r}")
    cc = "clang" if kind == "fuzzer" else cc
    gen = generated_tree(target) if gen is None else Path(gen)
    lib_flags = CFLAGS + (LIB_COVERAGE if kind == "fuzzer" else ())
    link_flags = CFLAGS + (("-fsanitize=fuzzer",) if kind == "fuzzer" else ())
    harness = [HERE / HARNESS[target.api]] + ([] if kind == "fuzzer" else [HERE / "corpus_main.c"])
    header = limits_header(target)
    h = hashlib.sha256(json.dumps(file_hashes(gen), sort_keys=True).encode() + header.encode()
                       + " ".join((cc,) + lib_flags + link_flags).encode())
    for source in harness + [HERE / "fuzz_decode.h"]:
        h.update(source.read_bytes())
    out = cache_dir("fuzz", kind, f"{target.name}-{h.hexdigest()[:12]}")
    exe = out / target.name
    if exe.exists():
        return exe
    _run(["make", "-s", "-C", str(gen), f"BUILD={out / 'lib'}", f"CC={cc}", f"CFLAGS={' '.join(lib_flags)}"])
    (out / "fuzz_limits.h").write_text(header)
    _run([cc, "-std=c99", *link_flags, f"-I{gen}", f"-I{out}", f"-I{HERE}", *map(str, harness),
          str(out / "lib" / LIBRARY[target.api]), "-lm", "-o", str(exe)])
    return exe


def _run(cmd) -> None:
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout}{proc.stderr}")
