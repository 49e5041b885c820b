"""The package's layers import downwards only: the shared base modules, then ``model``,
``data``, ``inference``, ``training`` and ``cli`` on top (bench/NOTES.md, "Architecture").

Read from the source with ``ast`` (nothing is imported), so that an import inside a function,
which a cycle-free import of the package would not reveal, counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "gwcnet"

# Lower number: lower layer.  A module may import its own layer and the ones below.
LAYERS = {"errors": 0, "files": 0, "lock": 0, "signals": 0, "device": 0,
          "model": 1, "data": 2, "inference": 3, "training": 4, "cli": 5,
          "__init__": 5, "__main__": 6}


def _part(path: Path) -> str:
    """The layer a file of the package belongs to: its subpackage, or its own name."""
    rel = path.relative_to(PACKAGE)
    return rel.parts[0] if len(rel.parts) > 1 else rel.stem


def _imported_parts(path: Path) -> list[tuple[int, str]]:
    """(line, layer) of every gwcnet module that ``path`` imports, absolute or relative."""
    tree = ast.parse(path.read_text(), filename=str(path))
    here = path.relative_to(PACKAGE.parent).with_suffix("").parts  # ("gwcnet", "cli", "x")
    package = here if path.name == "__init__.py" else here[:-1]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(package[:len(package) - node.level + 1])
                target = base + (node.module.split(".") if node.module else [])
            else:
                target = (node.module or "").split(".")
            if target[:1] != ["gwcnet"]:
                continue
            if len(target) == 1:  # from gwcnet import x / from . import x (at the top)
                found += [(node.lineno, alias.name) for alias in node.names]
            else:
                found.append((node.lineno, target[1]))
        elif isinstance(node, ast.Import):
            found += [(node.lineno, alias.name.split(".")[1]) for alias in node.names
                      if alias.name.startswith("gwcnet.")]
    return found


MODULES = sorted(p for p in PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    assert {_part(p) for p in MODULES} <= set(LAYERS), "a new top-level module needs a layer"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE)))
def test_imports_point_down(path):
    mine = LAYERS[_part(path)]
    upward = [f"line {line}: gwcnet.{part}" for line, part in _imported_parts(path)
              if part in LAYERS and LAYERS[part] > mine]
    assert not upward, f"{path.relative_to(PACKAGE)} imports a higher layer: {upward}"


def test_nothing_below_the_cli_imports_it():
    importers = [f"{p.relative_to(PACKAGE)}:{line}" for p in MODULES
                 if _part(p) not in ("cli", "__main__")
                 for line, part in _imported_parts(p) if part == "cli"]
    assert importers == []
