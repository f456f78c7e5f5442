# Wingbeat: every target sets up what it needs (.venv with the package and its extras; cluster: Ray, so that
# make test runs the fleet re-analysis on a local Ray instance).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: run test bench lint setup clean fuzz soak openapi

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev,bench,cluster]'
	touch $(STAMP)

setup: $(STAMP)


# The dashboard: npm ci when the lock changes, vite build when a source changes (dist/index.html is the stamp).
FRONTEND_SRC := $(wildcard frontend/src/*.ts frontend/src/*.css) frontend/index.html frontend/vite.config.ts \
	frontend/tsconfig.json frontend/package.json frontend/openapi.json
frontend/node_modules/.package-lock.json: frontend/package-lock.json
	cd frontend && npm ci --no-audit --no-fund
frontend/dist/index.html: frontend/node_modules/.package-lock.json $(FRONTEND_SRC)
	cd frontend && npm run build

# The API document the dashboard's types are generated from (npm run build: src/generated/api.ts), after a
# change of a route or of backend/api/schemas.py; tests/backend/test_openapi_types.py fails until it is run.
openapi: $(STAMP) frontend/node_modules/.package-lock.json
	$(PY) -m backend.openapi -o frontend/openapi.json
	cd frontend && npm run gen:api

# The ground station with the built-in simulated flapping-wing vehicle (dashboard on 127.0.0.1:8000).
run: $(STAMP) frontend/dist/index.html
	$(VENV)/bin/wingbeat demo

# Browser tests drive Debian's chromium (installed here when missing; never a Playwright browser download).
test: $(STAMP) frontend/dist/index.html
	@if [ ! -x /usr/bin/chromium ]; then \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y chromium; \
	fi
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m bench

# The long fuzz campaign (hypothesis profile wingbeat-long: 50x the examples of make test's, randomly seeded).
fuzz: $(STAMP)
	WINGBEAT_FUZZ=long $(PY) -m pytest -q -m fuzz tests/fuzz

# The demo for SOAK_MINUTES minutes with WebSocket and REST clients: server RSS and lag over time (table, PNG).
SOAK_MINUTES ?= 10
soak: $(STAMP)
	SOAK_MINUTES=$(SOAK_MINUTES) $(PY) -m bench soak

lint: $(STAMP)
	$(VENV)/bin/ruff check backend estimators tests bench

clean:
	rm -rf $(VENV) .pytest_cache
