# The two commands of the README. Both set everything up first (tools/setup.sh, idempotent).
#   make demo   run the shipped default scenario afresh, results in results/demo/ (replaced)
#   make test   run the whole test suite
DEMO ?= demos/dem_triaxial_multiscale.toml
OUT  ?= results/demo
PY    = .venv/bin/python

.PHONY: setup demo test bench
setup:
	@bash tools/setup.sh

demo: setup
	rm -rf $(OUT)
	$(PY) -m multiscale run $(DEMO) --out $(OUT)

test: setup
	$(PY) -m pytest -q -ra tests

bench: setup
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done
