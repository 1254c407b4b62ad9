"""Processor-in-the-loop: a generated controller (the linear MPC, or the rti NMPC) cross-compiled
for a Cortex-M4F (STM32F405 memory map) and run on qemu-system-arm, stepped from Python like any
other controller.

Pieces (sources in firmware_sim/target/):
    startup.s, stm32f405.ld, firmware.c   the firmware image around libquad_mpc.a, or around
                                          libquad_nmpc.a (firmware.c built with -DPIL_NMPC)
    insn_count.c                          a QEMU TCG plugin counting instructions between calls
                                          of the firmware's marker function pil_mark

`ensure_toolchain()` installs the cross compiler, newlib and QEMU from Debian when missing;
`build_firmware()` builds an image of either controller, told apart by the generated tree's
manifest (cached under build/target/ by content and flags); `PILController` runs one QEMU for its
whole life and implements the controller protocol of firmware_sim.runner (reset, set_estimator,
step -> StepResult). `python -m firmware_sim.pil` (`make target`) measures, for both controllers,
footprint, instructions per step (linear: also per ADMM iteration; NMPC: footprint per horizon N
and the largest N that fits the RAM), PIL parity with the host float build, and writes
results/target.json (`python -m firmware_sim.pil nmpc`: the NMPC part only, the rest of the
file kept).
"""
from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import select
import shutil
import struct
import subprocess
import tempfile
import time
import weakref
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from codegen.config import AXES, load_config, uniform_caps
from codegen.controller import StepResult
from codegen.design import design
from codegen.emit_nmpc import generate_nmpc, real_cflags

from .c_controller import CController, generated_dir
from .cbuild import ROOT
from .metrics import compute_metrics, stats
from .nmpc_sil import NmpcC
from .plant import Plant
from .runner import run_scenario
from .scenario import load_scenario

TARGET_SRC = Path(__file__).resolve().parent / "target"
BUILD_ROOT = ROOT / "build" / "target"
RESULTS = ROOT / "results"

APT_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")
NEWLIB_NANO_SPECS = Path("/usr/lib/arm-none-eabi/newlib/nano.specs")
CC, AR, NM, SIZE, OBJDUMP = ("arm-none-eabi-gcc", "arm-none-eabi-ar", "arm-none-eabi-nm",
                             "arm-none-eabi-size", "arm-none-eabi-objdump")
QEMU = "qemu-system-arm"
MACHINE = "netduinoplus2"          # STM32F405: Cortex-M4F, 1 MB flash, 128 kB SRAM
CPU_HZ = 168e6                      # STM32F405 maximum core clock, also QEMU's SysTick clock here

ARCH_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
# -ffp-contract=off: no fused multiply-adds, as in the host build the PIL run is compared with.
# -fsingle-precision-constant: OSQP writes unsuffixed constants (1.0 - alpha, 0.5 * x) that would
# otherwise be computed in double, i.e. in soft-float __aeabi_d* routines on this FPU.
# Sections per function and object, so the link drops what the controller never calls.
CFLAGS = ARCH_FLAGS + ("-ffp-contract=off", "-fsingle-precision-constant", "-ffunction-sections",
                       "-fdata-sections", "-Wdouble-promotion")
# -O2, from the study `make target` repeats on P1: -O3 saves 0.3% of the instructions for 1.3 kB
# more flash, -Os costs 15% more instructions to save 1.8 kB (of 1 MB); -funroll-loops (tried
# once) saves 6.5% but triples OSQP's code, which on the chip would outgrow the 1 kB ART cache
# in front of the flash's wait states.
OPT = "-O2"
OWN_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror")
LDFLAGS = ("--specs=nano.specs", "-nostartfiles", "-Wl,--gc-sections")

FLASH = (0x08000000, 1024 * 1024)
RAM = (0x20000000, 128 * 1024)

# Protocol of firmware.c: little-endian 32-bit words, the first the command.
CMD_INIT, CMD_ESTIMATOR, CMD_STEP, CMD_STACK, CMD_QUIT = 1, 2, 3, 4, 5
STEP_REPLY = struct.Struct("<I4f4i4ifI")
PROFILE_MARKS = 10                  # per step: before, 4 axes x (before, after), after


@dataclass(frozen=True)
class Kind:
    """What differs between the controllers firmware.c can wrap."""
    name: str                       # "linear" or "nmpc"
    library: str                    # the archive the generated Makefile builds
    defines: tuple                  # for firmware.c


# by the "generator" entry of the generated tree's manifest.json
KINDS = {"quadmpc": Kind("linear", "libquad_mpc.a", ()),
         "quadmpc nmpc": Kind("nmpc", "libquad_nmpc.a", ("-DPIL_NMPC",))}
# footprint components of the controllers' objects; workspaces (*_workspace.o) and the rest of
# libquad_mpc.a (OSQP) are named by _component
COMPONENTS = {"quad_mpc.o": "glue", "quad_nmpc.o": "glue", "quad_nmpc_model.o": "model"}


class LinkOverflow(RuntimeError):
    """The image does not fit the memory map; overflow: {region: bytes} as the linker says."""

    def __init__(self, message: str, overflow: dict):
        super().__init__(message)
        self.overflow = overflow


def ensure_toolchain() -> None:
    """Install the Cortex-M cross compiler, newlib (nano) and QEMU from Debian when any is missing
    (apt-get, as root). Host gcc, which builds the QEMU plugin, is assumed present."""
    if shutil.which(CC) and shutil.which(QEMU) and NEWLIB_NANO_SPECS.exists():
        return
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    subprocess.run(["apt-get", "update", "-qq"], check=True, env=env)
    subprocess.run(["apt-get", "install", "-y", "-qq", "--no-install-recommends", *APT_PACKAGES],
                   check=True, env=env)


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
    """Copy the generated tree into dest, every file checked against the SHA-256 in its manifest:
    another process may regenerate (swap out) gen_dir while this one builds from it."""
    for _ in range(tries):
        try:
            manifest = (gen_dir / "manifest.json").read_bytes()
            for rel, entry in json.loads(manifest)["files"].items():
                data = (gen_dir / rel).read_bytes()
                if hashlib.sha256(data).hexdigest() != entry["sha256"]:
                    raise ValueError(f"{rel} does not match the manifest")
                (dest / rel).parent.mkdir(parents=True, exist_ok=True)
                (dest / rel).write_bytes(data)
            (dest / "manifest.json").write_bytes(manifest)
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
        ["make", "-s", "-C", str(src), f"BUILD={lib}", f"CC={CC}", f"AR={AR}", f"CFLAGS={' '.join(cflags)}"],
        [CC, *cflags, *OWN_CFLAGS, *kind.defines, f"-I{src}", "-c", str(TARGET_SRC / "firmware.c"),
         "-o", str(out / "firmware.o")],
        [CC, *ARCH_FLAGS, "-c", str(TARGET_SRC / "startup.s"), "-o", str(out / "startup.o")],
        [CC, *ARCH_FLAGS, *LDFLAGS, "-T", str(TARGET_SRC / "stm32f405.ld"), f"-Wl,-Map={out / 'firmware.map'}",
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


def build_firmware(gen_dir: Path, opt: str = OPT, profiling: bool = False) -> Firmware:
    """Cross-compile the controller generated in gen_dir (float build; the linear MPC or the
    NMPC, as its manifest says) with its own Makefile and link it with the firmware. Built from a
    checked copy of gen_dir in a temporary folder, then moved to build/target/<key> (key:
    manifest, firmware sources, flags), where later calls find it. The NMPC's Makefile adds its
    real_cflags itself; in a float build they are already among CFLAGS."""
    ensure_toolchain()
    cflags = (opt,) + CFLAGS + (("-DQUAD_MPC_PROFILING",) if profiling else ())
    own = [TARGET_SRC / name for name in ("firmware.c", "startup.s", "stm32f405.ld")]
    BUILD_ROOT.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".build.", dir=BUILD_ROOT))
    try:
        _snapshot(Path(gen_dir).resolve(), tmp / "src")
        manifest = json.loads((tmp / "src" / "manifest.json").read_text())
        kind = KINDS[manifest["generator"]]
        if kind.name == "nmpc" and (profiling or manifest["real"] != "float"):
            raise ValueError("the NMPC firmware is a float build without profiling")
        out = BUILD_ROOT / _key(tmp / "src" / "manifest.json", *own, " ".join(cflags))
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
    src = TARGET_SRC / "insn_count.c"
    so = BUILD_ROOT / f"insn_count-{_key(src)}.so"
    if not so.exists():
        BUILD_ROOT.mkdir(parents=True, exist_ok=True)
        tmp = so.with_name(f".{so.name}.{os.getpid()}")       # then renamed: never seen half-written
        subprocess.run(["gcc", "-O2", "-std=gnu11", "-Wall", "-Wextra", "-Werror", "-shared", "-fPIC",
                        "-fvisibility=hidden", str(src), "-o", str(tmp)], check=True)
        os.replace(tmp, so)
    return so


def _shutdown(proc: subprocess.Popen, fds: list, workdir: str) -> None:
    """Stop QEMU (asking the firmware first), close the pipes [requests, replies] (None where not
    open), reap the child and remove the working folder."""
    if proc.poll() is None and fds[0] is not None:
        try:
            os.write(fds[0], struct.pack("<I", CMD_QUIT))
        except OSError:
            pass                    # the firmware is gone already; wait() below reaps it
    for i, fd in enumerate(fds):
        if fd is not None:
            os.close(fd)
            fds[i] = None
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    shutil.rmtree(workdir, ignore_errors=True)


class PILController:
    """The firmware on qemu-system-arm behind the controller protocol (reset, set_estimator, step).

    One QEMU process runs from construction to close() (or garbage collection, or the end of a
    `with` block). With `count_instructions`, the plugin counts the instructions of every
    quad_mpc_step / quad_nmpc_step (self.instructions: int; with a profiling image also
    self.axis_instructions, per axis x, y, z, yaw, each including the few instructions of the
    profiling call itself), and StepResult.solve_time_c_us is that count at CPU_HZ and one
    instruction per cycle. With `icount`, QEMU runs with -icount shift=0 (one instruction per
    virtual nanosecond), so the SysTick ticks reported per step (self.systick) measure
    instructions too: ticks * 1e9 / CPU_HZ.

    An NMPC image steps like firmware_sim.nmpc_sil.NmpcC: its one status and iteration count on
    all four entries of the StepResult, d_hat 0; self.info is the step's quad_nmpc_info
    {status, fallback, iterations, kkt} (None for the linear controller).
    """

    def __init__(self, firmware: Firmware, count_instructions: bool = False, icount: bool = False,
                 timeout_s: float = 60.0):
        ensure_toolchain()
        self.firmware = firmware
        self.name = "pil-float" if firmware.controller == "linear" else "pil-nmpc"
        self.timeout_s = timeout_s
        self.info = None
        self.instructions = None
        self.axis_instructions = None
        self.systick = None
        plugin = build_plugin() if count_instructions else None
        self._workdir = tempfile.mkdtemp(prefix="pil.")
        work = Path(self._workdir)
        os.mkfifo(work / "pil.in")
        os.mkfifo(work / "pil.out")
        cmd = [QEMU, "-M", MACHINE, "-display", "none", "-monitor", "none", "-serial", "null",
               "-semihosting-config", "enable=on,target=native", "-kernel", str(firmware.elf)]
        if icount:
            cmd += ["-icount", "shift=0"]
        self._marks = None
        if count_instructions:
            cmd += ["-plugin", f"{plugin},mark={firmware.mark:#x},out={work / 'marks.txt'}"]
        self._log = open(work / "qemu.log", "wb")
        self._proc = subprocess.Popen(cmd, cwd=work, stdin=subprocess.DEVNULL, stdout=self._log,
                                      stderr=subprocess.STDOUT)
        self._fds = [None, None]    # host ends: requests (write), replies (read)
        self._finalizer = weakref.finalize(self, _shutdown, self._proc, self._fds, self._workdir)
        try:
            self._connect(work)
        except Exception:
            self._finalizer()
            raise
        if count_instructions:
            self._marks = open(work / "marks.txt")

    def _connect(self, work: Path) -> None:
        """Open the host ends of the pipes without ever blocking, so that a QEMU that fails to start
        is an error, not a hang: the replies end first (a non-blocking read open returns at once,
        and the firmware's open for writing then finds a reader), then the requests end, retried
        until the firmware has opened it for reading. Both are blocking afterwards."""
        deadline = time.monotonic() + self.timeout_s
        self._fds[1] = os.open(work / "pil.out", os.O_RDONLY | os.O_NONBLOCK)
        while self._fds[0] is None:
            try:
                # fails (ENXIO) until the firmware has opened its reading end
                self._fds[0] = os.open(work / "pil.in", os.O_WRONLY | os.O_NONBLOCK)
            except OSError:
                if self._proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(f"QEMU did not start: {self._qemu_log()}") from None
                time.sleep(0.01)
        for fd in self._fds:
            fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)

    def _qemu_log(self) -> str:
        self._log.flush()
        return (Path(self._workdir) / "qemu.log").read_text(errors="replace")

    def _request(self, payload: bytes, reply_len: int) -> bytes:
        os.write(self._fds[0], payload)
        data = b""
        while len(data) < reply_len:
            ready, _, _ = select.select([self._fds[1]], [], [], self.timeout_s)
            chunk = os.read(self._fds[1], reply_len - len(data)) if ready else b""
            if not chunk:
                raise RuntimeError(f"no reply from the firmware (QEMU exit status {self._proc.poll()}): "
                                   f"{self._qemu_log()}")
            data += chunk
        if struct.unpack_from("<I", data)[0] != struct.unpack_from("<I", payload)[0]:
            raise RuntimeError("firmware replied to another command")
        return data

    def reset(self) -> None:
        self._request(struct.pack("<I", CMD_INIT), 4)

    def set_estimator(self, enabled: bool) -> None:
        self._request(struct.pack("<II", CMD_ESTIMATOR, 1 if enabled else 0), 4)

    def step(self, x: np.ndarray, ref: np.ndarray) -> StepResult:
        """One control step on the target: x (12,) and ref (4,) are sent as float32."""
        values = np.concatenate((np.asarray(x, dtype=np.float32), np.asarray(ref, dtype=np.float32)))
        reply = STEP_REPLY.unpack(self._request(struct.pack("<I16f", CMD_STEP, *values.tolist()),
                                                STEP_REPLY.size))
        u, status, iterations, d_hat, self.systick = reply[1:5], reply[5:9], reply[9:13], reply[13], reply[14]
        if self.firmware.controller == "nmpc":         # codes {status, fallback}, counts {iterations}
            self.info = dict(status=status[0], fallback=status[1], iterations=iterations[0], kkt=d_hat)
            status, iterations, d_hat = (status[0],) * 4, (iterations[0],) * 4, 0.0
        time_us = None
        if self._marks is not None:
            marks = [int(self._marks.readline()) for _ in range(PROFILE_MARKS if self.firmware.profiling else 2)]
            self.instructions = marks[-1] - marks[0]
            if self.firmware.profiling:
                self.axis_instructions = [marks[2 + 2 * a] - marks[1 + 2 * a] for a in range(4)]
            time_us = self.instructions / CPU_HZ * 1e6
        return StepResult(np.array(u, dtype=float), np.array(status, dtype=int),
                          np.array(iterations, dtype=int), float(d_hat), time_us)

    def stack(self) -> tuple[int, int]:
        """(bytes of stack used since reset, the stack's size), from the painted stack."""
        _, used, size = struct.unpack("<III", self._request(struct.pack("<I", CMD_STACK), 12))
        return used, size

    @property
    def returncode(self) -> int | None:
        """QEMU's exit status once it has stopped (0 after close()), else None."""
        return self._proc.poll()

    def close(self) -> None:
        """Stop QEMU and clean up; the controller is unusable afterwards."""
        if self._marks is not None:
            self._marks.close()
            self._marks = None
        self._finalizer()
        self._log.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ---- footprint ----

def _component(path: str) -> str:
    """The footprint component of an object of the image: a path, or archive(member) as the
    linker map names objects taken from a library."""
    archive, _, member = path.rstrip(")").partition("(")
    if member and Path(archive).name not in {k.library for k in KINDS.values()}:
        return "libc"                       # newlib (libc_nano, libm) and libgcc
    name = Path(member or archive).name
    if name.endswith("_workspace.o"):
        return f"workspace_{name[:-len('_workspace.o')]}"
    if name in COMPONENTS:
        return COMPONENTS[name]
    if name in ("firmware.o", "startup.o"):
        return "firmware"
    return "osqp"


def object_sizes(fw: Firmware) -> dict:
    """arm-none-eabi-size of the controller's objects (as compiled, before linking), summed per
    component: {component: {text, data, bss}} in bytes."""
    out = subprocess.run([SIZE, "-t", str(fw.library)], capture_output=True, text=True, check=True).stdout
    sizes = {}
    for line in out.splitlines()[1:-1]:
        text, data, bss, _, _, name = line.split()[:6]      # name: "x.o (ex .../libquad_mpc.a)"
        entry = sizes.setdefault(_component(f"{fw.library.name}({name})"), {"text": 0, "data": 0, "bss": 0})
        entry["text"] += int(text)
        entry["data"] += int(data)
        entry["bss"] += int(bss)
    return sizes


# An input section in the linker map: "[ .name] 0xADDRESS 0xSIZE object", the name on the line
# before when it is long.
_MAP_INPUT = re.compile(r"^ (?:\S+)?\s+0x[0-9a-f]+\s+0x([0-9a-f]+)\s+(\S+\.o\)?)$")


def linked_sizes(fw: Firmware) -> dict:
    """Bytes per component in the linked image, from the linker map: flash (code, constants and
    the initial values of .data) and RAM (.data and .bss; the stack is counted separately)."""
    text = fw.map_file.read_text()
    sizes, output = {}, None
    for line in text[text.index("Linker script and memory map"):].splitlines():
        if line[:1] not in ("", " "):
            output = line.split()[0]        # an output section starts in column 0
            continue
        m = _MAP_INPUT.match(line)
        if m is None or output not in (".isr_vector", ".text", ".rodata", ".data", ".bss"):
            continue
        entry = sizes.setdefault(_component(m.group(2)), {"flash": 0, "ram": 0})
        size = int(m.group(1), 16)
        entry["flash"] += size if output != ".bss" else 0
        entry["ram"] += size if output in (".data", ".bss") else 0
    return sizes


def section_extents(elf: Path) -> dict:
    """{section: (address, size)} of the sections of an image that occupy memory
    (arm-none-eabi-size -A; debug and attribute sections sit at address 0 and are left out)."""
    out = subprocess.run([SIZE, "-A", str(elf)], capture_output=True, text=True, check=True).stdout
    sections = {}
    for line in out.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0].startswith(".") and parts[2].isdigit() and int(parts[2]) > 0:
            sections[parts[0]] = (int(parts[2]), int(parts[1]))
    return sections


def footprint(fw: Firmware, stack_used: int) -> dict:
    """Flash and RAM of the image and of the controller alone (bytes; the controller: every
    component but the firmware main and startup, libc included). RAM of the controller is its
    .data and .bss plus the measured stack high-water mark of a control step; for the linear
    controller, for comparison, what it would be if the read-only workspace arrays were not placed
    in flash (stm32f405.ld)."""
    sec = section_extents(fw.elf)
    flash = sum(sec[s][1] for s in (".isr_vector", ".text", ".rodata", ".data") if s in sec)
    linked = linked_sizes(fw)
    controller = [c for c in linked if c != "firmware"]
    ctl_flash = sum(linked[c]["flash"] for c in controller)
    ctl_ram = sum(linked[c]["ram"] for c in controller)
    objects = object_sizes(fw)
    result = {"image": {"flash_bytes": flash,
                        "ram_bytes": sec.get(".data", (0, 0))[1] + sec.get(".bss", (0, 0))[1]
                        + sec[".stack"][1],
                        "sections": {s: {"address": a, "bytes": n} for s, (a, n) in sec.items()}},
              "flash_bytes": ctl_flash, "ram_bytes": ctl_ram + stack_used,
              "data_bss_bytes": ctl_ram, "stack_bytes": stack_used, "stack_reserved_bytes": sec[".stack"][1]}
    if fw.controller == "linear":
        as_emitted = sum(v["data"] + v["bss"] for v in objects.values()) + linked.get("libc", {"ram": 0})["ram"]
        result["ram_bytes_if_workspaces_stayed_in_ram"] = as_emitted + stack_used
    return dict(result, linked=linked, objects=objects)


# ---- measurements (make target) ----

def lockstep(pil: PILController, host, d, scenario: str) -> dict:
    """Fly `scenario` with the host controller `host` on the nonlinear plant and feed the PIL
    controller the same state and reference at every sample. Arrays per sample k: u_host, u_pil
    (K, 4), status_/iterations_ host and pil (K, 4), instructions (K,) and axis_instructions
    (K, 4) when the PIL counts them, systick (K,); the states x (K, 12) and references ref (K, 4)."""
    sc = load_scenario(ROOT / "scenarios" / f"{scenario}.toml")
    plant = Plant(d.config.plant, d.config.Ts, rotor_bias=sc.rotor_bias)
    for ctl in (host, pil):
        ctl.reset()
        ctl.set_estimator(sc.estimator_enabled)
    rows = {k: [] for k in ("x", "ref", "u_host", "u_pil", "status_host", "status_pil", "iterations_host",
                            "iterations_pil", "instructions", "axis_instructions", "systick")}
    x = sc.x0_vector()
    for k in range(round(sc.duration_s / d.config.Ts)):
        ref = sc.reference(k * d.config.Ts)
        rh, rp = host.step(x, ref), pil.step(x, ref)
        for name, value in (("x", x), ("ref", ref), ("u_host", rh.u), ("u_pil", rp.u), ("status_host", rh.status),
                            ("status_pil", rp.status), ("iterations_host", rh.iterations),
                            ("iterations_pil", rp.iterations), ("instructions", pil.instructions),
                            ("axis_instructions", pil.axis_instructions), ("systick", pil.systick)):
            rows[name].append(value)
        x = plant.step(x, rh.u)
    return {k: np.array(v) for k, v in rows.items() if v[0] is not None}


def parity(run: dict) -> dict:
    """How far the PIL run is from the host float build in one lockstep run."""
    du = np.abs(run["u_pil"] - run["u_host"])
    return {"steps": len(du), "max_abs_du": float(du.max()),
            "steps_with_other_status": int((run["status_pil"] != run["status_host"]).any(axis=1).sum()),
            "steps_with_other_iterations": int((run["iterations_pil"] != run["iterations_host"]).any(axis=1).sum())}


def stack_probe(pil: PILController) -> tuple[int, int]:
    """Drive the paths a closed loop may not reach (non-finite input, unreachable target, every
    axis far from its target) after the runs so far; returns pil.stack()."""
    x = np.zeros(12)
    pil.step(np.full(12, np.nan), np.zeros(4))
    pil.step(x, np.array([0.0, 0.0, 50.0, 0.0]))
    pil.step(x, np.array([5.0, -5.0, 3.0, 3.0]))
    return pil.stack()


def capped_config(cap, check_termination: int | None = None):
    """The default config with tolerances no solve can reach, so every axis runs exactly its cap
    (`cap`: one for all axes, or axis -> cap) of ADMM iterations; termination checked every
    iteration (the default) unless told otherwise."""
    osqp = {"eps_abs": 1e-30, "eps_rel": 1e-30}
    if check_termination is not None:
        osqp["check_termination"] = check_termination
    caps = {"axes": {a: {"max_iter": c} for a, c in cap.items()}} if isinstance(cap, dict) else uniform_caps(cap)
    return load_config(overrides={"osqp": osqp, **caps})


def counts_at_cap(fw: Firmware, caps, states: np.ndarray, refs: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(instructions per step (K,), per axis (K, 4) with a profiling image, else None) of the
    image of a capped variant stepped over the given states from one reset; checks that every
    step ran the iterations `caps` (4,: per axis; the NMPC's one count is on all four)."""
    steps, axes = [], []
    with PILController(fw, count_instructions=True) as pil:
        pil.reset()
        for x, ref in zip(states, refs):
            r = pil.step(x, ref)
            if not (r.iterations == caps).all():
                raise RuntimeError(f"capped variant stopped before its cap: {r.iterations}")
            steps.append(pil.instructions)
            axes.append(pil.axis_instructions)
    return np.array(steps), (np.array(axes) if fw.profiling else None)


def capped_counts(config, states: np.ndarray, refs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(instructions per step (K,), per axis (K, 4)) of a capped variant of the linear controller
    (profiling image) stepped over the given states from one reset; checks that every axis ran to
    its cap."""
    fw = build_firmware(generated_dir(config, "float"), profiling=True)
    return counts_at_cap(fw, [config.axes[a].max_iter for a in AXES], states, refs)


def iteration_cost(states: np.ndarray, refs: np.ndarray, caps=(10, 20),
                   check_termination: int | None = None) -> dict:
    """Instructions per ADMM iteration per axis (x, y, z, yaw), from two capped variants stepped
    over the same states: per state the difference over the difference in iterations, then the
    largest over the states (the cost varies by a few percent with the data); `fixed` is the
    largest rest of an axis step (targets, QP vectors, warm start, fallback). The worst case of an
    axis at cap K is then at most fixed + K * per_iteration."""
    lo, hi = caps
    a_lo = capped_counts(capped_config(lo, check_termination), states, refs)[1]
    a_hi = capped_counts(capped_config(hi, check_termination), states, refs)[1]
    slope = (a_hi - a_lo) / (hi - lo)
    fixed = a_lo - lo * slope
    return {"caps": list(caps), "per_iteration": slope.max(axis=0).tolist(),
            "fixed": fixed.max(axis=0).tolist()}


def uniform_cap(cost: dict, budget: float) -> int:
    """The largest iteration cap, the same on every axis, whose bound sum(fixed + cap *
    per_iteration) stays within `budget` instructions per step."""
    return int((budget - sum(cost["fixed"])) // sum(cost["per_iteration"]))


BUDGET = 1.68e6                     # instructions per step, all four axes, worst case


FLIGHT = ROOT / "configs" / "flight.toml"


def flight_profile(p1: dict) -> dict:
    """configs/flight.toml on the target: the worst case with every axis at its cap (measured over
    the first 20 P1 states, where the x/y QPs are hardest), and P1 flown in the loop with it."""
    cfg = load_config(FLIGHT)
    caps = {a: cfg.axes[a].max_iter for a in AXES}
    head = slice(0, 20)
    worst = capped_counts(capped_config(caps), p1["x"][head], p1["ref"][head])[0]
    d = design(cfg)
    sc = load_scenario(ROOT / "scenarios" / "p1_path.toml")
    with PILController(build_firmware(generated_dir(cfg, "float")), count_instructions=True) as pil:
        run = run_scenario(sc, pil, d.config.plant, d.config.Ts)
    m = compute_metrics(run)
    return {"config": "configs/flight.toml", "caps": caps, "budget": BUDGET,
            "every_axis_at_its_cap_max": float(worst.max()),
            "p1_instructions_per_step": dict(zip(("median", "p99", "max"),
                                                 (m["solve_time_c_us"][k] * CPU_HZ / 1e6 for k in ("median", "p99", "max")))),
            "p1_steps_all_solved": float((run.status == 0).all(axis=1).mean()),
            "p1_axis_solves_solved": float((run.status == 0).mean()),
            "p1_max_abs_tilt_rad": max(m["max_abs_roll_rad"], m["max_abs_pitch_rad"]),
            "p1_rotor_range": [m["rotor_min"], m["rotor_max"]]}


def measure_linear() -> dict:
    """What `make target` reports of the linear controller (see the module docstring)."""
    ensure_toolchain()
    cfg = load_config()
    d = design(cfg)
    gen = generated_dir(cfg, "float")
    host = CController(gen)
    fw = build_firmware(gen)
    result = {"machine": f"{QEMU} -M {MACHINE} (STM32F405: Cortex-M4F, 1 MB flash, 128 kB SRAM), "
                         f"{_version([QEMU, '--version'])}",
              "compiler": _version([CC, "--version"]), "cflags": list(fw.cflags),
              "ldflags": list(LDFLAGS), "cpu_hz": CPU_HZ}

    runs, par = {}, {}
    with PILController(fw, count_instructions=True) as pil:
        for name in ("p1_path", "d1_path"):
            runs[name] = lockstep(pil, host, d, name)
            par[name] = parity(runs[name])
        stack_used, _ = stack_probe(pil)
    p1 = runs["p1_path"]
    with PILController(build_firmware(gen, profiling=True), count_instructions=True) as pil:
        axes = lockstep(pil, host, d, "p1_path")
    with PILController(fw, count_instructions=True, icount=True) as pil:
        ticked = lockstep(pil, host, d, "p1_path")
    ratio = ticked["systick"] * 1e9 / CPU_HZ / ticked["instructions"]

    result.update(footprint(fw, stack_used))
    ins = stats(p1["instructions"])
    result["instructions_per_step"] = dict(ins, scenario="p1_path", steps=len(p1["instructions"]),
                                          samples=[int(v) for v in p1["instructions"]])
    result["time_per_step_us"] = {k: ins[k] / CPU_HZ * 1e6 for k in ("median", "p99", "max")}
    result["time_assumption"] = "one cycle per instruction at 168 MHz (a lower bound on the M4)"
    result["axes"] = {a: {"instructions": stats(axes["axis_instructions"][:, i]),
                          "iterations": stats(axes["iterations_pil"][:, i])}
                      for i, a in enumerate(AXES)}
    result["systick_cross_check"] = {"icount": "shift=0", "steps": len(ratio),
                                     "ticks_as_instructions_over_plugin_min": float(ratio.min()),
                                     "ticks_as_instructions_over_plugin_max": float(ratio.max())}
    result["parity_vs_host_float"] = par

    head = slice(0, 20)
    cost = iteration_cost(p1["x"][head], p1["ref"][head])
    unchecked = iteration_cost(p1["x"][head], p1["ref"][head], check_termination=1000)
    cap = uniform_cap(cost, BUDGET)
    at_cap = capped_counts(capped_config(cap), p1["x"][head], p1["ref"][head])[0]
    caps = {a: cfg.axes[a].max_iter for a in AXES}
    at_default = capped_counts(capped_config(caps), p1["x"][:5], p1["ref"][:5])[0]
    result["iterations"] = {
        "per_iteration": dict(zip(AXES, cost["per_iteration"])),
        "fixed_per_axis_step": dict(zip(AXES, cost["fixed"])),
        "per_iteration_without_termination_check": dict(zip(AXES, unchecked["per_iteration"])),
        "caps": caps,
        "every_axis_at_default_cap_max": float(at_default.max()),
        "budget": BUDGET, "uniform_cap_within_budget": cap,
        "every_axis_at_that_cap_max": float(at_cap.max()),
    }

    result["flight_profile"] = flight_profile(p1)

    study = {}
    for opt in ("-Os", "-O2", "-O3"):
        variant = build_firmware(gen, opt=opt)
        with PILController(variant, count_instructions=True) as pil:
            counts = lockstep(pil, host, d, "p1_path")["instructions"]
        study[opt] = dict(stats(counts), flash_bytes=footprint(variant, 0)["flash_bytes"])
    result["optimization_study"] = study
    return result


# ---- the NMPC on the target ----

NMPC_N = 20                         # the target's horizon (issue 5: fits 128 kB RAM at N = 20)
NMPC_FOOTPRINT_N = (20, 50)         # horizons reported, with the largest that fits and the next
NMPC_SCENARIOS = ("n1_x", "n1_diag", "n1_path")   # N1: the worst case of the target is on n1_diag
NMPC_CAPS = (10, 20)                # ADMM caps of the two variants the per-iteration cost comes from


def nmpc_source(config, N: int) -> Path:
    """The rti float NMPC of `config` at horizon N, generated into
    build/target/nmpc/<config hash>_N<N> (the folder is regenerated on every call)."""
    folder = BUILD_ROOT / "nmpc" / f"{config.hash}_N{N}"
    generate_nmpc(config, folder, solver="rti", real="float", N=N)
    return folder


def nmpc_links(config, N: int) -> bool:
    """Whether the NMPC image at horizon N links: its .data, .bss and the reserved stack within
    the 128 kB SRAM, its code within the flash."""
    try:
        build_firmware(nmpc_source(config, N))
    except LinkOverflow:
        return False
    return True


def largest_linking_n(config, links: int) -> int:
    """The largest horizon whose NMPC image links, by bisection from a horizon that does (`links`):
    doubled until one does not, then halved. RAM grows with N, so linking is monotone in N."""
    if not nmpc_links(config, links):
        raise ValueError(f"the NMPC image at N = {links} does not link: no start for the bisection")
    lo, hi = links, 2 * links
    while nmpc_links(config, hi):
        lo, hi = hi, 2 * hi
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if nmpc_links(config, mid):
            lo = mid
        else:
            hi = mid
    return lo


def nmpc_footprint(config, N: int) -> dict:
    """Footprint of the NMPC at horizon N (footprint()'s numbers), the stack high-water mark
    measured over n1_x in closed loop and stack_probe; or, when the image does not link, the
    linker's overflow per region."""
    try:
        fw = build_firmware(nmpc_source(config, N))
    except LinkOverflow as e:
        return {"N": N, "links": False, "overflow_bytes": e.overflow}
    with PILController(fw) as pil:
        run_scenario(load_scenario(ROOT / "scenarios" / "n1_x.toml"), pil, config.plant, config.Ts)
        used, _ = stack_probe(pil)
    fp = footprint(fw, used)
    keys = ("flash_bytes", "ram_bytes", "data_bss_bytes", "stack_bytes", "stack_reserved_bytes")
    return dict({"N": N, "links": True}, **{k: fp[k] for k in keys}, image_ram_bytes=fp["image"]["ram_bytes"])


def nmpc_capped_config(cap: int, rho_updates: int | None = 0):
    """The default config with ADMM tolerances no QP reaches, so that every rti step runs exactly
    `cap` ADMM iterations; rho updates (refactorizations) off unless told otherwise (None: the
    default's)."""
    nmpc = {"qp_tol": 1e-30, "qp_tol_rel": 0.0, "qp_max_iter": cap}
    if rho_updates is not None:
        nmpc["qp_rho_updates"] = rho_updates
    return load_config(overrides={"nmpc": nmpc})


def nmpc_capped_counts(config, N: int, states: np.ndarray, refs: np.ndarray) -> np.ndarray:
    """Instructions per step (K,) of a capped NMPC variant at horizon N over the given states."""
    fw = build_firmware(nmpc_source(config, N))
    return counts_at_cap(fw, [config.nmpc.qp_max_iter] * 4, states, refs)[0]


def nmpc_iteration_cost(N: int, states: np.ndarray, refs: np.ndarray) -> dict:
    """Instructions per ADMM iteration at horizon N, from two capped variants (NMPC_CAPS, no rho
    update) stepped over the same states: per state the difference over the difference in
    iterations, the largest over the states; `fixed`, the largest rest of a step (linearization,
    KKT residual, one factorization, warm start). Then the largest cap within BUDGET by that bound
    (measured), the share of solved steps when n1_x is flown in closed loop with that cap (and the
    default tolerances), and every step at the default cap with the default rho updates
    (measured)."""
    lo, hi = NMPC_CAPS
    c_lo = nmpc_capped_counts(nmpc_capped_config(lo), N, states, refs)
    c_hi = nmpc_capped_counts(nmpc_capped_config(hi), N, states, refs)
    slope = (c_hi - c_lo) / (hi - lo)
    per_iteration, fixed = float(slope.max()), float((c_lo - lo * slope).max())
    cap = int((BUDGET - fixed) // per_iteration)
    default = load_config().nmpc
    at_default = nmpc_capped_counts(nmpc_capped_config(default.qp_max_iter, None), N, states, refs)
    flown = load_config(overrides={"nmpc": {"qp_max_iter": cap}})
    with PILController(build_firmware(nmpc_source(flown, N))) as pil:
        run = run_scenario(load_scenario(ROOT / "scenarios" / "n1_x.toml"), pil, flown.plant, flown.Ts)
    return {"N": N, "caps": list(NMPC_CAPS), "per_iteration": per_iteration, "fixed": fixed,
            "default_cap": default.qp_max_iter, "default_rho_updates": default.qp_rho_updates,
            "every_step_at_default_cap_max": float(at_default.max()),
            "budget": BUDGET, "cap_within_budget": cap,
            "every_step_at_that_cap_max": float(nmpc_capped_counts(nmpc_capped_config(cap), N, states, refs).max()),
            "n1_x_steps_solved_at_that_cap": float((run.status[:, 0] == 0).mean())}


def nmpc_lockstep(config, d, N: int, scenarios) -> dict:
    """The NMPC at horizon N on the target in lockstep with the host float rti build
    (firmware_sim.nmpc_sil.NmpcC, gcc -O2 -ffp-contract=off) on each scenario: {scenario: lockstep
    run}, with the stack (used, size) after the runs and stack_probe under "stack", the image
    under "firmware"."""
    host = NmpcC(config, "rti", "float", N)
    fw = build_firmware(host.folder)
    runs = {}
    with PILController(fw, count_instructions=True) as pil:
        for name in scenarios:
            runs[name] = lockstep(pil, host, d, name)
        runs["stack"] = stack_probe(pil)
    runs["firmware"] = fw
    return runs


def _nmpc_costs(runs: dict, scenarios) -> dict:
    """Instructions and ADMM iterations per step, and parity, per scenario and over all of them."""
    every = np.concatenate([runs[n]["instructions"] for n in scenarios])
    per = {}
    for name in scenarios:
        run = runs[name]
        per[name] = {"instructions_per_step": stats(run["instructions"]),
                     "iterations": stats(run["iterations_pil"][:, 0]),
                     "steps_over_budget": int((run["instructions"] > BUDGET).sum()),
                     "parity_vs_host_float": dict(parity(run),
                                                  bit_identical=bool((run["u_pil"] == run["u_host"]).all()))}
    return {"instructions_per_step": dict(stats(every), scenarios=list(scenarios), steps=len(every)),
            "steps_over_budget": int((every > BUDGET).sum()), "scenarios": per}


def measure_nmpc() -> dict:
    """What `make target` reports of the rti NMPC (float): at NMPC_N, footprint and, in lockstep
    with the host float build on NMPC_SCENARIOS, instructions per step and parity; the cost per
    ADMM iteration and the cap within BUDGET; the footprint per horizon (NMPC_FOOTPRINT_N, the
    largest N whose image links and the next one); the instructions per step at N = 50 and at
    that largest N on n1_x."""
    ensure_toolchain()
    cfg = load_config()
    d = design(cfg)
    runs = nmpc_lockstep(cfg, d, NMPC_N, NMPC_SCENARIOS)
    fw = runs["firmware"]
    result = {"machine": f"{QEMU} -M {MACHINE} (STM32F405: Cortex-M4F, 1 MB flash, 128 kB SRAM), "
                         f"{_version([QEMU, '--version'])}",
              "compiler": _version([CC, "--version"]), "cflags": list(fw.cflags),
              "real_cflags": real_cflags("float"), "ldflags": list(LDFLAGS), "cpu_hz": CPU_HZ,
              "solver": "rti", "real": "float", "N": NMPC_N}
    result.update(footprint(fw, runs["stack"][0]))
    result.update(_nmpc_costs(runs, NMPC_SCENARIOS))
    result["time_per_step_us"] = {k: result["instructions_per_step"][k] / CPU_HZ * 1e6
                                  for k in ("median", "p99", "max")}
    result["time_assumption"] = "one cycle per instruction at 168 MHz (a lower bound on the M4)"
    result["budget"] = BUDGET
    n1_x = runs["n1_x"]
    result["iteration_cost"] = nmpc_iteration_cost(NMPC_N, n1_x["x"], n1_x["ref"])

    largest = largest_linking_n(cfg, NMPC_N)
    horizons = sorted(set(NMPC_FOOTPRINT_N) | {largest, largest + 1})
    result["footprint_per_N"] = [nmpc_footprint(cfg, N) for N in horizons]
    result["largest_N_fitting_ram"] = largest
    result["horizons"] = {}
    for N in sorted({50, largest}):
        if nmpc_links(cfg, N):
            other = nmpc_lockstep(cfg, d, N, ("n1_x",))
            result["horizons"][str(N)] = _nmpc_costs(other, ("n1_x",))
    return result


MEASUREMENTS = {"linear": measure_linear, "nmpc": measure_nmpc}


def measure(out: Path = RESULTS / "target.json", parts=tuple(MEASUREMENTS)) -> dict:
    """Everything `make target` reports (see the module docstring), {"linear": ..., "nmpc": ...};
    writes `out`, where the parts not measured this time keep their previous values."""
    results = json.loads(out.read_text()) if out.exists() else {}
    for part in parts:
        results[part] = MEASUREMENTS[part]()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(results, indent=1) + "\n")
    return results


def _version(cmd) -> str:
    return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.splitlines()[0]


def print_report(results: dict) -> None:
    """The numbers of measure() as short tables."""
    if "linear" in results:
        print_linear_report(results["linear"])
    if "nmpc" in results:
        print_nmpc_report(results["nmpc"])


def _print_footprint(label: str, r: dict) -> None:
    """The controller's flash and RAM from footprint()'s numbers in r, then per component."""
    stayed = r.get("ram_bytes_if_workspaces_stayed_in_ram")
    print(f"{label}: flash {r['flash_bytes']} B, RAM {r['ram_bytes']} B (.data+.bss "
          f"{r['data_bss_bytes']} B + stack high-water {r['stack_bytes']} B of {r['stack_reserved_bytes']} B reserved)"
          + (f"; {stayed} B if the read-only workspace arrays stayed in RAM" if stayed is not None else ""))
    for comp, v in sorted(r["linked"].items()):
        print(f"  {comp:<14} flash {v['flash']:>7} B  RAM {v['ram']:>6} B")


def print_linear_report(r: dict) -> None:
    """The numbers of measure_linear() as a short table."""
    ins, it = r["instructions_per_step"], r["iterations"]
    print(f"target: {r['machine']}\ncflags: {' '.join(r['cflags'])}")
    _print_footprint("controller", r)
    print(f"instructions per step on {ins['scenario']} ({ins['steps']} steps): median {ins['median']:.0f}, "
          f"p99 {ins['p99']:.0f}, max {ins['max']:.0f}; at 168 MHz and 1 cycle/instruction: median "
          f"{r['time_per_step_us']['median']:.0f} us, max {r['time_per_step_us']['max']:.0f} us")
    for a, v in r["axes"].items():
        print(f"  {a:<4} instructions median {v['instructions']['median']:>8.0f} max {v['instructions']['max']:>8.0f}"
              f"   iterations median {v['iterations']['median']:.0f} max {v['iterations']['max']:.0f}   "
              f"per ADMM iteration {it['per_iteration'][a]:.0f} ({it['per_iteration_without_termination_check'][a]:.0f}"
              f" without the termination check), fixed {it['fixed_per_axis_step'][a]:.0f}")
    print(f"every axis at its default cap {it['caps']}: {it['every_axis_at_default_cap_max']:.0f} instructions per step; "
          f"budget {it['budget']:.0f}: uniform cap {it['uniform_cap_within_budget']} "
          f"(measured {it['every_axis_at_that_cap_max']:.0f})")
    x = r["systick_cross_check"]
    print(f"SysTick ticks at 168 MHz under -icount shift=0, as instructions, over the plugin's count: "
          f"{x['ticks_as_instructions_over_plugin_min']:.6f} to {x['ticks_as_instructions_over_plugin_max']:.6f}")
    for name, p in r["parity_vs_host_float"].items():
        print(f"PIL vs host float SIL, {name}: max |du| {p['max_abs_du']:.2e}, steps with other status "
              f"{p['steps_with_other_status']}, other iterations {p['steps_with_other_iterations']}")
    f = r["flight_profile"]
    print(f"flight profile ({f['config']}, caps {f['caps']}): every axis at its cap {f['every_axis_at_its_cap_max']:.0f} "
          f"instructions per step (budget {f['budget']:.0f}); on P1 median {f['p1_instructions_per_step']['median']:.0f}, "
          f"max {f['p1_instructions_per_step']['max']:.0f}, steps with every axis solved {f['p1_steps_all_solved']:.3f}, "
          f"axis solves {f['p1_axis_solves_solved']:.3f}, max tilt {f['p1_max_abs_tilt_rad']:.5f} rad")
    for opt, v in r["optimization_study"].items():
        print(f"  {opt}: instructions per step median {v['median']:.0f} max {v['max']:.0f}, flash {v['flash_bytes']} B")


def print_nmpc_report(r: dict) -> None:
    """The numbers of measure_nmpc() as a short table."""
    ins, c = r["instructions_per_step"], r["iteration_cost"]
    _print_footprint(f"NMPC {r['solver']} {r['real']}, N = {r['N']}", r)
    print(f"instructions per step on {', '.join(ins['scenarios'])} ({ins['steps']} steps): median {ins['median']:.0f}, "
          f"p99 {ins['p99']:.0f}, max {ins['max']:.0f}; {r['steps_over_budget']} steps over the budget of "
          f"{r['budget']:.0f}")
    for name, v in r["scenarios"].items():
        p = v["parity_vs_host_float"]
        print(f"  {name:<8} instructions median {v['instructions_per_step']['median']:.0f} max "
              f"{v['instructions_per_step']['max']:.0f}, ADMM iterations median {v['iterations']['median']:.0f} max "
              f"{v['iterations']['max']:.0f}; PIL vs host float: max |du| {p['max_abs_du']:.2e}"
              f"{' (bit-identical)' if p['bit_identical'] else ''}, steps with other status "
              f"{p['steps_with_other_status']}, other iterations {p['steps_with_other_iterations']}")
    print(f"per ADMM iteration {c['per_iteration']:.0f}, fixed {c['fixed']:.0f}; every step at the default cap "
          f"{c['default_cap']}: {c['every_step_at_default_cap_max']:.0f}; cap within the budget "
          f"{c['cap_within_budget']} (measured {c['every_step_at_that_cap_max']:.0f}; n1_x flown with it: "
          f"{c['n1_x_steps_solved_at_that_cap']:.0%} of the steps solved)")
    print(f"footprint per N (largest N that fits the RAM: {r['largest_N_fitting_ram']}):")
    for f in r["footprint_per_N"]:
        if f["links"]:
            print(f"  N = {f['N']:>3}: flash {f['flash_bytes']:>6} B, RAM {f['ram_bytes']:>6} B (.data+.bss "
                  f"{f['data_bss_bytes']} B + stack {f['stack_bytes']} B), image RAM {f['image_ram_bytes']} B")
        else:
            print(f"  N = {f['N']:>3}: does not link, overflow {f['overflow_bytes']}")
    for N, h in r["horizons"].items():
        v = h["instructions_per_step"]
        print(f"  N = {N:>3} on n1_x: instructions per step median {v['median']:.0f}, max {v['max']:.0f}")


if __name__ == "__main__":
    import sys

    print_report(measure(parts=tuple(sys.argv[1:]) or tuple(MEASUREMENTS)))
    print(f"wrote {RESULTS / 'target.json'}")
