# Two commands from a fresh clone (see README):
#   make demo   set up, then run the outage experiment on the embedded bag (bags/sim_urban)
#   make test   set up, then run the whole test suite
# On a machine with ROS 2 Jazzy sourced (ROS_DISTRO set), the venv sees the system ROS
# packages and the PyPI ROS wheels are not installed.

VENV ?= .venv
PYTHON ?= python3
PY := $(VENV)/bin/python
REPORT ?= out/report
ROS_WHEELS := ros-jazzy-rclpy[fastrtps] ros-jazzy-common-interfaces

# constraints.txt pins every package of the venv to the versions the suite was last run with,
# so a fresh machine installs what was tested (setup.py and package.xml hold the minimums).
# With ROS sourced, the system's numpy, scipy, ... are the tested ones: no pins.
ifdef ROS_DISTRO
VENV_FLAGS := --system-site-packages
ROS_INSTALL := true
PIN :=
else
VENV_FLAGS :=
PIN := -c constraints.txt
ROS_INSTALL := $(PY) -m pip install -q $(PIN) $(ROS_WHEELS)
endif

.PHONY: demo test test-fast lint venv clean kingston test-py312 bench constraints

$(VENV)/.installed: setup.py package.xml constraints.txt
	rm -rf $(VENV)
	$(PYTHON) -m venv $(VENV_FLAGS) $(VENV)
	$(PY) -m pip install -q $(PIN) --upgrade pip
	$(ROS_INSTALL)
	$(PY) -m pip install -q $(PIN) -e '.[test]'
	touch $@

# Re-pin after a deliberate upgrade (then run make test): the venv's packages, as installed.
constraints: venv
	$(PY) -m pip freeze --all --exclude-editable > constraints.txt

venv: $(VENV)/.installed

demo: venv
	mkdir -p $(dir $(REPORT))
	$(VENV)/bin/riss_kfpci_evaluate bags/sim_urban --durations 60 120 --count 4 --report $(REPORT)

test: venv
	$(PY) -m pytest -ra

# Core, io and CLI tests without DDS (the ros marker) and without the slow ones: about a minute.
test-fast: venv
	$(PY) -m pytest -q -m "not ros and not slow"

# ruff (pyflakes, pycodestyle, import order, pydocstyle, quotes) on everything, mypy on core and
# io; settings in pyproject.toml.
lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

clean:
	rm -rf $(VENV) out build install log *.egg-info

# The paper's experiment on the real Kingston drive (../shared dataset; bags built into out/,
# never committed): DR, KF and KF-PCI (closed_loop and paper models) with the unmodified and the
# ADI gyro, with the shipped defaults (PROFILES=1: the hand-made profiles of riss_kfpci/params/).
KINGSTON ?= ../shared/datasets/navinst-kingston-2008-06-23
METHODS ?= dr kf kfpci
PROFILES ?=

out/kingston_%/metadata.yaml: | venv
	@mkdir -p out
	rm -rf out/kingston_$*
	$(VENV)/bin/riss_kfpci_import_navinst $(KINGSTON) out/kingston_$* --gyro-errors $* --seed 0

kingston: out/kingston_none/metadata.yaml out/kingston_adi/metadata.yaml
	set -e; for gyro in none adi; do \
	  params=; [ -n "$(PROFILES)" ] && params="--params riss_kfpci/params/kingston_$$( [ $$gyro = none ] && echo hg1700 || echo adi ).yaml"; \
	  for model in closed_loop paper; do \
	    rm -rf out/kingston_$${gyro}_$$model; \
	    $(VENV)/bin/riss_kfpci_evaluate out/kingston_$$gyro $$params \
	      --error-model $$model --methods $(METHODS) --report out/kingston_$${gyro}_$$model -q \
	      > out/kingston_$${gyro}_$$model.txt; \
	    cat out/kingston_$${gyro}_$$model.txt; \
	  done; \
	done

# The performance benchmarks (issue 5; printed figures, no asserts) on the 1 h Kingston bag
# (imported into out/kingston_none if missing), about 15 minutes: engine step, PCI fit, offline
# replay against the I/O floor, memory over two laps, node CPU against a bare subscriber, node
# latency while PCI trains. Same-session figures: compare ratios, the machine is shared.
BENCH_BAG := out/kingston_none

bench: venv $(BENCH_BAG)/metadata.yaml
	set -e; export KINGSTON_BAG=$(BENCH_BAG) PYTHONPATH=.; \
	for script in bench_engine bench_pci bench_replay bench_memory; do \
	  echo "== benchmarks/$$script.py"; $(PY) benchmarks/$$script.py; echo; \
	done; \
	echo "== benchmarks/bench_engine.py --drive sim100"; \
	$(PY) benchmarks/bench_engine.py --drive sim100 --no-parts --idle-ms 0; echo; \
	echo "== benchmarks/bench_node_cpu.py"; $(PY) benchmarks/bench_node_cpu.py; echo; \
	echo "== benchmarks/bench_node_latency.py"; $(PY) benchmarks/bench_node_latency.py; \
	$(PY) benchmarks/bench_node_latency.py --gil

# The same core, io and CLI tests under Python 3.12 (ROS 2 Jazzy's Python on Ubuntu 24.04), in a
# second venv; skipped with a note where no python3.12 is found.
PYTHON312 ?= $(shell for p in $$(ls -d $$(pyenv root 2>/dev/null)/versions/3.12*/bin/python3.12 2>/dev/null) $$(command -v python3.12); do "$$p" --version >/dev/null 2>&1 && echo "$$p" && break; done)
VENV312 ?= .venv312

$(VENV312)/.installed: setup.py package.xml constraints.txt
	rm -rf $(VENV312)
	$(PYTHON312) -m venv $(VENV312)
	$(VENV312)/bin/python -m pip install -q -c constraints.txt --upgrade pip
	$(VENV312)/bin/python -m pip install -q -c constraints.txt $(ROS_WHEELS)
	$(VENV312)/bin/python -m pip install -q -c constraints.txt -e '.[test]'
	touch $@

test-py312:
	@if [ -z "$(PYTHON312)" ]; then echo "test-py312: no python3.12 found, skipped"; else \
	  $(MAKE) $(VENV312)/.installed && \
	  $(VENV312)/bin/python -m pytest -q -m "not slow" --ignore=test/ros test/core test/io test/test_cli_evaluate.py; fi
