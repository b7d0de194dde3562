# roadgrade: every target creates ./.venv first if it is missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv test test-fast lint format typecheck demo serve evaluate bench map-assets clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

venv: $(STAMP)  ## create ./.venv with the project and its dev tools

test: $(STAMP)  ## the whole test suite (needs PostgreSQL/PostGIS, Redis, Chromium for the server tests)
	$(BIN)/pytest $(PYTEST_ARGS)

test-fast: $(STAMP)  ## only the tests that need no server
	$(BIN)/pytest -m "not postgis and not redis and not celery and not browser and not slow" $(PYTEST_ARGS)

lint: $(STAMP)  ## ruff lint + format check, import contracts
	$(BIN)/ruff check app workers tests bench
	$(BIN)/ruff format --check app workers tests bench
	$(BIN)/lint-imports

format: $(STAMP)
	$(BIN)/ruff format app workers tests bench
	$(BIN)/ruff check --fix app workers tests bench

typecheck: $(STAMP)  ## mypy on app/ and workers/
	$(BIN)/mypy app workers

demo: $(STAMP)  ## simulate a world, serve it on the embedded default, upload a fleet over HTTP
	$(BIN)/roadgrade demo

serve: $(STAMP)
	$(BIN)/roadgrade serve

evaluate: $(STAMP)  ## the paper's evaluation on held-out seeds, report in out/eval-paper/
	$(BIN)/roadgrade evaluate --scenario paper --seeds 21,22,23 --out out/eval-paper

bench: $(STAMP)  ## benchmarks under bench/
	$(BIN)/python bench/run_all.py

# MapLibre GL JS (BSD-3-Clause), pinned in web/package.json and web/package-lock.json, copied
# into the package's static folder with its licence; the page loads nothing from another host.
MAPLIBRE_DIST := web/node_modules/maplibre-gl/dist
STATIC := app/api/static

map-assets:  ## refresh the map page's MapLibre files from the npm registry (needs node/npm)
	cd web && npm ci --no-audit --no-fund --ignore-scripts
	for f in maplibre-gl.mjs maplibre-gl-worker.mjs; do \
		sed '/^\/\/# sourceMappingURL=/d' $(MAPLIBRE_DIST)/$$f > $(STATIC)/$$f; done
	cp $(MAPLIBRE_DIST)/maplibre-gl.css $(STATIC)/maplibre-gl.css
	cp web/node_modules/maplibre-gl/LICENSE.txt $(STATIC)/maplibre-gl-LICENSE.txt
	node -e 'console.log("maplibre-gl", require("./web/node_modules/maplibre-gl/package.json").version)' \
		> $(STATIC)/maplibre-gl-VERSION.txt

clean:
	rm -rf $(VENV) var out .pytest_cache .mypy_cache .ruff_cache
