# Set-up and main entry points. `make run` and `make test` work on a fresh machine
# with Python 3.11, gcc and make.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test bench lint clean browser

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	$(BIN)/python -m hydraulic_ftc.warmup  # compile the kernels once, not in the first run
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/hftc campaign --out results/campaign

# headless Chromium for the panel's browser tests (Debian's package; Playwright never
# downloads a browser here)
browser:
	@test -x /usr/bin/chromium || (apt-get update && apt-get install -y chromium)

test: $(STAMP) browser
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/bench_simulator.py

lint: $(STAMP)
	$(BIN)/ruff check src tests bench

clean:
	rm -rf $(VENV) results build src/*.egg-info
