# The README's two commands: `make demo` and `make test`.
# Both create .venv/ on first use and install everything into it.

PYTHON ?= python3
VENV ?= .venv
VPY := $(VENV)/bin/python
SOURCES := $(shell find ehydraulic_control ehydraulic_sim config launch resource -type f \
             -not -path '*/__pycache__/*' 2>/dev/null) setup.py setup.cfg package.xml

# ROS traffic stays on this machine unless the user chose otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export AMENT_PREFIX_PATH := $(abspath $(VENV))
export NUMBA_CACHE_DIR ?= $(abspath $(VENV))/numba-cache

.PHONY: venv demo demo-can test lint bench mutants clean

venv: $(VENV)/.project-warm

$(VENV)/.deps-installed: requirements.txt
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -r requirements.txt
	touch $@

# A plain `pip install .` so that data_files (config/, launch/, the ament
# index marker) land under $(VENV)/share; redone whenever a source changes.
$(VENV)/.project-installed: $(VENV)/.deps-installed $(SOURCES)
	rm -rf build/lib build/bdist.*  # setuptools' in-tree build would bring back moved modules
	$(VPY) -m pip install --quiet --no-deps --force-reinstall .
	touch $@

# numba's kernels into its cache, from the installed copy (-P: not this tree), so that
# no node's first start waits for the compiler. `make test` does not need it: the tests
# run this tree, with a cache keyed by its sources (test/source_cache.py), which the ROS
# tests fill first.
$(VENV)/.project-warm: $(VENV)/.project-installed
	$(VPY) -P -m ehydraulic_control.tools.warm
	touch $@

demo: venv
	$(VENV)/bin/ehydraulic demo

# virtual_rig + can_bridge + controller + recorder over udp_multicast CAN, in a
# network namespace of its own (unshare -n) so that multicast stays on this machine
demo-can: venv
	$(VPY) -m ehydraulic_control.tools.can_demo

# the Foxglove WebSocket client the station's tests drive (npm, where the machine has it)
$(VENV)/.node-installed: test/foxglove/package.json $(VENV)/.deps-installed
	if command -v npm >/dev/null; then mkdir -p $(VENV)/node && \
		cp test/foxglove/package.json $(VENV)/node/ && \
		npm install --silent --no-audit --no-fund --prefix $(VENV)/node; fi
	touch $@

test: $(VENV)/.project-installed $(VENV)/.node-installed
	$(VENV)/bin/ruff check ehydraulic_control ehydraulic_sim test benchmarks launch docs
	$(VENV)/bin/lint-imports
	cd test && env -u NUMBA_CACHE_DIR ../$(VENV)/bin/python -m pytest -q

# mutation testing of the safety layer (cosmic-ray); writes docs/mutants.md
mutants: venv
	$(VPY) -m pip install --quiet cosmic-ray
	$(VPY) test/mutation/run.py

bench: venv
	$(VPY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info runs
