# Two commands do everything on a fresh Debian machine as root: `make demo` and `make test`.
PY      := .venv/bin/python
OUT     ?= out/demo
MPIRUN  := mpirun --allow-run-as-root --oversubscribe

.PHONY: setup demo test test-quick bench figures clean

setup:
	@bash scripts/install.sh

demo: setup
	$(PY) -m fem_skin demo --out $(OUT)

test: setup
	$(PY) -m pytest -q -ra

test-quick: setup
	FEM_SKIN_QUICK=1 $(PY) -m pytest -q -ra -m "not heavy"

bench: setup
	$(PY) -m fem_skin bench --large --out out/bench

# Every figure the README quotes, from the command that makes it, into $(FIGURES); then copied
# to docs/ with the date, machine and commit in docs/figures.md (studies/figures.py).
FIGURES ?= out/figures
figures: setup
	$(PY) -m fem_skin study models --out $(FIGURES)/models
	$(PY) -m fem_skin study accuracy --out $(FIGURES)/accuracy
	$(MPIRUN) -n 2 $(PY) -m fem_skin study contraction --out $(FIGURES)/contraction
	$(MPIRUN) -n 2 $(PY) -m fem_skin study fiber_fields --out $(FIGURES)/fibers
	$(PY) -m fem_skin study anchors --out $(FIGURES)/anchors
	$(PY) -m fem_skin study contact --out $(FIGURES)/contact
	$(PY) -m fem_skin study layering --out $(FIGURES)/layering
	$(PY) -m fem_skin bench --large --out $(FIGURES)/bench
	$(PY) -m fem_skin demo --out $(FIGURES)/demo
	$(PY) -m studies.figures $(FIGURES)

clean:
	rm -rf out .pytest_cache
