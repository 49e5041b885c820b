"""``gwcnet predict``: disparity maps for stereo pairs named as files, folders, glob patterns or
a list file, and from them (with a calibration) metric depth, coloured point clouds and their
pictures, and confidence maps and masks; every pair and option is checked before the first
pair runs.

A :class:`~gwcnet.inference.predictor.StereoPredictor` runs the pairs in a pipeline
(:func:`~gwcnet.inference.pipeline.run_pipeline`): the next pairs are decoded and the last
ones written in background threads while the network runs, so a sequence of frames keeps the
model (and its CUDA graph) busy; the rate is printed at the end."""

from __future__ import annotations

import argparse
import contextlib
import glob
import math
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Optional, Sequence, Tuple

import numpy as np
import torch
from tqdm import tqdm

from ..data.calib import UNITS, Calibration, read_calibration
from ..data.io import (CalibFileError, image_size, read_disparity, read_image, write_image,
                       write_pfm)
from ..data.lists import read_list
from ..errors import EXIT_FAILURE, CommandError, Interrupted
from ..files import prepare_output_dir, write_json
from ..inference.confidence import DEFAULT_LR_THRESHOLD
from ..inference.depth import write_depth
from ..inference.metrics import MetricAverager, format_metrics, valid_mask
from ..inference.pipeline import run_pipeline
from ..inference.pointcloud import write_cloud_image, write_ply
from ..inference.predict import OUTPUTS, write_prediction
from ..inference.predictor import StereoPredictor, StereoResult
from ..inference.visualize import write_disparity_image
from ..lock import FolderLock
from ..signals import interrupts_deferred
from .args import (check_maxdisp_fits, finite_float, non_negative_float, positive_float,
                   positive_int, share)
from .options import LoadedModel, add_model_arguments, model_from_args, warn_untrained

__all__ = ["Pair", "collect_pairs", "check_pairs", "calibration_from_args", "add_parser",
           "main"]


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


def _pair_problem(pair: Pair, maxdisp: Optional[int],
                  calibration: Optional[Calibration]) -> Optional[str]:
    """What is wrong with the files of ``pair`` (None if nothing), from the image headers,
    the ground truth and the calibration's image size."""
    try:
        (h, w), (hr, wr) = image_size(pair.left), image_size(pair.right)
        if (h, w) != (hr, wr):
            return f"{pair.left} is {w}x{h} but {pair.right} is {wr}x{hr}"
        if calibration is not None:
            calibration.check_size(h, w, str(pair.left))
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


def check_pairs(pairs: Sequence[Pair], maxdisp: Optional[int] = None,
                calibration: Optional[Calibration] = None) -> None:
    """Check every pair before any is run: the files exist and decode as images of equal
    size (the calibration's, where it says), the ground truth reads and has that size, and
    ``maxdisp`` (if given) does not exceed the padded width.

    Raises:
        CommandError: naming the first problem and the number of bad pairs.
    """
    problems = [msg for msg in (_pair_problem(p, maxdisp, calibration) for p in pairs)
                if msg is not None]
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


# ------------------------------------------------------------------------ options and checks

_PLAIN_CALIB = ("focal", "baseline", "cx", "cy", "doffs", "unit")


def calibration_from_args(args: argparse.Namespace) -> Optional[Calibration]:
    """The calibration of ``--calib FILE`` or of ``--focal``/``--baseline`` [``--cx``,
    ``--cy``, ``--doffs``, ``--unit``]; None without either.

    Raises:
        CommandError: both ways given, one of ``--focal``/``--baseline`` without the other,
            or a file that is missing or malformed (one line naming the option and the file).
    """
    plain = [f"--{name}" for name in _PLAIN_CALIB if getattr(args, name) is not None]
    if args.calib is not None:
        if plain:
            raise CommandError(f"give --calib or --focal/--baseline, not both (got --calib and "
                               f"{', '.join(plain)})")
        try:
            return read_calibration(args.calib)
        except FileNotFoundError:
            raise CommandError(f"--calib {args.calib}: file not found") from None
        except (CalibFileError, ValueError) as exc:
            raise CommandError(f"--calib {exc}") from None
        except OSError as exc:
            raise CommandError(f"--calib {args.calib}: {exc.strerror or exc}") from None
    if not plain:
        return None
    missing = [name for name in ("--focal", "--baseline") if name not in plain]
    if missing:
        raise CommandError(f"{', '.join(plain)} without {' and '.join(missing)}: a calibration "
                           f"is --calib FILE, or --focal F --baseline B [--cx --cy --doffs "
                           f"--unit]")
    return Calibration(focal=args.focal, baseline=args.baseline, cx=args.cx, cy=args.cy,
                       doffs=0.0 if args.doffs is None else args.doffs,
                       unit=args.unit or "m", source="--focal/--baseline")


def _check_outputs(args: argparse.Namespace, calibration: Optional[Calibration]) -> None:
    """Refuse option combinations that cannot work, before any work."""
    uses = [f"--{name.replace('_', '-')}" for name in ("depth", "ply", "render", "max_depth")
            if getattr(args, name) not in (None, False)]
    if uses and calibration is None:
        raise CommandError(f"{' and '.join(uses)} need(s) a calibration: --calib FILE "
                           f"(Middlebury calib.txt or KITTI calib_cam_to_cam.txt), or --focal "
                           f"F --baseline B")
    if calibration is not None and not uses:
        raise CommandError("a calibration is given but nothing uses it: add --depth, --ply or "
                           "--render")
    if args.max_entropy is not None and args.keep is not None:
        raise CommandError("give --max-entropy or --keep, not both")
    if args.lr_threshold is not None and not args.lr_check:
        raise CommandError("--lr-threshold needs --lr-check")


def _output_names(text: str) -> Tuple[str, ...]:
    """argparse type of ``--outputs``: names of OUTPUTS, comma-separated, or ``none``."""
    if text.strip() == "none":
        return ()
    names = tuple(n.strip() for n in text.split(","))
    unknown = [n for n in names if n not in OUTPUTS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"expected a comma list of {', '.join(OUTPUTS)}, or "
                                         f"none; got {text!r}")
    return names


def _masked(args: argparse.Namespace) -> bool:
    """Whether a confidence mask applies (to depth and the cloud; written as NAME_mask.png)."""
    return args.max_entropy is not None or args.keep is not None or args.lr_check


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``predict`` on an argparse subparsers object."""
    parser = subparsers.add_parser(
        "predict", help="disparity maps for stereo pairs",
        description="Predict disparity for one or many rectified stereo pairs of any size. "
                    "Writes per pair NAME_disp.pfm (float), NAME_disp.png (KITTI 16-bit), "
                    "NAME_color.png and, with ground truth, NAME_error.png plus its metrics "
                    "(over pixels with 0 < gt < maxdisp, as the authors). With a calibration: "
                    "metric depth (--depth), a coloured point cloud (--ply) and its picture "
                    "(--render); --confidence, --max-entropy/--keep and --lr-check give "
                    "confidence maps and a mask that depth and the cloud keep to.")
    src = parser.add_argument_group("input")
    src.add_argument("--left", help="left image, a folder of frames, or a quoted glob pattern "
                                    "(sorted)")
    src.add_argument("--right", help="right image, folder or glob pattern, matched by sorted "
                                     "order")
    src.add_argument("--gt", help="ground-truth disparity (.pfm or KITTI .png), or a pattern")
    src.add_argument("--list", help="file of lines 'left right [gt]' ('#' starts a comment)")
    src.add_argument("--root", default=".", help="folder that --list paths are relative to "
                                                 "(default: the current one)")
    add_model_arguments(parser)
    cal = parser.add_argument_group(
        "calibration", "rectified geometry for depth and 3D: a file, or the numbers")
    cal.add_argument("--calib", metavar="FILE",
                     help="Middlebury calib.txt (depth in mm) or KITTI calib_cam_to_cam.txt "
                          "(P_rect_02/03; depth in m), told apart by content")
    cal.add_argument("--focal", type=positive_float, metavar="F", help="focal length, pixels")
    cal.add_argument("--baseline", type=positive_float, metavar="B",
                     help="distance between the camera centres, in --unit")
    cal.add_argument("--cx", type=finite_float,
                     help="principal point x, pixels (default: the image centre)")
    cal.add_argument("--cy", type=finite_float,
                     help="principal point y, pixels (default: the image centre)")
    cal.add_argument("--doffs", type=finite_float,
                     help="cx of the right view minus cx of the left, pixels (default 0)")
    cal.add_argument("--unit", choices=tuple(UNITS), help="unit of --baseline and of depth "
                                                          "(default m)")
    out3d = parser.add_argument_group("3D outputs (need a calibration)")
    out3d.add_argument("--depth", action="store_true",
                       help="write NAME_depth.pfm (float, the baseline's unit, NaN invalid), "
                            "NAME_depth.png (16-bit mm, 0 invalid) and NAME_depth_color.png")
    out3d.add_argument("--ply", action="store_true",
                       help="write NAME.ply, the valid pixels as a coloured binary PLY point "
                            "cloud (left camera frame: x right, y down, z forward)")
    out3d.add_argument("--render", action="store_true",
                       help="write NAME_cloud.png, a picture of the point cloud seen from the "
                            "upper left")
    out3d.add_argument("--max-depth", type=positive_float, metavar="Z",
                       help="depths beyond Z (the baseline's unit) are invalid")
    conf = parser.add_argument_group(
        "confidence", "the entropy of each pixel's disparity distribution, and a mask that "
                      "depth and the cloud keep to (written as NAME_mask.png)")
    conf.add_argument("--confidence", action="store_true",
                      help="write NAME_entropy.pfm (nats: 0 certain, log(maxdisp) uniform) "
                           "and its picture NAME_confidence.png")
    conf.add_argument("--max-entropy", type=non_negative_float, metavar="E",
                      help="mask out pixels of entropy above E nats")
    conf.add_argument("--keep", type=share, metavar="R",
                      help="mask out all but the share R in (0, 1] of the pixels, those of "
                           "lowest entropy")
    conf.add_argument("--lr-check", action="store_true",
                      help="mask out pixels whose disparity disagrees with the right view's "
                           "(the network run on the mirrored pair: about twice the work)")
    conf.add_argument("--lr-threshold", type=positive_float, metavar="PX",
                      help=f"largest left-right disagreement kept, pixels (default "
                           f"{DEFAULT_LR_THRESHOLD:g})")
    parser.add_argument("--outputs", type=_output_names, default=OUTPUTS, metavar="LIST",
                        help=f"which disparity files to write per pair, a comma list of "
                             f"{', '.join(OUTPUTS)} (error: with --gt), or none (default: all; "
                             f"the PNGs are most of the writing time)")
    parser.add_argument("--io-threads", type=positive_int, default=None, metavar="N",
                        help="threads writing outputs (half as many decode inputs) beside the "
                             "network (default: min(8, CPU count))")
    parser.add_argument("--out", default="predictions", help="output folder (default: "
                                                             "%(default)s)")
    parser.set_defaults(func=main)
    return parser


# ----------------------------------------------------------------------------------- the run

@dataclass
class _Frame:
    """A predicted pair on its way to the writers."""

    pair: Pair
    stem: str
    left: np.ndarray
    result: StereoResult
    gt: Optional[np.ndarray]
    gt_valid: Optional[np.ndarray]


def _decode(item: Tuple[Pair, str]) -> Any:
    """(left, right, gt, gt_valid) of a (pair, stem), or the message why a file fails to decode
    (the pair is skipped and reported, as before the pipeline)."""
    pair = item[0]
    try:
        left, right = read_image(pair.left), read_image(pair.right)
        gt = valid = None
        if pair.gt is not None:
            gt, valid = read_disparity(pair.gt)
    except (OSError, ValueError) as exc:
        return str(exc)
    return left, right, gt, valid


def _write_frame(args: argparse.Namespace, out_dir: Path, maxdisp: int,
                 calibration: Optional[Calibration], frame: _Frame) -> Tuple[dict, _Frame]:
    """Write every output of one pair (the disparity files first, as before); returns its
    report entry (without metrics) and the frame."""
    r, stem = frame.result, frame.stem
    paths = write_prediction(out_dir, stem, r.disparity, frame.gt, frame.gt_valid,
                             outputs=args.outputs)
    entry: dict = {"left": str(frame.pair.left), "right": str(frame.pair.right)}
    if args.confidence:
        paths.append(out_dir / f"{stem}_entropy.pfm")
        write_pfm(paths[-1], r.entropy)
        paths.append(out_dir / f"{stem}_confidence.png")
        write_disparity_image(paths[-1], r.entropy, vmin=0.0, vmax=math.log(maxdisp))
    if _masked(args):
        paths.append(out_dir / f"{stem}_mask.png")
        write_image(paths[-1], np.where(r.mask, 255, 0).astype(np.uint8))
        entry["kept"] = float(r.mask.mean())
    if calibration is not None:
        entry["valid_depth"] = float(r.valid.mean())
        if args.depth:
            paths += write_depth(out_dir, stem, r.depth, r.valid, calibration, args.max_depth)
        if args.ply:
            paths.append(out_dir / f"{stem}.ply")
            write_ply(paths[-1], r.points, r.colors, comments=[
                f"gwcnet predict: {frame.pair.left}", f"unit {calibration.unit}",
                "frame: left camera, x right, y down, z forward"])
            entry["points"] = int(len(r.points))
        if args.render:
            paths.append(out_dir / f"{stem}_cloud.png")
            write_cloud_image(paths[-1], r.points, r.colors, r.disparity.shape)
    entry["outputs"] = [str(p) for p in paths]
    return entry, frame


def _default_io_threads() -> int:
    return max(1, min(8, os.cpu_count() or 1))


def main(args: argparse.Namespace) -> int:
    """Run ``gwcnet predict``; returns the exit status.

    Every pair and option is checked before the first pair runs; ``OUT/predictions.json``
    records what was done (``"status"``: running, completed, failed or interrupted), also
    when a pair fails to decode (it is skipped and reported: exit status 1), a write fails
    (status 1) or the run is interrupted: it lists exactly the pairs whose outputs were all
    written.
    """
    pairs = collect_pairs(args)
    calibration = calibration_from_args(args)
    _check_outputs(args, calibration)
    check_pairs(pairs, args.maxdisp, calibration)
    loaded = model_from_args(args)
    out_dir = prepare_output_dir(args.out)
    # One predict (or other gwcnet command) at a time: two would write the same files.
    with FolderLock(out_dir, "predict", option="--out"):
        return _predict_into(args, pairs, calibration, loaded, out_dir)


def _predict_into(args: argparse.Namespace, pairs: List[Pair],
                  calibration: Optional[Calibration], loaded: LoadedModel,
                  out_dir: Path) -> int:
    """The pairs of :func:`main` once the output folder ``out_dir`` is this process's."""
    print(f"model {loaded.model.name}, maxdisp {loaded.model.maxdisp}, impl {args.impl}, "
          f"device {loaded.device}, amp {args.amp}; weights: {loaded.weights}", flush=True)
    if calibration is not None:
        c = calibration
        print(f"calibration {c.source}: focal {c.focal:g} px, baseline {c.baseline:g} {c.unit}, "
              f"doffs {c.doffs:g} px; depth in {c.unit}", flush=True)
    predictor = StereoPredictor(
        loaded.model, device=loaded.device, amp=args.amp, calibration=calibration,
        confidence=args.confidence, max_entropy=args.max_entropy, keep=args.keep,
        lr_check=args.lr_check,
        lr_threshold=DEFAULT_LR_THRESHOLD if args.lr_threshold is None else args.lr_threshold,
        max_depth=args.max_depth)
    if loaded.device.type == "cuda" and len(pairs) > 1:
        # A sequence repeats a few sizes: cuDNN's autotuning pays for itself after a frame.
        torch.backends.cudnn.benchmark = True
    maxdisp = loaded.model.maxdisp
    averager = MetricAverager()
    report: List[dict] = []
    failures: List[str] = []
    json_path = out_dir / "predictions.json"
    bar = tqdm(total=len(pairs), desc="predict", unit="pair", disable=len(pairs) == 1)
    times: List[float] = []

    def write_report(status: str) -> None:
        summary = averager.summary() if averager.count else None
        write_json(json_path, {
            "status": status, "weights": loaded.weights, "trained": loaded.trained,
            "model": loaded.model.name, "maxdisp": maxdisp,
            "pairs_total": len(pairs), "pairs": report, "failed": failures, "mean": summary,
            "skipped": averager.skipped})

    def compute(index: int, item: Tuple[Pair, str], data: Any) -> Optional[_Frame]:
        pair, stem = item
        if isinstance(data, str):
            failures.append(data)
            tqdm.write(f"gwcnet predict: warning: {stem} skipped: {data}", file=sys.stderr)
            bar.update(1)
            return None
        left, right, gt, gt_valid = data
        if gt is not None:
            gt_valid = gt_valid & valid_mask(gt, maxdisp)
        return _Frame(pair, stem, left, predictor(left, right), gt, gt_valid)

    def write(index: int, frame: _Frame) -> Tuple[dict, _Frame]:
        return _write_frame(args, out_dir, maxdisp, calibration, frame)

    def done(index: int, written: Tuple[dict, _Frame]) -> None:
        entry, frame = written
        # The pair's metrics and entry land together, or (on a stop) neither.
        with interrupts_deferred():
            if frame.gt is not None:
                (metrics,) = averager.update(frame.result.disparity, frame.gt, frame.gt_valid)
                entry["gt"] = str(frame.pair.gt)
                entry["metrics"] = metrics
                line = (format_metrics(metrics) if metrics
                        else "skipped (< 10% valid ground truth)")
                if metrics and _masked(args):
                    kept = frame.result.mask & frame.gt_valid
                    err = np.abs(frame.result.disparity - frame.gt)[kept]
                    entry["epe_kept"] = float(err.mean()) if err.size else None
                    line += (f"  kept {100 * entry['kept']:.1f}%: EPE "
                             f"{entry['epe_kept']:.3f} px" if err.size else "")
                tqdm.write(f"{frame.stem}: {line}")
            report.append(entry)
            times.append(time.perf_counter())
            bar.update(1)

    io_threads = args.io_threads or _default_io_threads()
    write_report("running")
    start = time.perf_counter()
    try:
        run_pipeline(list(zip(pairs, _output_stems(pairs))), _decode, compute, write, done,
                     readers=max(1, io_threads // 2), writers=io_threads)
    except KeyboardInterrupt as exc:
        bar.close()
        write_report("interrupted")
        raise Interrupted(getattr(exc, "signum", signal.SIGINT),
                          f"{len(report)} of {len(pairs)} pair(s) done; their outputs and "
                          f"{json_path} were written") from None
    except BaseException:
        bar.close()
        # On a full disk the report may fail as well: the first error is the one to tell.
        with contextlib.suppress(OSError):
            write_report("failed")
        raise
    bar.close()
    elapsed = time.perf_counter() - start
    write_report("failed" if failures else "completed")
    rate = f"{len(report) / elapsed:.2f} pairs/s" if elapsed > 0 else "-"
    if len(times) > 2:
        # From the first pair done on: without the start (first decode, warm-up, capture).
        rate += f", {(len(times) - 1) / (times[-1] - times[0]):.2f} pairs/s after the first"
    print(f"{len(report)} pair(s) in {elapsed:.1f} s ({rate}; {elapsed / len(pairs):.2f} "
          f"s/pair); outputs in {out_dir}/")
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
