# Two commands do everything on a fresh Debian machine as root: `make demo` and `make test`.
PY      := .venv/bin/python
OUT     ?= out/demo
MPIRUN  := mpirun --allow-run-as-root --oversubscribe

.PHONY: setup demo test test-quick bench clean

setup:
	@bash scripts/install.sh

demo: setup
	$(PY) -m fem_skin demo --out $(OUT)

test: setup
	$(PY) -m pytest -q -ra

test-quick: setup
	FEM_SKIN_QUICK=1 $(PY) -m pytest -q -ra -m "not heavy"

bench: setup
	$(PY) -m fem_skin bench --out out/bench

clean:
	rm -rf out .pytest_cache
