"""The authors' equivalence fixtures (``../shared/fixtures/official_gwcnet_v2``, beside the
repository): their released code's float64 outputs on seeded weights, and the script that
rebuilds those weights bit for bit in the authors' checkpoint format.

Tests that need them are marked ``needs_fixtures`` and skip where the folder is absent.
"""

from __future__ import annotations

import importlib.util
import json
from functools import lru_cache
from pathlib import Path

import pytest
import torch

FIXTURES = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "official_gwcnet_v2"
NAMES = ("gwcnet-g", "gwcnet-gc")

needs_fixtures = pytest.mark.skipif(
    not (FIXTURES / "authors_weights.py").is_file(), reason=f"fixture folder {FIXTURES} is absent"
)


@lru_cache(maxsize=None)
def _weights_module():
    spec = importlib.util.spec_from_file_location("authors_weights", FIXTURES / "authors_weights.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def write_checkpoint(name: str, path: Path) -> Path:
    """The seeded weights of ``name`` written by the fixtures' script in the authors' format:
    ``{"epoch", "model": state_dict with "module." keys, "optimizer": {}}``."""
    return Path(_weights_module().write_checkpoint(name, path))


def state_dict_keys(name: str) -> dict:
    """{"module." + key: shape} of the authors' model."""
    return json.loads((FIXTURES / "state_dict_keys.json").read_text())[name]


def load_io(name: str) -> dict:
    """{"left", "right": [1, 3, 128, 256] float32, "eval": [one [1, 128, 256] map],
    "train": [four maps]}; the maps are the authors' float64 outputs."""
    return torch.load(FIXTURES / f"{name}_io.pt", weights_only=True)


@pytest.fixture(scope="session")
def authors_checkpoint(tmp_path_factory):
    """name -> path of the authors'-format checkpoint of that model, written once a session."""
    folder = tmp_path_factory.mktemp("authors_checkpoints")
    paths: dict = {}

    def get(name: str) -> Path:
        if name not in paths:
            paths[name] = write_checkpoint(name, folder / f"{name}.ckpt")
        return paths[name]

    return get
