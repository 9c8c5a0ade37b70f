# One-command set-up: Debian packages for headless rendering, a .venv, the package.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
export MUJOCO_GL ?= egl
# The commit speed.json measures the current code against: the last one before issue 60's work.
SPEED_BASELINE ?= 926d02b
APT_PKGS := libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libosmesa6 libusb-1.0-0

.PHONY: setup demo demo-workcell test test-slow bench results clean

# constraints.txt pins every dependency to the versions the results were measured with: trial
# outcomes are chaotic in the numerics, and a fresh install would otherwise take the newest
# numpy, scipy or OMPL.
$(VENV)/.installed: pyproject.toml constraints.txt
	@missing=""; for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; fi
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -c constraints.txt -e ".[dev,ray]"
	touch $@

setup: $(VENV)/.installed

# The main job: one full insertion trial (Algorithm 1) of the large circle, video and JSON in out/.
DEMO_TRACKER ?= learned
DEMO_SEED ?= 1
demo: setup
	mkdir -p out
	$(VENV)/bin/tightfit run --object large_circle --seed $(DEMO_SEED) --tracker $(DEMO_TRACKER) \
	  --video out/demo.mp4 --json | tee out/demo.json

# The workcell alone: grasp, lift and in-hand rotation with a scripted arm (no controller).
demo-workcell: setup
	$(VENV)/bin/tightfit demo --out out/workcell_demo.mp4

test: setup
	$(PY) -m pytest -q

test-slow: setup
	$(PY) -m pytest -q -m slow

bench: setup
	$(PY) benchmarks/workcell.py

# Every canonical result file at the current commit, one after another (about 1.5 h on 2 cores;
# the insertion benchmark resumes where it stopped), then the README's table and docs/results.md.
results: setup
	$(PY) benchmarks/workcell.py
	$(PY) benchmarks/handmodel.py
	$(PY) benchmarks/tracker.py
	$(PY) benchmarks/insertion.py --trackers oracle,learned
	$(PY) benchmarks/sweep_scaling.py
	$(PY) benchmarks/speed.py --baseline $(SPEED_BASELINE)
	$(PY) benchmarks/report.py

clean:
	rm -rf $(VENV) build src/*.egg-info
