# Every target sets up what it needs, so a fresh checkout needs only `make run` or `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
VIEWER_STAMP := viewer/node_modules/.installed
# `make run PORT=8123 HOST=0.0.0.0`; MOTIONSPLICE_HOST / MOTIONSPLICE_PORT in the environment work too.
HOST ?= $(or $(MOTIONSPLICE_HOST),127.0.0.1)
PORT ?= $(or $(MOTIONSPLICE_PORT),8000)

.PHONY: setup browser run test lint bench soak openapi clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# three.js for the viewer page, pinned by viewer/package-lock.json.
$(VIEWER_STAMP): viewer/package-lock.json
	cd viewer && npm ci --no-audit --no-fund --loglevel=error
	touch $(VIEWER_STAMP)

setup: $(STAMP) $(VIEWER_STAMP)

# Debian's Chromium for the viewer's browser tests (Playwright drives it; no browser download).
browser:
	@command -v chromium >/dev/null 2>&1 || { \
	  echo "installing Debian chromium for the browser tests"; \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }

# serve's own failures are one line that says it all (port in use, a database that did not
# load); make then adds its usual `make: *** [...] Error N` and exits 2, as for any recipe.
run: setup
	$(BIN)/motionsplice serve --host $(HOST) --port $(PORT)

test: setup browser
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

openapi: setup
	$(BIN)/python -m motionsplice.server.export_openapi openapi/openapi.json

# Every benchmark the README reports, plus its picture (bench/viewer_picture.py needs `browser`).
bench: setup browser
	$(BIN)/python bench/bvh_fk.py
	$(BIN)/python bench/realism.py
	$(BIN)/python bench/builtin_build.py
	$(BIN)/python bench/builtin_preview.py
	$(BIN)/python bench/side_by_side.py
	$(BIN)/python bench/splicer.py
	$(BIN)/python bench/quat_average.py
	$(BIN)/python bench/startup.py --no-builtin
	$(BIN)/python bench/ipb.py
	$(BIN)/python bench/layered.py
	$(BIN)/python bench/naturalness.py
	$(BIN)/python bench/service.py
	$(BIN)/python bench/load.py
	$(BIN)/python bench/abuse.py --seconds 8
	$(BIN)/python bench/stream_memory.py --n 48
	$(BIN)/python bench/viewer_picture.py

soak: setup
	$(BIN)/python bench/soak.py

clean:
	rm -rf $(VENV) viewer/node_modules
