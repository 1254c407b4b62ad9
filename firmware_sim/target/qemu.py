"""Processor-in-the-loop: a firmware image on qemu-system-arm, stepped from Python like any other
controller (the protocol of quadmpc.firmware_sim.protocol), over semihosting pipes."""
from __future__ import annotations

import fcntl
import os
import select
import shutil
import struct
import subprocess
import tempfile
import time
import weakref
from pathlib import Path

import numpy as np
from quadmpc.codegen.config import AXES, load_config
from quadmpc.firmware_sim.protocol import StepResult
from quadmpc.firmware_sim.target.build import Firmware, build_plugin
from quadmpc.firmware_sim.target.toolchain import MACHINE, QEMU, ensure_toolchain

# Protocol of firmware.c: little-endian 32-bit words, the first the command.
CMD_INIT, CMD_ESTIMATOR, CMD_STEP, CMD_STACK, CMD_QUIT = 1, 2, 3, 4, 5
STEP_REPLY = struct.Struct("<I4f4i4ifi4fI")      # firmware.c: CMD_STEP's reply
PROFILE_MARKS = 10                  # per step: before, 4 axes x (before, after), after
# The axes in the order the step solves them, the order of their marks: yaw first (x and y may work
# in its heading), then x, y, z.
STEP_ORDER = tuple((k + AXES.index("yaw")) % 4 for k in range(4))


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
    profiling call itself), and StepResult.solve_time_c_us is that count at cpu_hz (default: config [target]) and one
    instruction per cycle. With `icount`, QEMU runs with -icount shift=0 (one instruction per
    virtual nanosecond), so the SysTick ticks reported per step (self.systick) measure
    instructions too: ticks * 1e9 / cpu_hz (QEMU's SysTick runs at the core clock of this machine model).

    An NMPC or flight image steps like quadmpc.firmware_sim.host.nmpc.NmpcC: the NMPC's one status
    and iteration count on all four entries of the StepResult, d_hat 0; self.info is the step's
    {status, fallback, iterations, kkt, linear_in_control} (None for the linear controller).
    """

    def __init__(self, firmware: Firmware, count_instructions: bool = False, icount: bool = False,
                 timeout_s: float = 60.0, cpu_hz: float | None = None):
        ensure_toolchain()
        self.firmware = firmware
        self.name = {"linear": "pil-float", "nmpc": "pil-nmpc", "flight": "pil-flight"}[firmware.controller]
        self.timeout_s = timeout_s
        self.cpu_hz = cpu_hz or load_config().target.cpu_hz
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

    def reset(self, in_flight: bool = False) -> None:
        self._request(struct.pack("<II", CMD_INIT, 1 if in_flight else 0), 4)

    def set_estimator(self, enabled: bool) -> None:
        self._request(struct.pack("<II", CMD_ESTIMATOR, 1 if enabled else 0), 4)

    def step(self, x: np.ndarray, ref: np.ndarray) -> StepResult:
        """One control step on the target: x (12,) and ref (4,) are sent as float32."""
        values = np.concatenate((np.asarray(x, dtype=np.float32), np.asarray(ref, dtype=np.float32)))
        reply = STEP_REPLY.unpack(self._request(struct.pack("<I16f", CMD_STEP, *values.tolist()),
                                                STEP_REPLY.size))
        u, status, iterations, d_hat, glitches, v, self.systick = (reply[1:5], reply[5:9], reply[9:13], reply[13],
                                                                   reply[14], np.array(reply[15:19]), reply[19])
        if self.firmware.controller != "linear":   # codes {status, fallback, linear}, counts {iterations}
            self.info = dict(status=status[0], fallback=status[1], iterations=iterations[0], kkt=d_hat,
                             linear_in_control=bool(status[2]))
            status, iterations, d_hat, v = (status[0],) * 4, (iterations[0],) * 4, 0.0, None
        time_us = None
        if self._marks is not None:
            marks = [int(self._marks.readline()) for _ in range(PROFILE_MARKS if self.firmware.profiling else 2)]
            self.instructions = marks[-1] - marks[0]
            if self.firmware.profiling:
                self.axis_instructions = [0] * 4        # in axis order (AXES)
                for k, a in enumerate(STEP_ORDER):
                    self.axis_instructions[a] = marks[2 + 2 * k] - marks[1 + 2 * k]
            time_us = self.instructions / self.cpu_hz * 1e6
        return StepResult(np.array(u, dtype=float), np.array(status, dtype=int),
                          np.array(iterations, dtype=int), float(d_hat), time_us,
                          glitches_rejected=int(glitches), v=v)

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
