# The two commands of the README: `make demo` and `make test`. Both set up what they need.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
CARGO_FLAGS := --release --locked
AGENT := target/release/agent
# Debian packages needed at run time: headless EGL rendering for MuJoCo, a TTF font for the plots,
# iproute2 (the many-hosts test puts router, env and agent in network namespaces), openssl (TLS test certificates).
APT_PACKAGES := libegl1 libgl1 libgles2 libglvnd0 fonts-dejavu-core iproute2 openssl

.PHONY: demo test setup apt venv build build-agent lint test-rust test-python bench clean

# The demo builds only the binary it runs, while it records its demonstrations (scripts/demo.sh);
# the test binaries are `make test`'s (same profile, so the demo's compiled dependencies are reused).
demo: apt venv
	bash scripts/demo.sh

test: setup lint test-rust test-python

setup: apt venv build

apt:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq $$missing; \
	fi

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	touch $@

build:
	cargo build $(CARGO_FLAGS) --all-targets

build-agent:
	cargo build $(CARGO_FLAGS) --bin agent

lint: venv
	cargo fmt --all --check
	cargo clippy $(CARGO_FLAGS) --all-targets -- -D warnings
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test-rust: build venv
	cargo test $(CARGO_FLAGS)

# pytest exits 5 when it collects no tests; make treats that as the failure it is.
test-python: venv build
	AGENT_BIN=$(AGENT) $(VENV)/bin/pytest -q

bench: apt venv build-agent
	$(PY) -m envserver bench step --agent $(AGENT) --markdown

clean:
	cargo clean
	rm -rf $(VENV)
