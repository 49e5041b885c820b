"""The source distribution holds everything a build from it needs (pip install of the sdist),
the package has one version, and no measured results ship."""

import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def sdist_members(tmp_path_factory) -> set:
    out = tmp_path_factory.mktemp("sdist")
    # egg_info --egg-base keeps the metadata out of the source tree.
    subprocess.run(
        [sys.executable, "setup.py", "-q", "egg_info", "--egg-base", str(out), "sdist", "-d", str(out)],
        cwd=ROOT, check=True, capture_output=True,
    )
    (archive,) = out.glob("*.tar.gz")
    with tarfile.open(archive) as tar:
        return {Path(*Path(m.name).parts[1:]).as_posix() for m in tar.getmembers() if m.isfile()}


def test_sdist_has_every_source_and_header(sdist_members):
    needed = [p for p in (ROOT / "csrc").rglob("*") if p.is_file()]
    needed += [ROOT / "CMakeLists.txt", ROOT / "README.md", ROOT / "pyproject.toml"]
    needed += list((ROOT / "tests").rglob("*.cpp")) + list((ROOT / "tests").glob("*.py"))
    needed += list((ROOT / "tests").rglob("CMakeLists.txt"))
    missing = sorted(p.relative_to(ROOT).as_posix() for p in needed
                     if p.relative_to(ROOT).as_posix() not in sdist_members)
    assert not missing, f"missing from the sdist: {missing}"


def test_sdist_has_no_results(sdist_members):
    """Measured results stay in the repository: the sdist ships the benchmarks, not their output."""
    assert "bench/bench_ops.py" in sdist_members
    assert not [m for m in sdist_members if m.startswith("bench/results/")]


def test_sdist_has_the_python_packages(sdist_members):
    for pkg in ("gwc_ops", "gwcnet"):
        files = [p.relative_to(ROOT).as_posix() for p in (ROOT / pkg).glob("*.py")]
        assert files and all(f in sdist_members for f in files), pkg


def test_sdist_has_the_pretrained_registry(sdist_members):
    weights = ROOT / "gwcnet" / "weights"
    files = [p.relative_to(ROOT).as_posix() for p in weights.iterdir()
             if p.name == "registry.json" or p.name.endswith(".fp16.ckpt")]
    assert "gwcnet/weights/registry.json" in files
    assert all(f in sdist_members for f in files), files


def test_one_version():
    """gwc_ops.__version__ is pyproject.toml's (CMakeLists.txt reads it from there)."""
    import re
    import tomllib

    version = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["version"]
    init = (ROOT / "gwc_ops" / "__init__.py").read_text()
    assert re.search(r'^__version__ = "([^"]+)"$', init, re.M).group(1) == version
    assert "pyproject.toml" in (ROOT / "CMakeLists.txt").read_text()
