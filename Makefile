# quadmpc: the user's verbs. Every target sets up .venv on a fresh machine first.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
QUADMPC := $(VENV)/bin/quadmpc
STAMP := $(VENV)/.installed
SCENARIO ?= scenarios/p1_path.toml
CONTROLLER ?= c

.PHONY: setup design generate sil demo bench toolchain target report test clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,plots]'
	touch $(STAMP)

# Design only: results/design/design.json
design: setup
	$(QUADMPC) design --out results/design

# generated/: the float C of the default config, linear and generated/nmpc (pinned by generated/manifest.json)
generate: setup
	$(QUADMPC) generate

# One scenario in the loop: make sil SCENARIO=scenarios/t1_all.toml CONTROLLER=python
sil: generate
	$(QUADMPC) sil $(SCENARIO) --controller $(CONTROLLER) --out results/sil/$(basename $(notdir $(SCENARIO)))

# Design, generate, build, fly the reference scenarios with the generated C, print the table
demo: generate
	$(QUADMPC) demo

# Timing and instruction counts (callgrind needs valgrind, installed when missing); the peers
# (TinyMPC, acados) get their own virtual environments under build/peers on first use
bench: generate
	command -v valgrind >/dev/null || (apt-get update -qq && apt-get install -y -qq --no-install-recommends valgrind)
	$(PY) -m firmware_sim.bench_linear
	$(PY) -m firmware_sim.bench_nmpc
	$(PY) -m firmware_sim.bench_peers

# Cross toolchain and emulator from Debian (as root), when missing
toolchain: setup
	$(PY) -c 'from firmware_sim.pil import ensure_toolchain; ensure_toolchain()'

# The controller on a Cortex-M4F in QEMU: footprint, instructions per step and per iteration,
# the flight profile's worst case, PIL parity -> results/target.json
target: generate toolchain
	$(PY) -m firmware_sim.pil

# report/index.html: refreshes the benchmarks, flies its scenarios, draws its figures
report: bench target
	$(QUADMPC) report

test: setup
	$(PY) -m pytest -q

clean:
	rm -rf build results report
