# Two commands do everything on a fresh Debian machine as root: `make demo` and `make test`.
PY      := .venv/bin/python
OUT     ?= out/demo
MPIRUN  := mpirun --allow-run-as-root --oversubscribe

.PHONY: setup demo test test-quick test-simd fuzz bench figures clean

setup:
	@bash scripts/install.sh

demo: setup
	$(PY) -m fem_skin demo --out $(OUT)

test: setup
	$(PY) -m pytest -q -ra

test-quick: setup
	FEM_SKIN_QUICK=1 $(PY) -m pytest -q -ra -m "not heavy"

# The bad-input sweep of the suite (tests/run/test_fuzz.py) plus FUZZ_PAIRS random pairs of
# mutations (FUZZ_SEED picks them): every malformed scene ends with exit 2 and one line.
FUZZ_PAIRS ?= 2000
FUZZ_SEED  ?= 0
fuzz: setup
	FEM_SKIN_FUZZ_PAIRS=$(FUZZ_PAIRS) FUZZ_SEED=$(FUZZ_SEED) $(PY) -m pytest -q -ra tests/run/test_fuzz.py

# The geometry tests again with numpy's SIMD kernels off (every dispatched feature this CPU has,
# scripts/simd_features.py): a second round-off path on the same machine. CI runs it after `test`.
GEOMETRY_TESTS := tests/trimesh tests/meshes tests/sliding/test_anchor_updates.py tests/sliding/test_skin_kernels.py
test-simd: setup
	@features="$$($(PY) scripts/simd_features.py)" && \
	  export NPY_DISABLE_CPU_FEATURES="$$features" && \
	  $(PY) scripts/simd_features.py --check && $(PY) -m pytest -q -ra $(GEOMETRY_TESTS)

# The tet rows BENCH_REPEAT rounds in turn, each row's fastest kept (README "Benchmarks").
BENCH_REPEAT ?= 2
bench: setup
	$(PY) -m fem_skin bench --large --repeat $(BENCH_REPEAT) --out out/bench

# Every figure the README quotes, from the command that makes it, into $(FIGURES): each study of
# studies/registry.py on its ranks into $(FIGURES)/NAME, the bench and the demo; then copied to
# docs/ with the date, machine and commit in docs/figures.md (studies/figures.py).
FIGURES ?= out/figures
figures: setup
	@set -e; studies=$$($(PY) -m studies.registry); for study in $$studies; do \
	  name=$${study%:*}; ranks=$${study#*:}; \
	  if [ "$$ranks" = 1 ]; then run="$(PY)"; else run="$(MPIRUN) -n $$ranks $(PY)"; fi; \
	  echo "$$run -m fem_skin study $$name --out $(FIGURES)/$$name"; \
	  $$run -m fem_skin study $$name --out $(FIGURES)/$$name; \
	done
	$(PY) -m fem_skin bench --large --repeat $(BENCH_REPEAT) --out $(FIGURES)/bench
	$(PY) -m fem_skin demo --out $(FIGURES)/demo
	$(PY) -m studies.figures $(FIGURES)

clean:
	rm -rf out .pytest_cache
