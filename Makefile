# The two commands of the README: `make demo` (the main job) and `make test` (the test suite).
# Both set up everything they need on a fresh Debian machine with Python 3.11.
PY ?= python3.11
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
DEBS := libusb-1.0-0 libfreenect0.5

.PHONY: demo test bench setup debs clean synergies proposals bench-env certs

setup: debs $(STAMP)

# Debian packages: libusb for open3d, libfreenect0.5 for the Kinect driver (and its fakenect replay library).
debs:
	@missing=""; for p in $(DEBS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(STAMP): pyproject.toml
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY)"; exit 1; }
	$(PY) -m venv $(VENV)
	$(VPY) -m pip install -q --upgrade pip
	$(VPY) -m pip install -q -e ".[test]"
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/teleop demo

test: setup
	$(VPY) -m pytest -q

bench: setup
	@for b in benchmarks/[!_]*.py; do echo "# $$b" >&2; $(VPY) $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache

# The shipped default synergy basis, refitted from the project's grasp corpus (repeatable).
synergies: setup
	$(VENV)/bin/teleop synergies fit corpus --out tracker/data/synergies_default.npz --plot out/synergies/corpus

# The shipped table of initial poses (tracker.fit.proposals), rebuilt from renders of the model (repeatable).
proposals: setup
	$(VPY) -m tracker.sim.proposal_table --out tracker/data/init_proposals.npz

# The benchmark-only environment of the retargeting peer (dex-retargeting imports torch at run time
# without declaring it; torch==2.13.0 is a CPU build). Never part of the product's or the tests'.
bench-env:
	$(PY) -m venv .venv-bench
	.venv-bench/bin/python -m pip install -q --upgrade pip
	.venv-bench/bin/python -m pip install -q torch==2.13.0 dex-retargeting six

# Test certificates for the secure bus example (configs/bus/secure.yaml): a CA, robot, pipeline, operator.
certs:
	bash scripts/make-test-certs.sh certs robot pipeline operator
