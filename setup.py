"""Build of gwc_ops._C: the C++ ops (CPU, with OpenMP) always, the CUDA ops where they can run.

Which kernels are built:
- by default, the CUDA ones (csrc/cuda/*.cu) too when torch is a CUDA build, a CUDA toolkit
  is found (CUDA_HOME) and a GPU is visible, for that GPU's architecture;
- GWC_FORCE_CUDA=1: the CUDA ones in any case, e.g. for a wheel built on a machine without
  a GPU, by default for 8.0;8.6;8.9;9.0+PTX;
- GWC_FORCE_CPU=1: the CPU ones only.
TORCH_CUDA_ARCH_LIST, where set, names the CUDA architectures instead. GWC_DEBUG=1 keeps the
debug information in the host objects.  The C++ sources of each csrc folder compile as one
translation unit (unity_sources); the CMake build compiles them one by one.

An editable install (pip install -e) keeps its objects under build/, where
`python setup.py build_ext --inplace` finds them, so that either rebuilds only what changed.
"""

import glob
import os
import sys
import sysconfig

import torch
from setuptools import setup
from torch.utils import cpp_extension

ROOT = os.path.dirname(os.path.abspath(__file__))
DEFAULT_CUDA_ARCHS = "8.0;8.6;8.9;9.0+PTX"


def _flag(name: str) -> bool:
    return os.environ.get(name, "0").lower() in ("1", "true", "yes", "on")


def _with_cuda() -> bool:
    if _flag("GWC_FORCE_CPU"):
        return False
    if _flag("GWC_FORCE_CUDA"):
        return True
    return (torch.version.cuda is not None and cpp_extension.CUDA_HOME is not None
            and torch.cuda.is_available())


def _cuda_archs() -> str:
    """TORCH_CUDA_ARCH_LIST if set, else the visible GPUs' architectures, else the default."""
    if os.environ.get("TORCH_CUDA_ARCH_LIST"):
        return os.environ["TORCH_CUDA_ARCH_LIST"]
    if torch.cuda.is_available():
        caps = {torch.cuda.get_device_capability(i) for i in range(torch.cuda.device_count())}
        return ";".join(f"{major}.{minor}" for major, minor in sorted(caps))
    return DEFAULT_CUDA_ARCHS


def _sources(pattern: str) -> list:
    return sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, pattern)))


def extensions() -> list:
    sources = _sources("csrc/*.cpp") + _sources("csrc/cpu/*.cpp") + _sources("csrc/autograd/*.cpp")
    # No debug information unless GWC_DEBUG=1: Python's own flags ask for it (-g), which
    # makes the host objects 30x larger and their compilation a third slower.
    cxx = ["-O3", "-fopenmp", "-g" if _flag("GWC_DEBUG") else "-g0"]
    macros = []
    kwargs = {}
    if _with_cuda():
        # torch's build reads the list from the environment.
        archs = os.environ["TORCH_CUDA_ARCH_LIST"] = _cuda_archs()
        print(f"gwc_ops: building the CUDA kernels for {archs}", file=sys.stderr)
        sources += _sources("csrc/cuda/*.cu")
        macros += [("GWC_WITH_CUDA", None), ("GWC_CUDA_ARCH_LIST", f'"{archs}"')]
        kwargs["extra_compile_args"] = {
            "cxx": cxx,
            "nvcc": ["-O3", "--expt-relaxed-constexpr"],
        }
        ext_class = cpp_extension.CUDAExtension
    else:
        print("gwc_ops: building the CPU kernels only (GWC_FORCE_CUDA=1 adds the CUDA ones)",
              file=sys.stderr)
        kwargs["extra_compile_args"] = {"cxx": cxx}
        ext_class = cpp_extension.CppExtension
    return [
        ext_class(
            "gwc_ops._C",
            sources,
            include_dirs=[os.path.join(ROOT, "csrc")],
            define_macros=macros,
            extra_link_args=["-fopenmp"],
            **kwargs,
        )
    ]


# The Python module's entry point includes Python.h, which must come before any other header.
_OWN_UNIT = {os.path.join("csrc", "python_module.cpp")}


def _write_if_changed(path: str, text: str) -> None:
    if os.path.isfile(path):
        with open(path) as f:
            if f.read() == text:
                return
    with open(path, "w") as f:
        f.write(text)


def unity_sources(sources: list, folder: str) -> list:
    """``sources`` with the C++ files of each folder replaced by one translation unit, a file
    in ``folder`` that #includes them.  A source spends most of its compile time parsing the
    torch headers (5-11 s on one core), so one unit per folder compiles the CPU part in about
    a quarter of the time.  CUDA sources and _OWN_UNIT stay one unit per file.

    The units are rewritten only when their contents change: ninja's incremental rebuild,
    which follows the files they include, keeps working."""
    folder = os.path.abspath(folder)
    os.makedirs(folder, exist_ok=True)
    groups: dict = {}
    out = []
    for src in sources:
        if src.endswith(".cpp") and src not in _OWN_UNIT:
            groups.setdefault(os.path.dirname(src), []).append(src)
        else:
            out.append(src)
    for directory, members in sorted(groups.items()):
        path = os.path.join(folder, "gwc_ops_" + directory.replace(os.sep, "_") + ".cpp")
        includes = "".join(f'#include "{os.path.join(ROOT, m)}"\n' for m in members)
        _write_if_changed(path, f"// Generated by setup.py: {directory}/*.cpp\n{includes}")
        out.append(os.path.relpath(path, ROOT) if path.startswith(ROOT + os.sep) else path)
    return out


class BuildExtension(cpp_extension.BuildExtension.with_options(use_ninja=True)):
    def build_extension(self, ext):
        sources = ext.sources
        ext.sources = unity_sources(sources, os.path.join(self.build_temp, "unity"))
        try:
            super().build_extension(ext)
        finally:
            ext.sources = sources

    def finalize_options(self):
        super().finalize_options()
        if getattr(self, "editable_mode", False):
            # An editable install builds in a temporary folder by default; build/temp.* is
            # where build_ext --inplace keeps its objects and ninja file.
            tag = f"{sysconfig.get_platform()}-{sys.implementation.cache_tag}"
            self.build_temp = os.path.join(ROOT, "build", f"temp.{tag}")


setup(ext_modules=extensions(), cmdclass={"build_ext": BuildExtension})
