"""The Cortex-M4F cross toolchain and emulator (Debian packages) and the flags the controller is
built with for the target.

`ensure_toolchain()` installs gcc-arm-none-eabi, newlib and qemu-system-arm with apt-get when any is
missing; that needs root (the README says so): as another user it stops with the command to run.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from quadmpc.firmware_sim.debian import ensure_packages

APT_PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")
NEWLIB_NANO_SPECS = Path("/usr/lib/arm-none-eabi/newlib/nano.specs")
CC, AR, NM, SIZE, OBJDUMP = ("arm-none-eabi-gcc", "arm-none-eabi-ar", "arm-none-eabi-nm",
                             "arm-none-eabi-size", "arm-none-eabi-objdump")
QEMU = "qemu-system-arm"
MACHINE = "netduinoplus2"          # STM32F405: Cortex-M4F, 1 MB flash, 128 kB SRAM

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
# The rti NMPC's products (A'v, B'v, K dx: short unrolled kernels called per stage from the Riccati
# passes) inline only at -O3: at N = 50 it saves 17 % of a step at its caps for 14 kB more flash
# (`quadmpc target --parts nmpc_50`, its optimization_study).
NMPC_OPT = "-O3"
OWN_CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror")
LDFLAGS = ("--specs=nano.specs", "-nostartfiles", "-Wl,--gc-sections")

FLASH = (0x08000000, 1024 * 1024)
RAM = (0x20000000, 128 * 1024)


def ensure_toolchain() -> None:
    """Install the Cortex-M cross compiler, newlib (nano) and QEMU from Debian when any is missing
    (quadmpc.firmware_sim.debian: needs root). Host gcc, which builds the QEMU plugin, is assumed
    present."""
    present = bool(shutil.which(CC) and shutil.which(QEMU) and NEWLIB_NANO_SPECS.exists())
    ensure_packages(APT_PACKAGES, present, "the Cortex-M4F toolchain or QEMU (or: sudo make toolchain)")


def version(cmd) -> str:
    """The first line a tool prints of its version (cmd: the tool and its version flag)."""
    return subprocess.run(cmd, capture_output=True, text=True, check=True).stdout.splitlines()[0]
