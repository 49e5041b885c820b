# Quick start: `make demo` and `make test` on a fresh machine with Python 3.11 and a C++
# compiler.  Both create .venv, install the dependencies and build the extension first.
#
# The extension gets what this machine can run (setup.py): the CPU kernels, and the CUDA
# ones where a GPU is visible, for its architecture.  GWC_FORCE_CUDA=1 builds the CUDA
# kernels without a GPU too (for 8.0;8.6;8.9;9.0+PTX, or TORCH_CUDA_ARCH_LIST);
# GWC_FORCE_CPU=1 leaves them out.  `make GWC_FORCE_CUDA=1 test` is CI's command.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
TORCH_SPEC ?= torch==2.14.1
CUDA_HOME ?= $(if $(wildcard /usr/local/cuda/bin/nvcc),/usr/local/cuda,)
MAX_JOBS ?= $(shell nproc)
export CUDA_HOME MAX_JOBS

.PHONY: demo test build bench cmake-test clean

# The editable install builds the extension, its objects under build/ (setup.py); the demo
# needs only the sgbm extra, the tests the test extra (installed on top, the build kept).
$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q "$(TORCH_SPEC)" setuptools wheel ninja
	$(PY) -m pip install -q --no-build-isolation -e ".[sgbm]"
	touch $@

# The test extra's requirements, read from pyproject.toml (tomllib, or pip's copy of tomli
# before Python 3.11).
TEST_EXTRA = $$($(PY) -c 'import sys, importlib; \
  toml = importlib.import_module("tomllib" if sys.version_info >= (3, 11) else "pip._vendor.tomli"); \
  print(" ".join(toml.load(open("pyproject.toml", "rb"))["project"]["optional-dependencies"]["test"]))')
$(VENV)/.test-installed: $(VENV)/.installed
	$(PY) -m pip install -q $(TEST_EXTRA)
	touch $@

# Incremental rebuild of gwc_ops._C (ninja keeps the objects under build/).
build: $(VENV)/.installed
	$(PY) setup.py -q build_ext --inplace

demo: build
	$(PY) -m gwcnet demo

# pytest-xdist runs one worker per core, each test file on one worker (a file's shared
# fixtures are built once).  Where a GPU is visible the tests run in one process, so that
# workers do not contend for its memory; TEST_WORKERS=N (0: one process) chooses.
TEST_WORKERS ?= $(if $(wildcard /dev/nvidia0),0,auto)
test: build $(VENV)/.test-installed cmake-test
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile tests

# The same csrc as a libtorch shared library, installed as a CMake package, and the C++ test
# (tests/cpp/test_ops.cpp; ctest runs it in the build tree) built by a separate project that
# finds the package (tests/cpp/consumer).  The CMake build is CPU-only (`build` compiles the
# CUDA sources, where they are built at all) and compiles one object per source, which
# checks that each file includes what it uses (setup.py compiles a folder as one unit).
# Configuring against a CUDA build of torch runs a GPU probe unless TORCH_CUDA_ARCH_LIST
# names the architectures, and the probe fails on a machine without a GPU, so a list is
# always given (a CPU-only build compiles for none).
TORCH_PREFIX = $$($(PY) -c 'import torch; print(torch.utils.cmake_prefix_path)')
CUDA_HINTS = $$($(PY) tools/cmake_cuda_hints.py)
CMAKE_ARCHS = TORCH_CUDA_ARCH_LIST="$${TORCH_CUDA_ARCH_LIST:-8.0;8.6;8.9;9.0+PTX}"
cmake-test: $(VENV)/.installed
	$(CMAKE_ARCHS) cmake -S . -B build/cmake -DGWC_WITH_CUDA=OFF \
	  -DCMAKE_PREFIX_PATH="$(TORCH_PREFIX)" $(CUDA_HINTS)
	cmake --build build/cmake --target gwc_ops -j $(MAX_JOBS)
	cmake --install build/cmake --prefix build/cmake/install
	$(CMAKE_ARCHS) cmake -S tests/cpp/consumer -B build/cmake/consumer \
	  -DCMAKE_PREFIX_PATH="$(CURDIR)/build/cmake/install;$(TORCH_PREFIX)" $(CUDA_HINTS)
	cmake --build build/cmake/consumer -j $(MAX_JOBS)
	build/cmake/consumer/consumer

bench: build
	$(PY) bench/bench_ops.py

clean:
	rm -rf build gwc_ops/_C*.so *.egg-info
