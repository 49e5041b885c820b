"""List files and data set discovery (what ``gwcnet make-lists`` writes).

A list file names one sample per line, ``left right [disparity]``, with paths relative to the
data set root (the authors' format): :func:`read_list` and :func:`write_list`.  The
``discover_*`` functions find the samples of each data set in its standard folder layout, with
the authors' splits; :func:`make_lists` (``gwcnet make-lists``) writes them as list files.

* ``sceneflow``: FlyingThings3D + Driving + Monkaa (finalpass or cleanpass, PFM disparity), in
  the authors' merged layout ``ROOT/frames_<pass>/...`` and ``ROOT/disparity/...``; the test
  split is FlyingThings3D ``TEST``, the rest is training.
* ``kitti2015`` / ``kitti2012``: 16-bit PNG disparity, ``occ`` or ``noc`` ground truth, the
  authors' 180 / 20 (2015) and 180 / 14 (2012) train / val splits, and the test sets (no
  ground truth).
* ``middlebury``: MiddEval3 (``training{Q,H,F}/<scene>/im0.png, im1.png, disp0GT.pfm``) or the
  2014 layout (``<scene>-perfect/im0.png, im1.png, disp0.pfm``); every scene has ``calib.txt``.

Discovery lists only complete samples: a sample one of whose files is missing (the right view,
the ground truth of a split that has it, a Middlebury ``calib.txt``) is left out, and named in
the list passed as ``incomplete`` (``gwcnet make-lists`` reports their number and the first).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ..files import atomic_write_text

__all__ = [
    "LIST_DATASETS",
    "KITTI2015_VAL",
    "KITTI2012_VAL",
    "ListEntry",
    "read_list",
    "write_list",
    "discover",
    "discover_sceneflow",
    "discover_kitti",
    "discover_middlebury",
    "make_lists",
]

# The data sets read from files (all of gwcnet.data.datasets.DATASETS but the synthetic one).
LIST_DATASETS = ("sceneflow", "kitti2015", "kitti2012", "middlebury")
# Image ids of the authors' validation splits; the other training images form the train split.
KITTI2015_VAL = (1, 6, 26, 38, 43, 49, 67, 81, 89, 109, 122, 129, 132, 141, 152, 159, 171, 179,
                 184, 187)
KITTI2012_VAL = tuple(range(180, 194))


# ---------------------------------------------------------------------------------- list files

@dataclass(frozen=True)
class ListEntry:
    """One line of a list file: paths relative to the data set root."""

    left: str
    right: str
    disp: str | None = None


def read_list(path: str | os.PathLike) -> list[ListEntry]:
    """Parse a list file: one sample per line, ``left right [disparity]`` separated by
    whitespace; blank lines and lines starting with ``#`` are ignored.

    Raises:
        FileNotFoundError: no such file.
        ValueError: a line has not 2 or 3 fields, or the file lists no sample (named with its
            line number).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"list file not found: {path}")
    entries = []
    for lineno, line in enumerate(path.read_text().splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) not in (2, 3):
            raise ValueError(f"{path}:{lineno}: expected 'left right [disparity]', got "
                             f"{len(fields)} fields: {line!r}")
        entries.append(ListEntry(*fields))
    if not entries:
        raise ValueError(f"list file {path} lists no sample")
    return entries


def write_list(path: str | os.PathLike, entries: Sequence[ListEntry]) -> None:
    """Write entries in the format :func:`read_list` reads (atomically: temp file + rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [" ".join(p for p in (e.left, e.right, e.disp) if p is not None) for e in entries]
    atomic_write_text(path, "".join(line + "\n" for line in lines))


# ----------------------------------------------------------------------------------- discovery

def _rel(path: Path, root: Path) -> str:
    return path.relative_to(root).as_posix()


def _missing(paths: Sequence[Path], root: Path) -> list[str]:
    return [_rel(p, root) for p in paths if not p.is_file()]


def _note(incomplete: list[str] | None, sample: str, missing: list[str]) -> None:
    if incomplete is not None:
        incomplete.append(f"{sample}: missing {', '.join(missing)}")


def discover_sceneflow(root: str | os.PathLike, pass_: str = "finalpass",
                       split: str = "train", incomplete: list[str] | None = None
                       ) -> list[ListEntry]:
    """Scene Flow samples in the authors' merged layout.

    ``ROOT/frames_<pass>/<sequence path>/left/NNNN.png`` with ``.../right/NNNN.png`` and
    ``ROOT/disparity/<sequence path>/left/NNNN.pfm``, for FlyingThings3D (``TRAIN``/``TEST``
    subtrees), Driving and Monkaa alike.  ``split``: ``"train"`` (all but FlyingThings3D
    TEST, 35454 pairs in the full set), ``"test"`` (FlyingThings3D TEST, 4370) or ``"all"``.
    """
    if pass_ not in ("finalpass", "cleanpass"):
        raise ValueError(f"pass must be 'finalpass' or 'cleanpass', got {pass_!r}")
    if split not in ("train", "test", "all"):
        raise ValueError(f"split must be 'train', 'test' or 'all', got {split!r}")
    root = Path(root)
    frames = root / f"frames_{pass_}"
    if not frames.is_dir():
        raise FileNotFoundError(f"Scene Flow folder {frames} not found (expected ROOT/frames_"
                                f"{pass_}/ and ROOT/disparity/)")
    entries = []
    for left in sorted(frames.rglob("left/*.png")):
        seq = left.parent.parent.relative_to(frames)
        is_test = seq.parts[:1] == ("TEST",)
        if (split == "train" and is_test) or (split == "test" and not is_test):
            continue
        right = left.parent.parent / "right" / left.name
        disp = root / "disparity" / seq / "left" / (left.stem + ".pfm")
        missing = _missing([right, disp], root)
        if missing:
            _note(incomplete, _rel(left, root), missing)
            continue
        entries.append(ListEntry(_rel(left, root), _rel(right, root), _rel(disp, root)))
    return entries


_KITTI_LAYOUT = {
    # year: (left dir, right dir, {gt: disparity dir})
    2015: ("image_2", "image_3", {"occ": "disp_occ_0", "noc": "disp_noc_0"}),
    2012: ("colored_0", "colored_1", {"occ": "disp_occ", "noc": "disp_noc"}),
}


def discover_kitti(root: str | os.PathLike, year: int = 2015, split: str = "train",
                   gt: str = "occ", incomplete: list[str] | None = None) -> list[ListEntry]:
    """KITTI stereo samples (frame ``_10`` of each pair).

    ``split``: ``"train"`` / ``"val"`` (the authors' 180 / 20 for 2015, 180 / 14 for 2012),
    ``"trainval"`` (all training images) or ``"test"`` (``testing/``, no ground truth).
    ``gt``: ``"occ"`` (all pixels) or ``"noc"`` (non-occluded only).
    """
    if year not in _KITTI_LAYOUT:
        raise ValueError(f"year must be 2012 or 2015, got {year!r}")
    if split not in ("train", "val", "trainval", "test"):
        raise ValueError(f"split must be 'train', 'val', 'trainval' or 'test', got {split!r}")
    left_dir, right_dir, gt_dirs = _KITTI_LAYOUT[year]
    if gt not in gt_dirs:
        raise ValueError(f"gt must be 'occ' or 'noc', got {gt!r}")
    root = Path(root)
    sub = "testing" if split == "test" else "training"
    folder = root / sub / left_dir
    if not folder.is_dir():
        raise FileNotFoundError(f"KITTI {year} folder {folder} not found (expected ROOT/{sub}/"
                                f"{left_dir}/)")
    val = set(KITTI2015_VAL if year == 2015 else KITTI2012_VAL)
    entries = []
    for left in sorted(folder.glob("*_10.png")):
        image_id = int(left.name.split("_")[0])
        if (split == "train" and image_id in val) or (split == "val" and image_id not in val):
            continue
        right = root / sub / right_dir / left.name
        disp = None if split == "test" else root / sub / gt_dirs[gt] / left.name
        missing = _missing([right] + ([disp] if disp is not None else []), root)
        if missing:
            _note(incomplete, _rel(left, root), missing)
            continue
        entries.append(ListEntry(_rel(left, root), _rel(right, root),
                                 None if disp is None else _rel(disp, root)))
    return entries


def _middlebury_root(root: Path) -> tuple[Path, str]:
    """(folder, layout) of a Middlebury tree: ``"eval3"`` or ``"2014"``."""
    if not root.is_dir():
        raise FileNotFoundError(f"Middlebury root folder {root} not found")
    for candidate in (root, root / "MiddEval3"):
        if any(candidate.glob("training[QHF]")) or any(candidate.glob("test[QHF]")):
            return candidate, "eval3"
    if any(p.is_dir() and (p / "im0.png").is_file() for p in root.iterdir()):
        return root, "2014"
    raise FileNotFoundError(f"no Middlebury data under {root} (expected MiddEval3's "
                            f"training[QHF]/<scene>/im0.png or 2014's <scene>/im0.png)")


def discover_middlebury(root: str | os.PathLike, split: str = "training",
                        resolution: str = "Q", incomplete: list[str] | None = None
                        ) -> list[ListEntry]:
    """Middlebury scenes: MiddEval3 ``training<res>``/``test<res>`` (``resolution`` Q, H or F;
    ground truth ``disp0GT.pfm``), or the 2014 layout (every ``<scene>/`` folder; ground truth
    ``disp0.pfm``); a scene needs ``im0.png``, ``im1.png`` and ``calib.txt``.  ``"training"``
    keeps the scenes with ground truth, ``"test"`` those without (the 2014 layout usually has
    none)."""
    if split not in ("training", "test"):
        raise ValueError(f"split must be 'training' or 'test', got {split!r}")
    if resolution not in ("Q", "H", "F"):
        raise ValueError(f"resolution must be Q, H or F, got {resolution!r}")
    root = Path(root)
    base, layout = _middlebury_root(root)
    if layout == "eval3":
        scenes = sorted(p for p in (base / f"{split}{resolution}").glob("*") if p.is_dir())
        gt_name = "disp0GT.pfm"
    else:
        scenes = sorted(p for p in base.iterdir() if p.is_dir())
        gt_name = "disp0.pfm"
    entries = []
    for scene in scenes:
        gt = scene / gt_name if (scene / gt_name).is_file() else None
        if (gt is None) != (split == "test"):
            continue
        missing = _missing([scene / "im0.png", scene / "im1.png", scene / "calib.txt"], root)
        if missing:
            _note(incomplete, _rel(scene, root), missing)
            continue
        entries.append(ListEntry(_rel(scene / "im0.png", root), _rel(scene / "im1.png", root),
                                 None if gt is None else _rel(gt, root)))
    return entries


def discover(name: str, root: str | os.PathLike, split: str, *, pass_: str = "finalpass",
             gt: str = "occ", resolution: str = "Q", incomplete: list[str] | None = None
             ) -> list[ListEntry]:
    """Samples of data set ``name`` (see :data:`LIST_DATASETS`) and ``split`` found under ``root``.

    Splits: sceneflow ``train``/``test``; kitti ``train``/``val``/``trainval``/``test``;
    middlebury ``train`` (= ``training``)/``test``.  Samples with a missing file are left out
    and described in ``incomplete`` (if given).
    """
    if name == "sceneflow":
        return discover_sceneflow(root, pass_, split, incomplete)
    if name in ("kitti2015", "kitti2012"):
        return discover_kitti(root, int(name[-4:]), split, gt, incomplete)
    if name == "middlebury":
        return discover_middlebury(root, "training" if split == "train" else split, resolution,
                                   incomplete)
    raise ValueError(f"cannot discover data set {name!r}; expected one of {LIST_DATASETS}")


def _list_plan(name: str, pass_: str, gt: str, resolution: str) -> dict[str, str]:
    """file name -> split, for the lists ``make-lists`` writes for data set ``name``."""
    if name == "sceneflow":
        return {f"sceneflow_{pass_}_train.txt": "train", f"sceneflow_{pass_}_test.txt": "test"}
    if name in ("kitti2015", "kitti2012"):
        short = "kitti15" if name == "kitti2015" else "kitti12"
        suffix = "" if gt == "occ" else "_noc"
        plan = {f"{short}_{split}{suffix}.txt": split for split in ("train", "val", "trainval")}
        plan[f"{short}_test.txt"] = "test"
        return plan
    if name == "middlebury":
        return {f"middlebury{resolution}_train.txt": "train",
                f"middlebury{resolution}_test.txt": "test"}
    raise ValueError(f"make-lists supports {LIST_DATASETS}, got {name!r}")


def make_lists(name: str, root: str | os.PathLike, out_dir: str | os.PathLike, *,
               pass_: str = "finalpass", gt: str = "occ", resolution: str = "Q",
               incomplete: list[str] | None = None) -> dict[str, int]:
    """Discover every split of data set ``name`` under ``root`` and write its list files to
    ``out_dir`` (paths relative to ``root``).  Splits whose folders are absent are left out;
    so are samples with a missing file, each described once in ``incomplete`` (if given).

    Returns ``{written file path: number of samples}``.

    Raises:
        FileNotFoundError: no split of the data set was found under ``root``.
    """
    written: dict[str, int] = {}
    problems = []
    skipped: dict[str, None] = {}  # ordered set: splits overlap (trainval)
    for filename, split in _list_plan(name, pass_, gt, resolution).items():
        found: list[str] = []
        try:
            entries = discover(name, root, split, pass_=pass_, gt=gt, resolution=resolution,
                               incomplete=found)
        except FileNotFoundError as exc:
            problems.append(str(exc))
            continue
        skipped.update(dict.fromkeys(found))
        if not entries:
            continue
        target = Path(out_dir) / filename
        write_list(target, entries)
        written[str(target)] = len(entries)
    if incomplete is not None:
        incomplete.extend(skipped)
    if not written:
        detail = "; ".join(dict.fromkeys(problems)) or "no complete sample in the expected folders"
        if skipped:
            detail += f" ({len(skipped)} incomplete, e.g. {next(iter(skipped))})"
        raise FileNotFoundError(f"no {name} data found under {root}: {detail}")
    return written
