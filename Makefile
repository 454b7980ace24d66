# lasersurf: `make demo` (set up + simulated scan), `make test` (set up + tests), `make bench`.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.lasersurf-installed

.PHONY: setup demo test test-all bench clean

$(STAMP): pyproject.toml scripts/setup.sh
	bash scripts/setup.sh $(VENV) test,bench,cad
	touch $@

setup: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/lasersurf scan --simulate --config configs/ciclop-sim.toml -o out/demo --overwrite
	@echo "outputs in out/demo: session/ cloud.ply grid.npz surface.json surface.obj mesh.ply preview.png report.json"

test: $(STAMP)
	$(PY) -m pytest -q

test-all: $(STAMP)
	$(PY) -m pytest -q -m ""

bench: $(STAMP)
	$(PY) -m benchmarks

clean:
	rm -rf $(VENV) out .pytest_cache
