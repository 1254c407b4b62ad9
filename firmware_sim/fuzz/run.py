"""Run the fuzz targets (quadmpc fuzz, make fuzz) and replay saved inputs.

`fuzz(seconds)` builds every target with libFuzzer, then gives each an equal share of `seconds`;
each run starts from the committed corpus (read only) and a few structured seeds, writes what it
finds to the build cache's fuzz/corpus/<target>/ (emptied first: libFuzzer runs every input it is
given before its clock starts, so a corpus that grew from run to run would outgrow any budget;
`merge` keeps the finds that add coverage), and saves a failing input under fuzz/findings/<target>/. It prints
libFuzzer's `Done N runs in T second(s)` line per target and returns the number of targets with a
finding.
"""
from __future__ import annotations

import random
import re
import shutil
import subprocess
import time
from pathlib import Path

from quadmpc.firmware_sim.fuzz.targets import TARGETS, Target, build
from quadmpc.firmware_sim.host.tools import ensure_clang_tools
from quadmpc.firmware_sim.paths import cache_dir

MAX_LEN = 1200            # bytes per input: 32 calls of mostly 34 bytes (fuzz_decode.h)
# One input slower than this is a finding (a hang). The solves an input may make (fuzz_decode.h's
# budget) at the targets' caps take about a millisecond under the sanitizers at most; the timeout
# is ten thousand times that, so a loaded machine never trips it and a hang does within seconds.
TIMEOUT_S = 10
# Inputs up to MAX_LEN from the start (libFuzzer's default starts from a few bytes and raises the
# limit only as runs without new coverage go by): a step alone is 34 bytes, and the sequences matter.
LEN_CONTROL = 0
DONE = re.compile(r"^Done \d+ runs in \d+ second\(s\)$", re.M)


def seeds() -> dict:
    """Starting inputs {name: bytes}: sequences the byte mutations would take long to build
    (fuzz_decode.h: a step is 0x20, a mode byte, then mostly 32 bytes of two per entry)."""
    rng = random.Random(13)

    def steps(mode: int, count: int, extra: int = 0) -> bytes:
        return b"".join(bytes([0x20, mode]) + rng.randbytes(32 + extra) for _ in range(count))

    # steps of the specials mode (0xE8) whose every entry is special 140 % 20 = 0, NaN: every axis
    # rejected, for more steps than any target's horizon
    rejected = (bytes([0x20, 0xE8]) + bytes([140]) * 16) * 6
    return {
        "seed-hover": (bytes([0x20, 0x00]) + bytes(32)) * 2,
        "seed-plausible": steps(0x10, 2),
        "seed-trajectory": bytes([0x0C]) + steps(0x10, 1) + steps(0xD0, 1),       # estimator off, then a path
        "seed-far-and-back": steps(0xB0, 1) + steps(0x10, 1),
        "seed-specials": steps(0x80, 1, 2) + steps(0x10, 1),
        "seed-plan-runs-out": steps(0x10, 1) + rejected + steps(0x10, 1),
    }


def fuzz(seconds: float, targets=TARGETS, corpus: Path | None = None) -> int:
    """Fuzz every target for an equal share of `seconds` (builds not counted); corpus: the folder
    of committed inputs, one subfolder per target. Returns the number of targets with findings."""
    ensure_clang_tools()
    start = time.monotonic()
    exes = {t.name: build(t, "fuzzer") for t in targets}
    print(f"built {len(exes)} fuzz targets in {time.monotonic() - start:.0f} s")
    share = max(1, int(seconds / len(targets)))
    failed = 0
    for t in targets:
        work = cache_dir("fuzz", "corpus", t.name)    # this run's finds (merge: into the committed corpus)
        shutil.rmtree(work)
        work.mkdir()
        for name, data in seeds().items():
            (work / name).write_bytes(data)
        findings = cache_dir("fuzz", "findings", t.name)
        committed = [str(corpus / t.name)] if corpus is not None and (corpus / t.name).is_dir() else []
        log = cache_dir("fuzz", "logs") / f"{t.name}.log"
        with open(log, "w") as f:
            proc = subprocess.run([str(exes[t.name]), str(work), *committed, f"-max_total_time={share}",
                                   f"-timeout={TIMEOUT_S}", f"-max_len={MAX_LEN}",
                                   f"-len_control={LEN_CONTROL}", f"-artifact_prefix={findings}/"], stdout=f, stderr=subprocess.STDOUT)
        text = log.read_text()
        done = DONE.findall(text)
        print(f"{t.name}: {done[-1] if done else 'no Done line'} (log {log})")
        if proc.returncode != 0:
            failed += 1
            tail = "\n".join(text.splitlines()[-25:])
            print(f"{t.name}: FINDING (exit {proc.returncode}); failing input saved in {findings}/\n{tail}")
    return failed


def replay(target: Target, inputs, cc: str = "gcc", gen: Path | None = None) -> subprocess.CompletedProcess:
    """Run the target's replay build (cc with AddressSanitizer and UBSan; of the generated C in
    gen, default the target's) on the saved inputs."""
    exe = build(target, "replay", cc, gen)
    return subprocess.run([str(exe), *map(str, inputs)], capture_output=True, text=True)


def merge(target: Target, corpus: Path) -> int:
    """Merge the inputs found so far (build cache) into corpus/<target>, keeping only inputs that
    reach code edges the corpus does not (libFuzzer -merge=1 with hit counters off, so that the
    committed corpus stays small enough to replay in seconds). Returns the number of files in
    corpus/<target> after."""
    dest = corpus / target.name
    dest.mkdir(parents=True, exist_ok=True)
    subprocess.run([str(build(target, "fuzzer")), "-merge=1", "-use_counters=0", f"-max_len={MAX_LEN}",
                    str(dest), str(cache_dir("fuzz", "corpus", target.name))], check=True, capture_output=True)
    return sum(1 for _ in dest.iterdir())
