"""`quadmpc bench --parts linear` (part of `make bench`) runs end to end and records what it measured.

Timing is not asserted (it depends on the machine's load); the test pins that the benchmark runs,
replays every controller over the same P1 states and writes the settings it ran with.
"""
import json
import os
import subprocess
import sys

from quadmpc.codegen.config import AXES, load_config


def test_bench_linear_writes_its_results(tmp_path):
    # a subprocess: the benchmark pins its process to one core, which must not pin the test session
    done = subprocess.run([sys.executable, "-m", "quadmpc", "bench", "--parts", "linear"], cwd=tmp_path,
                          env=dict(os.environ), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    r = json.loads((tmp_path / "results" / "bench_linear.json").read_text())
    cfg = load_config()
    assert r["scenario"] == "p1_path" and r["steps"] == 200
    assert {a: r["osqp"][a]["max_iter"] for a in AXES} == {a: cfg.axes[a].max_iter for a in AXES}
    assert r["osqp"]["x"]["rho"] == cfg.osqp.rho
