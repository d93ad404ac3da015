# Two commands for a newcomer (only Python >= 3.11 and the package index needed):
#   make demo   set up .venv and run the main job: emulated vehicles + daemons encircling a target
#   make test   set up .venv and run the test suite
ifndef PYTHON
PYTHON := $(shell for p in python3.13 python3.12 python3.11 python3; do \
	command -v $$p >/dev/null 2>&1 && $$p -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null && { echo $$p; break; }; done)
endif
VENV ?= .venv
BIN := $(VENV)/bin
OUT ?= out
export OPENBLAS_NUM_THREADS := 1
export MPLBACKEND := Agg

.PHONY: demo simulate test sitl bench units systemd-test typecheck config-reference docs setup clean

setup: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	@test -n "$(PYTHON)" || { echo "error: need Python >= 3.11 on PATH (python3.11, python3.12, ...)" >&2; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,lab]'
	@# MAVProxy, the ground station of tests/integration/test_ground_station.py, without its GUI modules'
	@# requirements (vtk, opencv, ~1 GB): headless it imports none of them (pymavlink, pyserial come above)
	$(BIN)/python -m pip install --quiet --no-deps 'MAVProxy==1.8.75'
	@touch $@

demo: setup
	$(BIN)/companion swarm configs/scenarios/case2.yaml --speedup 4 --plot $(OUT)/case2.png --csv $(OUT)/case2.csv

simulate: setup
	$(BIN)/companion simulate configs/scenarios/case2.yaml --plot $(OUT)/case2-sim.png --csv $(OUT)/case2-sim.csv

# Three workers: the team runs (three vehicles and three daemons each, xdist_group "team") go one after
# another on one (loadgroup queues that group, the largest, first), everything else on the other two.
test: setup
	$(BIN)/python -m pytest -n 3 --dist loadgroup -m "not sitl and not systemd_boot"

# The real autopilots (ArduCopter SITL, PX4 SIH from ../shared/autopilots), each test in a network
# namespace of its own; skipped, saying why, where the SITLs or namespaces are missing.
sitl: setup
	$(BIN)/python -m pytest -m sitl -v

# systemd-analyze verify on both units; the exposure figure of companion@.service (target <= 2.5)
units: setup
	$(BIN)/python -m tests.systemd_units

# The flight install under a real systemd: a debootstrapped Debian 12 (cached in .cache/systemd-boot,
# or $COMPANION_SYSTEMD_CACHE) gets this checkout by the README's install steps and is booted with
# systemd-nspawn: READY/STATUS, the vehicle encircling, the daemon's confinement, the exposure figure,
# the watchdog restarting a stalled daemon, a clean stop that leaves the vehicle holding. About 2.5 min
# (1.5 with the root cached). Needs root, debootstrap and systemd-nspawn (apt-get install debootstrap
# systemd-container); skipped, saying why, without them.
systemd-test: setup
	$(BIN)/python -m pytest -m systemd_boot -v -s tests/integration/test_systemd_boot.py

# mypy over companion/ and sim_vehicle/ (settings: [tool.mypy] in pyproject.toml)
typecheck: setup
	$(BIN)/python -m pip install --quiet -e '.[typecheck]'
	$(BIN)/python -m mypy

# The documentation site (mkdocs.yml, docs/) into out/site; --strict: a broken link or anchor fails
docs: setup
	$(BIN)/python -m pip install --quiet -e '.[docs]'
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

# docs/configuration-reference.md from the config dataclasses (tests/test_config_reference.py fails when it is stale)
config-reference: setup
	$(BIN)/python scripts/config_reference.py

bench: setup
	$(BIN)/python benchmarks/control_step.py
	$(BIN)/python benchmarks/simulate.py
	$(BIN)/python benchmarks/forming_up.py

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis .cache
