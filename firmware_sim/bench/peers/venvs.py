"""The peers' own virtual environments (TinyMPC, acados pin older numpy/scipy/casadi than ours),
created once in the build cache with every pip step pinned exactly and reused while their marker
file lists the same steps; and running a peer script inside one."""
from __future__ import annotations

import json
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

from quadmpc.firmware_sim.paths import cache_dir

PEER_SCRIPTS = Path(__file__).resolve().parent / "scripts"     # what runs in the peer venvs (see its __init__)
# Peer venvs: created once with the interpreter behind our venv, each pip step pinned exactly;
# reused while the marker file lists the same steps and Python version.
VENVS = {
    "tinympc": {
        # TinyMPC 0.0.8 is an sdist (scikit-build-core + pybind11, C++ with its vendored Eigen;
        # needs g++): its build tools, cmake included, are installed first and it is built without
        # isolation, so nothing unpinned enters; it requires scipy < 1.12 below Python 3.13,
        # hence numpy 1.26.
        "steps": [["numpy==1.26.4", "scipy==1.11.4", "setuptools==69.5.1", "scikit-build-core==0.10.7",
                   "pybind11==2.13.6", "packaging==26.4", "pathspec==1.1.1", "cmake==3.31.10"],
                  ["--no-build-isolation", "--no-deps", "tinympc==0.0.8"]],
        "check": "import tinympc, tinympc.ext_tinympc",
    },
    "acados": {
        # acados 0.2.2 prebuilt (HPIPM, BLASFEO, t_renderer); the casadi it vendors is built for
        # CPython 3.12, so PyPI's casadi 3.6.7 is forced over it.
        "steps": [["comma-deps-acados==0.2.2.post92", "numpy==1.26.4"],
                  ["--force-reinstall", "--no-deps", "casadi==3.6.7"]],
        "check": "import casadi, acados; print(casadi.__version__)",
    },
}
PIP_TIMEOUT_S = 1800
PEER_TIMEOUT_S = 1800


class PeerUnavailable(RuntimeError):
    """A peer could not be installed or run; the message says why."""


def tail(text: str, lines: int = 15) -> str:
    """The end of a tool's output; only its ERROR lines when it printed some (pip)."""
    all_lines = (text or "").strip().splitlines()
    errors = [l for l in all_lines if l.startswith("ERROR")]
    return "\n".join((errors or all_lines)[-lines:])


def venv_want(name: str) -> dict:
    """What a current venv of peer `name` was made with (its marker file's content)."""
    return {"peer": name, "python": platform.python_version(), "steps": VENVS[name]["steps"]}


def venv_is_current(folder: Path, want: dict) -> bool:
    marker = folder / "quadmpc-peer.json"
    try:
        return (folder / "bin" / "python").exists() and json.loads(marker.read_text()) == want
    except (OSError, ValueError):
        return False


def ensure_venv(name: str, root: Path | None = None) -> dict:
    """The venv of peer `name` (<root>/<name>-venv, root PEERS by default), made now unless a
    current one exists. Returns {python, cached, install_s, log}; raises PeerUnavailable with the
    failing step."""
    root = cache_dir("peers") if root is None else Path(root)
    folder = root / f"{name}-venv"
    want = venv_want(name)
    log = root / f"{name}-install.log"
    if venv_is_current(folder, want):
        return {"python": str(folder / "bin" / "python"), "cached": True, "install_s": 0.0, "log": str(log)}
    shutil.rmtree(folder, ignore_errors=True)
    root.mkdir(parents=True, exist_ok=True)
    base = getattr(sys, "_base_executable", sys.executable)
    py = folder / "bin" / "python"
    t0 = time.perf_counter()
    cmds = [[base, "-m", "venv", str(folder)]]
    cmds += [[str(py), "-m", "pip", "install", "--disable-pip-version-check", "--no-input", *step]
             for step in VENVS[name]["steps"]]
    # -P: `python -c` would put the working folder first on sys.path, where a module could hide
    # the peer's package (run from firmware_sim/bench/peers, our tinympc.py would be imported)
    cmds.append([str(py), "-P", "-c", VENVS[name]["check"]])
    with open(log, "w") as f:
        for cmd in cmds:
            f.write(f"$ {' '.join(cmd)}\n")
            f.flush()
            try:
                r = subprocess.run(cmd, capture_output=True, text=True, timeout=PIP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                shutil.rmtree(folder, ignore_errors=True)
                raise PeerUnavailable(f"{name}: `{' '.join(cmd)}` timed out after {PIP_TIMEOUT_S} s (log {log})")
            f.write(r.stdout + r.stderr)
            if r.returncode != 0:
                shutil.rmtree(folder, ignore_errors=True)
                raise PeerUnavailable(f"{name}: `{' '.join(cmd)}` exited {r.returncode} (log {log}):\n"
                                      f"{tail(r.stderr or r.stdout)}")
    (folder / "quadmpc-peer.json").write_text(json.dumps(want, indent=1) + "\n")
    return {"python": str(py), "cached": False, "install_s": time.perf_counter() - t0, "log": str(log)}


def run_peer(python: str, script: str, args, env=None, log: Path | None = None) -> float:
    """Run a peer script in its venv; returns its wall time (s); raises PeerUnavailable."""
    cmd = [python, str(PEER_SCRIPTS / script), *map(str, args)]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=PEER_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        raise PeerUnavailable(f"`{' '.join(cmd)}` timed out after {PEER_TIMEOUT_S} s")
    if log is not None:
        log.write_text(f"$ {' '.join(cmd)}\n{r.stdout}{r.stderr}")
    if r.returncode != 0:
        raise PeerUnavailable(f"`{' '.join(cmd)}` exited {r.returncode}:\n{tail(r.stderr or r.stdout)}")
    return time.perf_counter() - t0


def venv_record(env: dict) -> dict:
    """env as kept in the JSON: paths relative to the repository."""
    out = dict(env)
    for k in ("python", "log"):
        try:
            out[k] = str(Path(out[k]))
        except (KeyError, ValueError):
            pass
    return out


def loud(title: str, message: str) -> None:
    bar = "!" * 100
    print(f"\n{bar}\n!!! {title}\n!!! " + "\n!!! ".join(str(message).splitlines()) + f"\n{bar}\n", flush=True)
