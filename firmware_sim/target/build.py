"""Firmware images for the emulated target: a generated controller (the linear MPC, or the rti
NMPC, told apart by the generated tree's manifest) cross-compiled with its own Makefile and linked
with the PIL firmware (firmware/: startup.s, stm32f405.ld, firmware.c); and the QEMU plugin that
counts instructions (firmware/insn_count.c). Both are cached in the build cache by content."""
from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from quadmpc.codegen.output import tree_digest
from quadmpc.codegen.pin import mismatches
from quadmpc.firmware_sim.paths import FIRMWARE, cache_dir
from quadmpc.firmware_sim.target.toolchain import (
    AR,
    ARCH_FLAGS,
    CC,
    CFLAGS,
    LDFLAGS,
    NM,
    NMPC_OPT,
    OPT,
    OWN_CFLAGS,
    ensure_toolchain,
)


@dataclass(frozen=True)
class Kind:
    """What differs between the controllers firmware.c can wrap."""
    name: str                       # "linear", "nmpc" or "flight"
    library: str                    # the archive the generated Makefile builds
    defines: tuple                  # for firmware.c
    make_goal: tuple = ()           # the generated Makefile's goal (default: its first)
    headers: tuple = (".",)         # folders of the tree the firmware includes from
    opt: str = OPT                  # optimization level (toolchain.py says why)


# by the "generator" entry of the generated tree's manifest.json
KINDS = {"quadmpc": Kind("linear", "libquad_mpc.a", ()),
         "quadmpc nmpc": Kind("nmpc", "libquad_nmpc.a", ("-DPIL_NMPC",), opt=NMPC_OPT)}
# a whole tree (linear, nmpc/ and quad_flight.c): the NMPC handing over to the linear MPCs
FLIGHT = Kind("flight", "libquad_flight.a", ("-DPIL_FLIGHT",), ("flight",), (".", "nmpc"))


class LinkOverflow(RuntimeError):
    """The image does not fit the memory map; overflow: {region: bytes} as the linker says."""

    def __init__(self, message: str, overflow: dict):
        super().__init__(message)
        self.overflow = overflow


def _key(*parts) -> str:
    """12 hex digits of SHA-256 over bytes, file contents (Paths) and strings."""
    h = hashlib.sha256()
    for p in parts:
        h.update(p.read_bytes() if isinstance(p, Path) else str(p).encode())
    return h.hexdigest()[:12]


@dataclass(frozen=True)
class Firmware:
    """A linked PIL image and what it was built from."""
    elf: Path
    map_file: Path
    controller: str                 # Kind.name: "linear" or "nmpc"
    library: Path                   # libquad_mpc.a / libquad_nmpc.a (the controller's objects)
    gen_dir: Path                   # the copy of the generated tree it was built from
    cflags: tuple                   # flags of the controller's objects
    profiling: bool                 # linear, built with -DQUAD_MPC_PROFILING (markers around every axis)
    mark: int                       # address of pil_mark's first instruction
    warnings: str                   # compiler diagnostics of the whole build (empty when clean)


def _snapshot(gen_dir: Path, dest: Path, tries: int = 5) -> None:
    """Copy the generated tree into dest, the copy checked against the pin of its manifest:
    another process may regenerate (swap out) gen_dir while this one builds from it."""
    for _ in range(tries):
        try:
            manifest = (gen_dir / "manifest.json").read_bytes()
            files = json.loads(manifest)["files"]
            for rel in files:
                (dest / rel).parent.mkdir(parents=True, exist_ok=True)
                (dest / rel).write_bytes((gen_dir / rel).read_bytes())
            (dest / "manifest.json").write_bytes(manifest)
            if mismatches(files, dest):
                raise ValueError(f"{gen_dir} does not match its manifest")
            return
        except (OSError, ValueError):
            shutil.rmtree(dest, ignore_errors=True)
            time.sleep(0.5)
    raise RuntimeError(f"{gen_dir} kept changing while it was copied")


def _build(out: Path, cflags: tuple, kind: Kind) -> None:
    """Cross-compile out/src (a generated tree) with its Makefile into out/lib, compile the
    firmware and link out/firmware.elf; every compiler diagnostic goes to out/build.log. A link
    that overflows a memory region raises LinkOverflow."""
    src, lib = out / "src", out / "lib"
    steps = [
        ["make", "-s", "-C", str(src), *kind.make_goal, f"BUILD={lib}", f"CC={CC}", f"AR={AR}",
         f"CFLAGS={' '.join(cflags)}"],
        [CC, *cflags, *OWN_CFLAGS, *kind.defines, *(f"-I{src / h}" for h in kind.headers), "-c",
         str(FIRMWARE / "firmware.c"),
         "-o", str(out / "firmware.o")],
        [CC, *ARCH_FLAGS, "-c", str(FIRMWARE / "startup.s"), "-o", str(out / "startup.o")],
        [CC, *ARCH_FLAGS, *LDFLAGS, "-T", str(FIRMWARE / "stm32f405.ld"), f"-Wl,-Map={out / 'firmware.map'}",
         str(out / "startup.o"), str(out / "firmware.o"), str(lib / kind.library), "-lm",
         "-o", str(out / "firmware.elf")],
    ]
    diagnostics = []
    for cmd in steps:
        r = subprocess.run(cmd, capture_output=True, text=True)
        diagnostics.append(r.stderr)
        if r.returncode != 0:
            message = f"target build failed: {' '.join(cmd)}\n{r.stdout}{r.stderr}"
            overflow = re.findall(r"region `(\w+)' overflowed by (\d+) bytes", r.stderr)
            if overflow:
                raise LinkOverflow(message, {region: int(n) for region, n in overflow})
            raise RuntimeError(message)
    (out / "build.log").write_text("".join(diagnostics))


def build_firmware(gen_dir: Path, opt: str | None = None, profiling: bool = False, flight: bool = False) -> Firmware:
    """Cross-compile the controller generated in gen_dir (float build; the linear MPC or the
    NMPC, as its manifest says; with `flight`, the flight controller of a whole tree) with its own
    Makefile and link it with the firmware. Built from a
    checked copy of gen_dir in a temporary folder, then moved to target/<key> (key:
    manifest, firmware sources, flags) in the build cache, where later calls find it. The NMPC's Makefile adds its
    real_cflags itself; in a float build they are already among CFLAGS. opt: the optimization
    level, None for the controller's own (Kind.opt)."""
    ensure_toolchain()
    own = [FIRMWARE / name for name in ("firmware.c", "startup.s", "stm32f405.ld")]
    root = cache_dir("target")
    tmp = Path(tempfile.mkdtemp(prefix=".build.", dir=root))
    try:
        _snapshot(Path(gen_dir).resolve(), tmp / "src")
        manifest = json.loads((tmp / "src" / "manifest.json").read_text())
        kind = FLIGHT if flight else KINDS[manifest["generator"]]
        if flight and "quad_flight.c" not in manifest["files"]:
            raise ValueError(f"{gen_dir} holds no flight controller (generate it with the NMPC)")
        if kind.name != "linear" and (profiling or manifest["real"] != "float"):
            raise ValueError("the NMPC and flight firmware are float builds without profiling")
        cflags = (opt or kind.opt,) + CFLAGS + (("-DQUAD_MPC_PROFILING",) if profiling else ())
        out = root / _key(tree_digest(tmp / "src"), *own, " ".join(cflags), kind.name)
        if not (out / "firmware.elf").exists():
            _build(tmp, cflags, kind)
            try:
                os.replace(tmp, out)
            except OSError:
                pass                # another process finished the same build first
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    elf = out / "firmware.elf"
    return Firmware(elf, out / "firmware.map", kind.name, out / "lib" / kind.library, out / "src", cflags,
                    profiling, symbol_address(elf, "pil_mark"), (out / "build.log").read_text())


def symbol_address(elf: Path, name: str) -> int:
    """Address of a function's first instruction (the Thumb bit cleared)."""
    out = subprocess.run([NM, str(elf)], capture_output=True, text=True, check=True).stdout
    m = re.search(rf"^([0-9a-f]+) [Tt] {re.escape(name)}$", out, re.M)
    if m is None:
        raise ValueError(f"{elf} has no function {name}")
    return int(m.group(1), 16) & ~1


def build_plugin() -> Path:
    """The instruction-counting QEMU plugin, built with the host gcc (cached by source)."""
    src = FIRMWARE / "insn_count.c"
    so = cache_dir("target") / f"insn_count-{_key(src)}.so"
    if not so.exists():
        tmp = so.with_name(f".{so.name}.{os.getpid()}")       # then renamed: never seen half-written
        subprocess.run(["gcc", "-O2", "-std=gnu11", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
                        "-fvisibility=hidden", str(src), "-o", str(tmp)], check=True)
        os.replace(tmp, so)
    return so
