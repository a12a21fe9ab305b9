# vbc: `make demo` and `make test` set everything up in .venv themselves.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The CPU build of PyTorch goes in first so that the project's torch range is already met and
# pip does not pull a multi-GB CUDA build. On a CUDA machine install your CUDA torch (2.2-2.13)
# into .venv before running make; it is kept.
TORCH  ?= torch==2.13.0

.PHONY: setup demo test bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	# headless Chromium + driver for the viewer's end-to-end test (Debian packages; needs root)
	command -v chromium >/dev/null && command -v chromedriver >/dev/null || \
	  (apt-get update -q && apt-get install -y -q chromium chromium-driver) || \
	  echo "warning: chromium not installed; the viewer e2e test will be skipped"
	$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install -q --disable-pip-version-check "$(TORCH)"
	$(BIN)/python -m pip install -q --disable-pip-version-check -e ".[meshing,tetgen,video,dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m vbc.demo --out demo_out

test: $(STAMP)
	$(BIN)/python -m pytest tests

bench: $(STAMP)
	$(BIN)/python -m bench.run_all

clean:
	rm -rf $(VENV) demo_out .pytest_cache
