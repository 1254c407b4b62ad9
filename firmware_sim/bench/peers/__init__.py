"""The peer benchmarks (`quadmpc bench --parts peers`): venvs, daqp, tinympc, acados, checks, run (main).

Each `scripts/*_peer.py` runs as a script INSIDE its peer's own virtual environment (the build
cache's peers/), reads the problem description that the benchmark wrote (JSON) and writes its
answers back (JSON).
They import only the standard library, numpy and the peer's own package, never quadmpc, so that
they run in a venv that holds nothing of ours; the peer package is imported lazily, so the main
venv (and tests) can import their pure functions.
"""
