# vbc: `make demo` and `make test` set everything up in .venv themselves.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# The CPU build of PyTorch goes in first so that the project's torch range is already met and
# pip does not pull a multi-GB CUDA build. On a CUDA machine install your CUDA torch (2.2-2.13)
# into .venv before running make; it is kept.
TORCH  ?= torch==2.13.0

.PHONY: setup demo test bench clean clean-kernels gpu-wheels gpu-check test-blender blender-env blender-addon

setup: $(STAMP)

# Khronos' glTF-Validator (npm, Apache-2.0) for tests/test_gltf_validator.py: vbc's .glb / .gltf
# files must pass it with no error or warning. Without npm (or the registry) that test is skipped.
GLTFV := tools/gltf-validator/node_modules/.package-lock.json

$(GLTFV): tools/gltf-validator/package-lock.json
	command -v npm >/dev/null && cd tools/gltf-validator && \
	  npm ci --no-audit --no-fund --fetch-timeout=60000 --fetch-retries=1 -q || \
	  echo "warning: gltf-validator not installed; tests/test_gltf_validator.py will be skipped"

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	# headless Chromium + driver for the viewer's end-to-end test (Debian packages; needs root)
	command -v chromium >/dev/null && command -v chromedriver >/dev/null || \
	  (apt-get update -q && apt-get install -y -q chromium chromium-driver) || \
	  echo "warning: chromium not installed; the viewer e2e test will be skipped"
	$(BIN)/python -m pip install -q --disable-pip-version-check --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/python -m pip install -q --disable-pip-version-check "$(TORCH)"
	$(BIN)/python -m pip install -q --disable-pip-version-check -e ".[meshing,tetgen,video,export,ray,igl,bench,dev]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m vbc.demo --out demo_out

test: $(STAMP) $(GLTFV)
	$(BIN)/python -m pytest tests
	@$(MAKE) --no-print-directory test-blender

bench: $(STAMP)
	$(BIN)/python -m bench.run_all

clean: clean-kernels
	rm -rf $(VENV) demo_out .pytest_cache tools/gltf-validator/node_modules

# numba's on-disk kernel cache, which does not see a change in a helper inlined from another file
clean-kernels:
	find src -name '*.nbi' -delete -o -name '*.nbc' -delete

# ---- the GPU check (issue 15): the GPU machine has Python 3.12 + CUDA torch and no network.
# `make gpu-wheels` (here, with network) fills .whl/ (ignored) with the x86-64 CPython 3.12 wheels
# that machine lacks, the project's own wheel, a few data files and a fallback pytest;
# `make gpu-check` (there) installs them into /tmp/site, keeps the machine's own torch, checks the
# CUDA path against the CPU one and writes bench/bench_gpu.md (bench/gpu_check.py).
WHL      := .whl
WHL_PLAT := --only-binary=:all: --no-deps --python-version 3.12 --implementation cp --abi cp312 \
            --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 \
            --platform manylinux2014_x86_64 --platform manylinux1_x86_64
GPU_SITE ?= /tmp/site
GPU_ARGS ?=

gpu-wheels:
	rm -rf $(WHL) && mkdir -p $(WHL)/pytest $(WHL)/data/2d $(WHL)/data/3d
	$(PYTHON) -m pip download -q --disable-pip-version-check $(WHL_PLAT) -d $(WHL) \
	  "trimesh>=4.0" "triangle>=20230923" "tetgen>=0.8"
	$(PYTHON) -m pip download -q --disable-pip-version-check $(WHL_PLAT) -d $(WHL)/pytest \
	  "pytest>=7" iniconfig pluggy packaging pygments
	$(PYTHON) -m pip wheel -q --disable-pip-version-check --no-deps . -w $(WHL)
	for f in 2d/woody_cage.txt 2d/woody_mesh.obj 3d/horse_cage.obj 3d/horse_mesh.obj; do \
	  test -f ../shared/data/$$f && cp ../shared/data/$$f $(WHL)/data/$$f || \
	  echo "warning: ../shared/data/$$f not found; gpu-check will use the bundled cages"; done
	@ls -1 $(WHL) $(WHL)/pytest
	@du -sh $(WHL)
	@test $$(du -sk $(WHL) | cut -f1) -lt 60000 || { echo "error: $(WHL) is over 60 MiB; the GPU machine takes 64 MiB in all"; exit 1; }

gpu-check:
	@ls $(WHL)/vbc-*.whl >/dev/null 2>&1 || { echo "error: no $(WHL)/vbc-*.whl: run make gpu-wheels here first and carry .whl"; exit 2; }
	@python3 -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)" 2>/dev/null || \
	  { echo "error: no CUDA device (or no torch in python3): run make gpu-check on the GPU machine"; exit 2; }
	python3 -m pip install -q --disable-pip-version-check --no-index --no-deps --no-compile --no-cache-dir \
	  --upgrade --target $(GPU_SITE) $(filter-out $(WHL)/vbc-%,$(wildcard $(WHL)/*.whl)) || \
	  { echo "error: installing the wheels of $(WHL) failed (see above)"; exit 2; }
	@# the project from this tree (needs the machine's setuptools); else the wheel gpu-wheels built
	python3 -m pip install -q --disable-pip-version-check --no-index --no-deps --no-build-isolation --no-cache-dir \
	  --upgrade --target $(GPU_SITE) . 2>/dev/null || { echo "warning: building vbc here failed; installing $(WHL)/vbc-*.whl (as of make gpu-wheels)"; \
	  python3 -m pip install -q --disable-pip-version-check --no-index --no-deps --no-cache-dir --upgrade --target $(GPU_SITE) $(WHL)/vbc-*.whl; } || \
	  { echo "error: installing vbc failed (see above)"; exit 2; }
	python3 -c "import pytest" 2>/dev/null || python3 -m pip install -q --disable-pip-version-check --no-index \
	  --no-deps --no-compile --target $(GPU_SITE) $(WHL)/pytest/*.whl
	PYTHONPATH=$(GPU_SITE) python3 -c "import torch, vbc, trimesh, triangle, tetgen; \
	  assert vbc.__file__.startswith('$(GPU_SITE)'), vbc.__file__; print('vbc', vbc.__version__, 'torch', torch.__version__)" \
	  || { echo "error: the installed packages do not import (see above)"; exit 2; }
	@# the torch-vs-numba agreement tests (on the CPU: the tests pick no device); a failure is reported, not fatal
	PYTHONPATH=$(GPU_SITE) timeout 100 python3 -m pytest -q -p no:cacheprovider \
	  -k "torch or every_path or million" tests/test_field.py tests/test_simplices.py || \
	  echo "warning: the backend-agreement tests failed or ran past 100 s (above); the GPU check goes on"
	PYTHONUNBUFFERED=1 PYTHONPATH=$(GPU_SITE):$(CURDIR) timeout 360 python3 -m bench.gpu_check --device cuda $(GPU_ARGS) || \
	  { echo "error: bench/gpu_check.py reported a failure or ran past 360 s (see above)"; exit 2; }

# ---- the Blender add-on (issue 14): blender/vbc_cage_deform, tested in real Blender through the
# bpy wheel (Blender as a Python module; 5.0.x is the last for CPython 3.11). Its environment,
# .venv-blender (~2.4 GB), is built once and reused (stamp); `make test` runs the tests there, or
# skips them with one line where the wheel cannot be installed.
BLENDER_PYTHON ?= python3.11
BPY            ?= bpy==5.0.*
BVENV          := .venv-blender
BSTAMP         := $(BVENV)/.installed
BLOG           := $(BVENV).log

blender-env: $(BSTAMP)

$(BSTAMP): pyproject.toml
	@echo "building $(BVENV) (bpy + vbc; once, ~2.4 GB; log in $(BLOG))"
	@{ test -x $(BVENV)/bin/python || $(BLENDER_PYTHON) -m venv $(BVENV); } >$(BLOG) 2>&1 && \
	{ $(BVENV)/bin/python -c "import torch" 2>/dev/null || \
	  $(BVENV)/bin/python -m pip install -q --disable-pip-version-check "$(TORCH)"; } >>$(BLOG) 2>&1 && \
	{ $(BVENV)/bin/python -c "import bpy" 2>/dev/null || \
	  $(BVENV)/bin/python -m pip install -q --disable-pip-version-check "$(BPY)"; } >>$(BLOG) 2>&1 && \
	$(BVENV)/bin/python -m pip install -q --disable-pip-version-check -e ".[meshing,tetgen,dev]" >>$(BLOG) 2>&1 && \
	$(BVENV)/bin/python -c "import bpy, vbc" >>$(BLOG) 2>&1 && touch $(BSTAMP)

test-blender:
	@if $(MAKE) --no-print-directory -s blender-env 2>>$(BLOG); then \
	  $(BVENV)/bin/python -m pytest tests/test_blender.py; \
	else echo "test-blender: SKIPPED: could not install $(BPY) for $(BLENDER_PYTHON) here (see $(BLOG)); the Blender add-on tests did not run"; fi

blender-addon:
	$(PYTHON) blender/build_zip.py dist/vbc_cage_deform.zip
