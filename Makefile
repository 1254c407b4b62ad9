# quadmpc: the user's verbs, each a thin call of a `quadmpc` command. Every target sets up .venv on
# a fresh machine first; builds go to ./build (the quadmpc build cache, QUADMPC_CACHE).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
QUADMPC := $(VENV)/bin/quadmpc
STAMP := $(VENV)/.installed
SCENARIO ?= p1_path
CONTROLLER ?= c
export QUADMPC_CACHE := $(CURDIR)/build

.PHONY: setup design generate sil demo campaign bench toolchain target fuzz report test test-fast mutate clean

setup: $(STAMP)

# The package (editable) with the exact tool versions that reproduce generated/manifest.json.
$(STAMP): pyproject.toml codegen/constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c codegen/constraints.txt -e '.[test,plots]'
	touch $(STAMP)

# Design only: results/design/design.json
design: setup
	$(QUADMPC) design --out results/design

# generated/: the float C of the default config, linear and generated/nmpc (pinned by generated/manifest.json)
generate: setup
	$(QUADMPC) generate

# One scenario in the loop: make sil SCENARIO=t1_all CONTROLLER=python
sil: generate
	$(QUADMPC) sil $(SCENARIO) --controller $(CONTROLLER) --out results/sil/$(basename $(notdir $(SCENARIO)))

# Design, generate, build, fly the reference scenarios with the generated C, print the table
demo: generate
	$(QUADMPC) demo

# The Monte-Carlo campaigns of SPEC §7 (campaigns/*.toml, 1000 runs each, on every core) into
# results/campaigns/NAME, then their table; a subset: make campaign CAMPAIGNS="t1_nominal_c t1_gust_c";
# a quicker look at the first runs of each: make campaign RUNS=200
CAMPAIGNS ?= $(sort $(basename $(notdir $(wildcard campaigns/*.toml))))
campaign: generate
	for c in $(strip $(CAMPAIGNS)); do $(QUADMPC) campaign $$c --out results/campaigns/$$c $(if $(RUNS),--runs $(RUNS)) || exit 1; done
	$(QUADMPC) campaign-table

# Timing and instruction counts (callgrind needs valgrind: installed from Debian when missing, as
# root); the peers (TinyMPC, acados) get their own virtual environments in the build cache
bench: generate
	command -v valgrind >/dev/null || (apt-get update -qq && apt-get install -y -qq --no-install-recommends valgrind)
	$(QUADMPC) bench

# Cross toolchain and emulator from Debian (gcc-arm-none-eabi, newlib, qemu-system-arm; as root)
toolchain: setup
	$(QUADMPC) toolchain

# The controller on a Cortex-M4F in QEMU: footprint, instructions per step and per iteration,
# the flight profile's worst case, PIL parity -> results/target.json
target: generate toolchain
	$(QUADMPC) target

# libFuzzer with AddressSanitizer and UBSan on the generated C (linear per QP backend and real type,
# NMPC rti): FUZZ_SECONDS in all, plus the builds; exits non-zero on a finding. clang and its
# runtimes and cppcheck are installed from Debian when missing (as root).
FUZZ_SECONDS ?= 300
fuzz: setup
	$(QUADMPC) fuzz --seconds $(FUZZ_SECONDS) --corpus tests/fuzz_corpus

# report/index.html: refreshes the benchmarks and the target, flies its scenarios, draws its figures
report: bench target
	$(QUADMPC) report

# Everything, the target and peer tests included (their tools are installed first).
test: setup toolchain
	$(PY) -m pytest -q

# The fast loop while editing: no target, no peers.
test-fast: setup
	$(PY) -m pytest -q -m "not target and not peers"

# Mutation testing: C template mutants and cosmic-ray (installed here, the [mutate] extra) over the
# design's safety-relevant code, each on a temporary copy of the tree; prints the score and the
# survivors, writes results/mutation.json. MUTANTS=c or MUTANTS=python runs one half (written to
# results/mutation_subset.json, so the whole run's record stays).
MUTANTS ?= c,python
mutate: setup
	$(PY) -m pip install --quiet -c codegen/constraints.txt -e '.[test,plots,mutate]'
	$(QUADMPC) mutate --parts $(MUTANTS)

clean:
	rm -rf build results report
