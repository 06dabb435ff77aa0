# facecast: `make demo` starts the demo server, `make test` runs the whole suite.
# Both install what they need first (a .venv in the repo, npm packages, system packages).

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
WEB := client/web
APT_PACKAGES := chromium redis-server ffmpeg xvfb
HOST ?= 127.0.0.1
PORT ?= 8765

.PHONY: install demo test lint typecheck pytest system-packages clean bench wheel

install: $(VENV)/.installed $(WEB)/node_modules/.installed

$(VENV)/.installed: pyproject.toml requirements.lock requirements-vision.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade "pip>=24,<27"
	$(BIN)/pip install --quiet -r requirements.lock
	$(BIN)/pip install --quiet --no-deps -r requirements-vision.lock
	$(BIN)/pip install --quiet --no-deps -e .
	touch $@

$(WEB)/node_modules/.installed: $(WEB)/package.json $(WEB)/package-lock.json
	cd $(WEB) && npm ci --no-audit --no-fund
	touch $@

# facecast's wheel in dist/, carrying the web page and the npm files it loads (Docker's builder
# runs this; `pip install dist/facecast-*.whl[server]` needs no checkout afterwards).
wheel: $(WEB)/node_modules/.installed
	$(PYTHON) -m pip wheel --quiet --no-deps --wheel-dir dist .

# Chromium (browser tests), redis-server (scale-out tests), ffmpeg (fake camera video),
# xvfb (the Python viewer's window). Installed only when missing; needs root.
system-packages:
	@missing=""; \
	for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing system packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	  else \
	    echo "warning: not root, cannot install$$missing; tests that need them will skip"; \
	  fi; \
	fi

demo: install
	$(BIN)/facecast serve --host $(HOST) --port $(PORT)

lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check protocol server client tests

typecheck: install
	$(BIN)/mypy

pytest: install system-packages
	$(BIN)/python -m pytest -q -ra

test: install system-packages
	$(BIN)/ruff check .
	$(BIN)/mypy
	cd $(WEB) && node --test test/
	$(BIN)/python -m pytest -q -ra

bench: install
	$(BIN)/facecast bench all --json bench-results.json

clean:
	rm -rf $(VENV) $(WEB)/node_modules .facecast-cache dist
