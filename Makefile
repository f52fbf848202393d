# The two commands: `make demo` and `make test`. Both create .venv when it is missing or older
# than pyproject.toml or constraints.txt, install, and run. Python 3.11 (the version tested;
# pyproject.toml's requires-python says which the stack allows).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test test-slow bench lint types docs clean nir-readers

# constraints.txt pins the builds the library's ranges leave open (torch: the CPU wheel on this
# disk; letting the resolver pick one pulls gigabytes of CUDA).
$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[dev,ibm,ray,m3]'
	touch $(STAMP)

install: $(STAMP)

# runs/demo is the demo's own folder: each `make demo` replaces the run there (--replace removes
# only the files a run writes, so evaluations/ and other runs stay).
demo: $(STAMP)
	$(BIN)/qnm-hw run --preset demo --out runs/demo --replace

# One worker per core, at most 4 (each imports torch, Qiskit and Nengo, about 1 GiB); whole files
# go to one worker (--dist loadfile), so a file's module fixtures are built once. Bytecode is
# written (__pycache__, ignored by git) even where PYTHONDONTWRITEBYTECODE is set: the suite
# imports the package in a few hundred processes, and compiling its sources (and pytest's
# rewritten tests) in each cost 6 s of collection per worker here, and more in every command.
TEST_ENV := env -u PYTHONDONTWRITEBYTECODE
test: $(STAMP)
	$(TEST_ENV) $(BIN)/python -m pytest -q -m "not slow" -p no:cacheprovider -n auto --maxprocesses 4 --dist loadfile

# The slow tier on the same workers: 16 min here (198 passed, 24 skipped on 2026-12-25).
test-slow: $(STAMP)
	$(TEST_ENV) $(BIN)/python -m pytest -q -m slow -p no:cacheprovider -n auto --maxprocesses 4 --dist loadfile

# The outside NIR readers (snnTorch, Norse, Rockpool, Sinabs), one virtual environment each at
# the versions measured (docs/nir-readers.md): the slow reader tests skip without them.
NIR_READERS ?= $(or $(QNM_HW_NIR_READERS),.nir-readers)
nir-readers:
	for r in snntorch norse rockpool sinabs; do \
	  test -x $(NIR_READERS)/$$r/bin/python || $(PYTHON) -m venv $(NIR_READERS)/$$r || exit 1; \
	  $(NIR_READERS)/$$r/bin/python -m pip install -q -r tests/nir_readers/requirements-$$r.txt \
	    || exit 1; \
	done

bench: $(STAMP)
	$(BIN)/python -m bench

lint: $(STAMP)
	$(BIN)/ruff check qnm_hw tests bench examples experiments
	$(BIN)/ruff format --check qnm_hw tests bench examples experiments
	$(BIN)/lint-imports --no-cache

# mypy on qnm_hw: strict on the seams, lenient elsewhere ([tool.mypy] in pyproject.toml).
types: $(STAMP)
	$(BIN)/mypy --cache-dir build/mypy-cache

# The documentation site (docs/ and the API reference from the docstrings) in build/site;
# --strict: a broken link, a missing page or a docstring griffe cannot read fails the build.
docs: $(STAMP)
	$(BIN)/mkdocs build --strict --quiet

clean:
	rm -rf $(VENV) build dist *.egg-info
