# depthlabels — every install step lives here, so a fresh clone needs only `make test` / `make demo`.
PYTHON  ?= python3
VENV    := .venv
BIN     := $(VENV)/bin
DEVKIT  := .venv-devkit
OUT     ?= out/demo
REAL    := $(wildcard ../shared/fixtures/nuscenes-real/mmdet3d-demo)

.PHONY: test demo install devkit-venv bench constraints clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# The package with its test extras; torch 2.13.0 (CPU build, local disk) first, so that the
# `model` extra is satisfied without pulling a CUDA build from the index.
# Pinned by scripts/constraints.txt (the tested versions). setuptools and wheel go into the venv
# itself: tests/test_cli_package.py builds a wheel offline, without build isolation.
$(VENV)/.installed: pyproject.toml scripts/constraints.txt | $(BIN)/python
	$(BIN)/python -m pip install -q --upgrade pip "setuptools>=77" wheel
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -c scripts/constraints.txt -e '.[test,model]'
	touch $@

# The official nuscenes-devkit in its own environment (it pins numpy<2); parity tests call it.
$(DEVKIT)/.installed: scripts/devkit-requirements.txt
	$(PYTHON) -m venv $(DEVKIT)
	$(DEVKIT)/bin/python -m pip install -q -r scripts/devkit-requirements.txt
	touch $@

install: $(VENV)/.installed
devkit-venv: $(DEVKIT)/.installed

test: $(VENV)/.installed $(DEVKIT)/.installed
	DEPTHLABELS_DEVKIT_PYTHON=$(CURDIR)/$(DEVKIT)/bin/python $(BIN)/python -m pytest -q

demo: $(VENV)/.installed
	$(BIN)/depthlabels demo --out $(OUT) $(if $(REAL),--real-sample $(REAL))

bench: $(VENV)/.installed $(DEVKIT)/.installed
	$(BIN)/python benchmarks/targets.py

# Re-pin the test environment to what is installed in .venv now.
constraints: $(VENV)/.installed
	{ echo "# The versions the test suite was last run with (pip freeze of .venv); \`make constraints\` rewrites it."; \
	  echo "# pytest runs with warnings as errors, so a new release of a dependency must not slip in unseen."; \
	  $(BIN)/python -m pip freeze --exclude-editable | grep -v '^torch=='; echo "torch==2.13.0"; } > scripts/constraints.txt

clean:
	rm -rf $(VENV) $(DEVKIT) out .pytest_cache
