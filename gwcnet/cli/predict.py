"""``gwcnet predict``: disparity maps for stereo pairs named as files, folders, glob patterns or
a list file; every pair is checked before the first runs (:func:`gwcnet.inference.predict`
runs each one)."""

from __future__ import annotations

import argparse
import glob
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence

from tqdm import tqdm

from ..data.io import image_size, read_disparity, read_image
from ..data.lists import read_list
from ..errors import EXIT_FAILURE, CommandError, Interrupted
from ..files import prepare_output_dir, write_json
from ..inference.metrics import MetricAverager, format_metrics, valid_mask
from ..inference.predict import predict, write_prediction
from ..signals import interrupts_deferred
from .args import check_maxdisp_fits
from .options import LoadedModel, add_model_arguments, model_from_args, warn_untrained

__all__ = ["Pair", "collect_pairs", "check_pairs", "add_parser", "main"]


@dataclass
class Pair:
    left: Path
    right: Path
    gt: Optional[Path] = None


_GLOB_CHARS = set("*?[")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")
DISPARITY_SUFFIXES = (".pfm", ".png")


def _expand(pattern: str, option: str, suffixes: Sequence[str]) -> List[Path]:
    """A file; a folder (its files with one of ``suffixes``, sorted); or a glob pattern
    expanded and sorted."""
    if _GLOB_CHARS & set(pattern):
        matches = sorted(glob.glob(pattern))
        if not matches:
            raise CommandError(f"{option} pattern {pattern!r} matches no file")
        return [Path(m) for m in matches]
    path = Path(pattern)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in suffixes and p.is_file())
        if not files:
            raise CommandError(f"{option} {path} is a folder without {'/'.join(suffixes)} files")
        return files
    return [path]


def collect_pairs(args: argparse.Namespace) -> List[Pair]:
    """The pairs named by ``--list`` or ``--left``/``--right``/``--gt`` (files, folders or
    glob patterns, matched in sorted order), in order.  Files are checked by
    :func:`check_pairs`."""
    if args.list is not None:
        if args.left or args.right or args.gt:
            raise CommandError("give either --list or --left/--right[/--gt], not both")
        root = Path(args.root)
        return [Pair(root / e.left, root / e.right, None if e.disp is None else root / e.disp)
                for e in read_list(args.list)]
    if not (args.left and args.right):
        raise CommandError("give --left and --right (files, folders or glob patterns), or "
                           "--list")
    lefts = _expand(args.left, "--left", IMAGE_SUFFIXES)
    rights = _expand(args.right, "--right", IMAGE_SUFFIXES)
    gts: Sequence[Optional[Path]] = (_expand(args.gt, "--gt", DISPARITY_SUFFIXES) if args.gt
                                     else [None] * len(lefts))
    if not len(lefts) == len(rights) == len(gts):
        counts = f"{len(lefts)} left, {len(rights)} right" + (f", {len(gts)} gt" if args.gt
                                                              else "")
        raise CommandError(f"--left, --right and --gt must name as many files each; got "
                           f"{counts}")
    return [Pair(lf, rf, g) for lf, rf, g in zip(lefts, rights, gts)]


def _pair_problem(pair: Pair, maxdisp: Optional[int]) -> Optional[str]:
    """What is wrong with the files of ``pair`` (None if nothing), from the image headers and
    the ground truth."""
    try:
        (h, w), (hr, wr) = image_size(pair.left), image_size(pair.right)
        if (h, w) != (hr, wr):
            return f"{pair.left} is {w}x{h} but {pair.right} is {wr}x{hr}"
        if pair.gt is not None:
            if pair.gt.is_dir():
                return f"ground truth {pair.gt} is a folder"
            gt, _ = read_disparity(pair.gt)
            if gt.shape != (h, w):
                return (f"ground truth {pair.gt} is {gt.shape[1]}x{gt.shape[0]}, image "
                        f"{pair.left} is {w}x{h}")
        check_maxdisp_fits(maxdisp, w, str(pair.left))
    except FileNotFoundError as exc:
        return f"file not found: {exc.filename}"
    except OSError as exc:
        return f"{exc.filename}: {exc.strerror}"
    except (ValueError, CommandError) as exc:
        return str(exc)
    return None


def check_pairs(pairs: Sequence[Pair], maxdisp: Optional[int] = None) -> None:
    """Check every pair before any is run: the files exist and decode as images of equal
    size, the ground truth reads and has that size, and ``maxdisp`` (if given) does not exceed
    the padded width.

    Raises:
        CommandError: naming the first problem and the number of bad pairs.
    """
    problems = [msg for msg in (_pair_problem(p, maxdisp) for p in pairs) if msg is not None]
    if problems:
        more = f" (and {len(problems) - 1} more bad pair(s))" if len(problems) > 1 else ""
        raise CommandError(f"{problems[0]}{more}; no pair was run")


def _output_stems(pairs: Sequence[Pair]) -> List[str]:
    """Output names from the left images' stems, numbered when stems repeat (e.g. SceneFlow's
    0006.png in many folders)."""
    stems = [p.left.stem for p in pairs]
    if len(set(stems)) == len(stems):
        return stems
    return [f"{i:06d}_{s}" for i, s in enumerate(stems)]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``predict`` on an argparse subparsers object."""
    parser = subparsers.add_parser(
        "predict", help="disparity maps for stereo pairs",
        description="Predict disparity for one or many rectified stereo pairs of any size. "
                    "Writes per pair NAME_disp.pfm (float), NAME_disp.png (KITTI 16-bit), "
                    "NAME_color.png and, with ground truth, NAME_error.png plus its metrics "
                    "(over pixels with 0 < gt < maxdisp, as the authors).")
    src = parser.add_argument_group("input")
    src.add_argument("--left", help="left image, or a quoted glob pattern (sorted)")
    src.add_argument("--right", help="right image, or a glob pattern matched by sorted order")
    src.add_argument("--gt", help="ground-truth disparity (.pfm or KITTI .png), or a pattern")
    src.add_argument("--list", help="file of lines 'left right [gt]' ('#' starts a comment)")
    src.add_argument("--root", default=".", help="folder that --list paths are relative to "
                                                 "(default: the current one)")
    add_model_arguments(parser)
    parser.add_argument("--out", default="predictions", help="output folder (default: "
                                                             "%(default)s)")
    parser.set_defaults(func=main)
    return parser


def main(args: argparse.Namespace) -> int:
    """Run ``gwcnet predict``; returns the exit status.

    Every pair is checked before the first runs; ``OUT/predictions.json`` records what was
    done (``"status"``: running, completed, failed or interrupted), also when a pair fails to
    decode (it is skipped and reported: exit status 1) or the run is interrupted.
    """
    pairs = collect_pairs(args)
    check_pairs(pairs, args.maxdisp)
    loaded = model_from_args(args)
    out_dir = prepare_output_dir(args.out)
    print(f"model {loaded.model.name}, maxdisp {loaded.model.maxdisp}, impl {args.impl}, "
          f"device {loaded.device}, amp {args.amp}; weights: {loaded.weights}", flush=True)
    averager = MetricAverager()
    report: List[dict] = []
    failures: List[str] = []
    json_path = out_dir / "predictions.json"

    def write_report(status: str) -> None:
        summary = averager.summary() if averager.count else None
        write_json(json_path, {
            "status": status, "weights": loaded.weights, "trained": loaded.trained,
            "model": loaded.model.name, "maxdisp": loaded.model.maxdisp,
            "pairs_total": len(pairs), "pairs": report, "failed": failures, "mean": summary,
            "skipped": averager.skipped})

    write_report("running")
    start = time.perf_counter()
    try:
        for pair, stem in zip(tqdm(pairs, desc="predict", unit="pair", disable=len(pairs) == 1),
                              _output_stems(pairs)):
            _predict_pair(pair, stem, loaded, args.amp, out_dir, averager, failures, report)
    except KeyboardInterrupt as exc:
        write_report("interrupted")
        raise Interrupted(getattr(exc, "signum", signal.SIGINT),
                          f"{len(report)} of {len(pairs)} pair(s) done; their outputs and "
                          f"{json_path} were written") from None
    elapsed = time.perf_counter() - start
    write_report("failed" if failures else "completed")
    print(f"{len(report)} pair(s) in {elapsed:.1f} s ({elapsed / len(pairs):.2f} s/pair); "
          f"outputs in {out_dir}/")
    summary = averager.summary() if averager.count else None
    if summary is not None:
        print(f"mean over {averager.count} image(s) ({averager.skipped} skipped): "
              f"{format_metrics(summary)}")
    if not loaded.trained:
        warn_untrained(loaded.model.name)
    if failures:
        raise CommandError(f"{len(failures)} of {len(pairs)} pair(s) failed, first: "
                           f"{failures[0]}; the others were written, see {json_path}",
                           EXIT_FAILURE)
    return 0


def _predict_pair(pair: Pair, stem: str, loaded: LoadedModel, amp: str, out_dir: Path,
                  averager: MetricAverager, failures: List[str], report: List[dict]) -> None:
    """Run and write one (checked) pair and append its entry to ``report``, or the reason to
    ``failures`` when a file fails to decode. A stop during the inference stops at once; one
    during the writing waits for the pair's files, metrics and entry."""
    try:
        left, right = read_image(pair.left), read_image(pair.right)
        gt = valid = None
        if pair.gt is not None:
            gt, valid = read_disparity(pair.gt)
    except (OSError, ValueError) as exc:
        failures.append(str(exc))
        tqdm.write(f"gwcnet predict: warning: {stem} skipped: {exc}", file=sys.stderr)
        return
    disp = predict(loaded.model, left, right, amp=amp)
    entry = {"left": str(pair.left), "right": str(pair.right), "outputs": []}
    with interrupts_deferred():
        if gt is not None:
            valid &= valid_mask(gt, loaded.model.maxdisp)
            (metrics,) = averager.update(disp, gt, valid)
            entry["gt"] = str(pair.gt)
            entry["metrics"] = metrics
            line = format_metrics(metrics) if metrics else "skipped (< 10% valid ground truth)"
            tqdm.write(f"{stem}: {line}")
        entry["outputs"] = [str(p) for p in write_prediction(out_dir, stem, disp, gt, valid)]
        report.append(entry)
