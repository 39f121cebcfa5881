# Two commands matter: `make demo` and `make test`. Both do all set-up themselves.
# Everything Python goes into a project-local virtualenv (.venv); nothing is installed
# system-wide except, where unavoidable, Debian packages (idempotent, see apt-deps).

SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
VPIP := $(VENV)/bin/pip
STAMP := $(VENV)/.deps-stamp
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: setup lint test test-rust test-python demo bench apt-deps clean

# Mesa's EGL software renderer for headless MuJoCo. Only installs what is missing.
apt-deps:
	@pkgs="libegl1 libgl1 libegl-mesa0 libgles2"; missing=""; \
	for p in $$pkgs; do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing; \
	fi

$(VENV)/bin/activate:
	$(PYTHON) -m venv $(VENV)

# The build tool is installed once; maturin then installs the package (editable, with its
# dev extras) and builds the Rust extension; cargo makes a rebuild a no-op when nothing changed.
$(STAMP): | $(VENV)/bin/activate
	$(VPIP) install -q --upgrade pip
	$(VPIP) install -q "maturin>=1.9,<2"
	touch $(STAMP)

# the optional extras are installed too, so that their tests run (the core works without them)
EXTRAS ?= dev,rosbag,coco,viewer,ray

setup: apt-deps $(STAMP)
	VIRTUAL_ENV=$(abspath $(VENV)) PATH=$(abspath $(VENV))/bin:$$PATH $(VENV)/bin/maturin develop --release -E $(EXTRAS) -q

# Formatting and lints, any finding fails: rustfmt, clippy (all targets, warnings are errors), ruff.
lint: setup
	cargo fmt --all --check
	cargo clippy --workspace --all-targets --quiet -- -D warnings
	$(VENV)/bin/ruff check sim tests benches

test-rust:
	cargo test --workspace --quiet

test-python: setup
	$(VPY) -m pytest -q tests

test: setup lint test-rust test-python

# The main job, small: the paper's protocol (quick preset) on synthetic plants; prints the
# sequential/random table of 3D-SORT vs MinkSORT (CE). Resumes from demo-out/ if present.
demo: setup
	$(VENV)/bin/minksort experiment --preset quick --out demo-out

bench: setup
	cargo bench --workspace
	for b in benches/bench_*.py; do $(VPY) $$b; done

clean:
	rm -rf target $(VENV)
