"""The files of scikit-image's data folder that gwcnet uses, read without importing scikit-image:
the photographs that texture the synthetic scenes (:data:`NATURAL_FILES`) and the Middlebury
Motorcycle pair of the demo (:func:`load_motorcycle`).

They come from the ``data`` folder of the installed scikit-image package (found, not imported),
or from ``$GWCNET_SKIMAGE_DATA``: a folder holding copies of those files under the same names,
for a machine without scikit-image.  ``python -m gwcnet.data.skimage_data DIR`` makes such a folder.
Each file reads to the same array as its loader in ``skimage.data``.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import shutil
import sys
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np

__all__ = ["DATA_ENV", "NATURAL_FILES", "MOTORCYCLE_FILES", "data_dir", "data_files",
           "read_image", "load_motorcycle", "main"]

DATA_ENV = "GWCNET_SKIMAGE_DATA"
# Photographs (and micrographs, scans, an astronomical image), by the name of their loader in
# skimage.data and their file.  The stereo pair is the demo's test pair: never a texture.
NATURAL_FILES = {
    "astronaut": "astronaut.png", "brick": "brick.png", "camera": "camera.png",
    "cell": "cell.png", "chelsea": "chelsea.png", "clock": "clock_motion.png",
    "coffee": "coffee.png", "coins": "coins.png", "grass": "grass.png", "gravel": "gravel.png",
    "hubble_deep_field": "hubble_deep_field.jpg", "immunohistochemistry": "ihc.png",
    "moon": "moon.png", "page": "page.png", "retina": "retina.jpg", "rocket": "rocket.jpg",
    "text": "text.png",
}
MOTORCYCLE_FILES = ("motorcycle_left.png", "motorcycle_right.png", "motorcycle_disp.npz")


def data_dir() -> Path:
    """``$GWCNET_SKIMAGE_DATA`` if set, else the installed scikit-image's data folder.

    Raises:
        FileNotFoundError: neither is there.
    """
    folder = os.environ.get(DATA_ENV)
    if folder:
        return Path(folder)
    spec = importlib.util.find_spec("skimage")
    if spec is None or spec.origin is None:
        raise FileNotFoundError(
            f"scikit-image is not installed and ${DATA_ENV} is not set: install scikit-image, "
            f"or set ${DATA_ENV} to a folder holding its data files (python -m "
            f"gwcnet.data.skimage_data DIR writes one where scikit-image is installed)")
    return Path(spec.origin).parent / "data"


def data_files() -> List[Path]:
    """Every file gwcnet reads from the data folder, photographs first."""
    root = data_dir()
    return [root / f for f in (*NATURAL_FILES.values(), *MOTORCYCLE_FILES)]


def _file(name: str) -> Path:
    path = data_dir() / name
    if not path.is_file():
        raise FileNotFoundError(f"{path} is missing: reinstall scikit-image, or give "
                                f"${DATA_ENV} a folder holding {name}")
    return path


def read_image(name: str) -> np.ndarray:
    """uint8 ``[H, W]`` (grey) or ``[H, W, 3]`` (RGB) image ``name`` of the data folder."""
    from PIL import Image

    with Image.open(_file(name)) as im:
        return np.asarray(im.convert("L" if im.mode in ("L", "1") else "RGB"))


def load_motorcycle() -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(left, right, disparity) of ``skimage.data.stereo_motorcycle()``: uint8 ``[500, 741, 3]``
    twice and float32 ``[500, 741]`` with ``inf``/NaN where unknown."""
    left, right, disp = MOTORCYCLE_FILES
    with np.load(_file(disp)) as data:
        disparity = np.asarray(data["arr_0"], dtype=np.float32)
    return read_image(left), read_image(right), disparity


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gwcnet.data.skimage_data",
                                description="Copy the scikit-image data files gwcnet reads into "
                                            f"DIR, for ${DATA_ENV} on a machine without "
                                            "scikit-image.")
    p.add_argument("dir", type=Path)
    args = p.parse_args(argv)
    try:
        files = data_files()
        missing = [f for f in files if not f.is_file()]
        if missing:
            raise FileNotFoundError(f"missing: {', '.join(map(str, missing))}")
    except FileNotFoundError as exc:
        print(f"gwcnet.data.skimage_data: error: {exc}", file=sys.stderr)
        return 2
    args.dir.mkdir(parents=True, exist_ok=True)
    for f in files:
        shutil.copyfile(f, args.dir / f.name)
    total = sum(f.stat().st_size for f in files)
    print(f"copied {len(files)} files ({total / 2 ** 20:.1f} MiB) to {args.dir}; use "
          f"{DATA_ENV}={args.dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
