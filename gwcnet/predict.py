"""Inference: :func:`predict` (Python API) and the ``gwcnet predict`` subcommand.

:func:`predict` prepares images exactly as the authors' test code does: ``[0, 1]`` RGB, ImageNet
normalisation, then zero padding of the *normalised* image at the top and on the right up to a
multiple of 16 (their KITTI test set pads with ``np.lib.pad(..., mode="constant")`` the same
way); the network runs in eval mode under ``torch.no_grad`` and the output is cropped back to
the input size.
"""

from __future__ import annotations

import argparse
import glob
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn
from tqdm import tqdm

from .checkpoint import load_model
from .cli import (EXIT_FAILURE, CommandError, check_maxdisp_fits, maxdisp_value,
                  prepare_output_dir)
from .io import image_size, read_disparity, read_image, write_kitti_disparity, write_pfm
from .lists import read_list
from .metrics import MetricAverager, valid_mask
from .model import DEFAULT_MAXDISP, MODEL_NAMES, SIZE_MULTIPLE, build_model
from .ops import IMPLS
from .pretrained import DEFAULT_PRETRAINED, WeightsNotShipped, load_pretrained
from .transforms import normalize
from .utils import Interrupted, autocast, interrupts_deferred, resolve_device, write_json
from .visualize import write_disparity_image, write_error_image

__all__ = [
    "AMP_MODES",
    "WEIGHTS_ENV",
    "predict",
    "add_model_arguments",
    "model_from_args",
    "write_prediction",
    "add_parser",
    "main",
]

AMP_MODES = ("none", "bf16")
# Checkpoint used when --loadckpt is not given.
WEIGHTS_ENV = "GWCNET_WEIGHTS"

ImageLike = Union[np.ndarray, Tensor]


def _to_unit_batch(image: ImageLike, name: str, device: torch.device) -> Tuple[Tensor, bool]:
    """An image (batch) as float32 ``[B, 3, H, W]`` in ``[0, 1]`` on ``device``.

    Accepts numpy ``[H, W, 3]`` / ``[B, H, W, 3]`` or tensors ``[3, H, W]`` / ``[B, 3, H, W]``,
    uint8 (0..255) or floating point (0..1).  Returns the batch and whether the input had a
    batch dimension.
    """
    if isinstance(image, np.ndarray):
        if image.ndim not in (3, 4) or image.shape[-1] != 3:
            raise ValueError(f"{name}: numpy images must be [H, W, 3] or [B, H, W, 3] RGB, got "
                             f"shape {image.shape}")
        batched = image.ndim == 4
        t = torch.tensor(image, device=device)  # a copy: the input may be read-only
        t = t.permute(0, 3, 1, 2) if batched else t.permute(2, 0, 1)
    elif isinstance(image, Tensor):
        if image.dim() not in (3, 4) or image.shape[-3] != 3:
            raise ValueError(f"{name}: tensors must be [3, H, W] or [B, 3, H, W] RGB, got shape "
                             f"{list(image.shape)}")
        batched = image.dim() == 4
        t = image.to(device)
    else:
        raise TypeError(f"{name}: expected a numpy array or a torch tensor, got "
                        f"{type(image).__name__}")
    if not batched:
        t = t.unsqueeze(0)
    if t.numel() == 0:
        raise ValueError(f"{name}: the image is empty (shape {list(image.shape)})")
    if t.dtype == torch.uint8:
        return t.float() / 255.0, batched
    if not t.dtype.is_floating_point:
        raise TypeError(f"{name}: images must be uint8 (0..255) or floating point (0..1), got "
                        f"{t.dtype}")
    t = t.float()
    lo, hi = float(t.min()), float(t.max())
    # A 0..255 float image would be silently mis-normalised: refuse it instead.
    if not (0.0 <= lo and hi <= 1.0):
        raise ValueError(f"{name}: floating-point images must lie in [0, 1], got values in "
                         f"[{lo:g}, {hi:g}] (pass uint8 for 0..255 data)")
    return t, batched


def _normalise_and_pad(images: Tensor) -> Tuple[Tensor, int]:
    """ImageNet-normalise ``[B, 3, H, W]`` and zero-pad top and right to multiples of 16.

    Returns the padded batch and the number of rows added at the top.
    """
    h, w = images.shape[-2:]
    top = -h % SIZE_MULTIPLE
    right = -w % SIZE_MULTIPLE
    # F.pad order: (left, right, top, bottom) of the last two dimensions.
    return F.pad(normalize(images), (0, right, top, 0), mode="constant", value=0.0), top


def _model_device(model: nn.Module) -> torch.device:
    param = next(model.parameters(), None)
    return param.device if param is not None else torch.device("cpu")


def predict(model: nn.Module, left: ImageLike, right: ImageLike,
            device: Union[str, torch.device, None] = None,
            amp: Optional[str] = None) -> ImageLike:
    """Disparity of the left view of a rectified stereo pair.

    Args:
        model: a GwcNet (any module with the same ``forward(left, right) -> [.., [B, H, W]]``).
        left, right: the same shape; numpy ``[H, W, 3]`` / ``[B, H, W, 3]`` or tensors
            ``[3, H, W]`` / ``[B, 3, H, W]``; RGB, uint8 0..255 or float 0..1; any H, W.
        device: where to run; default the model's device.  A different device moves the model
            there (in place, as ``model.to`` does).
        amp: ``None``/"none" (float32) or "bf16" (``torch.autocast`` with bfloat16).

    Returns:
        float32 disparity ``[H, W]`` (or ``[B, H, W]`` for batched input) in pixels of the left
        image: a numpy array for numpy input, else a tensor on the compute device.  The model's
        train/eval mode is restored afterwards.
    """
    if device is None:
        dev = _model_device(model)
    else:
        dev = torch.device(device)
        model.to(dev)
    autocast(amp, dev, AMP_MODES)  # reject a bad amp value before any work
    left_t, batched = _to_unit_batch(left, "left", dev)
    right_t, _ = _to_unit_batch(right, "right", dev)
    if left_t.shape != right_t.shape:
        raise ValueError(f"left and right must have the same shape, got {tuple(left.shape)} and "
                         f"{tuple(right.shape)}")
    h, w = left_t.shape[-2:]
    left_p, top = _normalise_and_pad(left_t)
    right_p, _ = _normalise_and_pad(right_t)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad(), autocast(amp, dev, AMP_MODES):
            disp = model(left_p, right_p)[-1]
    finally:
        model.train(was_training)
    disp = disp[:, top:top + h, :w].float()
    if not batched:
        disp = disp[0]
    if isinstance(left, np.ndarray):
        return disp.cpu().numpy()
    return disp


# ------------------------------------------------------------------------------ shared CLI parts


def add_model_arguments(parser: argparse.ArgumentParser) -> None:
    """Options that choose and run the network (shared by ``predict`` and ``demo``)."""
    group = parser.add_argument_group("model")
    group.add_argument("--model", choices=MODEL_NAMES, default=None,
                       help="network; default: the checkpoint's, or gwcnet-gc without one")
    group.add_argument("--loadckpt", metavar="PATH", default=None,
                       help=f"checkpoint (authors' or gwcnet format); default ${WEIGHTS_ENV}, "
                            f"else the pretrained weights {DEFAULT_PRETRAINED} that ship with "
                            "gwcnet (random, UNTRAINED ones where none ship)")
    group.add_argument("--untrained", action="store_true",
                       help="random weights (seeded) instead of any checkpoint: for tests and "
                            "timing")
    group.add_argument("--maxdisp", type=maxdisp_value, default=None,
                       help="disparity range of the network, a multiple of 16 (default: the "
                            f"checkpoint's, else {DEFAULT_MAXDISP})")
    group.add_argument("--impl", choices=IMPLS, default="fused",
                       help="cost-volume operators (default: %(default)s)")
    group.add_argument("--device", default=None,
                       help="torch device, e.g. cpu, cuda, cuda:1 (default: cuda if available)")
    group.add_argument("--amp", choices=AMP_MODES, default="none",
                       help="mixed precision (default: %(default)s)")
    group.add_argument("--no-fast", action="store_true",
                       help="run the layers one by one as the authors' code does, not the "
                            "default fast path (same results; for comparisons)")
    group.add_argument("--cuda-graphs", action="store_true",
                       help="CUDA: capture the network once per input size and replay it "
                            "(faster for many images of one size)")


def configure_model(model: nn.Module, args: argparse.Namespace) -> nn.Module:
    """Applies ``--no-fast`` and ``--cuda-graphs`` (see :class:`gwcnet.GwcNet`) to ``model``."""
    model.fast = not getattr(args, "no_fast", False)
    model.cuda_graphs = getattr(args, "cuda_graphs", False)
    return model


@dataclass
class LoadedModel:
    """A model ready for :func:`predict` and a description of its weights."""

    model: nn.Module
    device: torch.device
    weights: str  # checkpoint path, "pretrained NAME", or "UNTRAINED (random initialisation)"
    trained: bool


def _warn_untrained(name: str) -> None:
    bar = "!" * 78
    print(f"{bar}\nWARNING: no trained weights: {name} runs with UNTRAINED random weights.\n"
          f"         Its disparities and every metric below are meaningless.\n{bar}",
          file=sys.stderr, flush=True)


def model_from_args(args: argparse.Namespace) -> LoadedModel:
    """The model of the command line, on ``--device``, in eval mode.

    Weights, first found: ``--loadckpt``, ``$GWCNET_WEIGHTS``, the pretrained
    :data:`~gwcnet.pretrained.DEFAULT_PRETRAINED` that ships with gwcnet (said on stderr);
    random ones with ``--untrained``, or where no pretrained weights ship (warning loudly on
    stderr either way).
    """
    device = resolve_device(args.device)
    untrained = getattr(args, "untrained", False)
    if untrained and args.loadckpt:
        raise CommandError("--untrained and --loadckpt exclude each other")
    path = None if untrained else args.loadckpt or os.environ.get(WEIGHTS_ENV) or None
    if path is None and not untrained:
        try:
            model = load_pretrained(DEFAULT_PRETRAINED, impl=args.impl, map_location=device,
                                    maxdisp=args.maxdisp)
        except WeightsNotShipped as exc:
            print(f"gwcnet: warning: no --loadckpt and no pretrained weights: {exc}. Falling "
                  f"back to random weights.", file=sys.stderr, flush=True)
        else:
            if args.model is not None and args.model != model.name:
                raise CommandError(f"--model {args.model} but the pretrained weights "
                                   f"{DEFAULT_PRETRAINED} are a {model.name}; pass --loadckpt, "
                                   f"or --untrained for random weights")
            print(f"gwcnet: no --loadckpt: using the pretrained weights {DEFAULT_PRETRAINED} "
                  f"({model.name}, maxdisp {model.maxdisp})", file=sys.stderr, flush=True)
            return LoadedModel(configure_model(model, args), device,
                               f"pretrained {DEFAULT_PRETRAINED}", True)
    if path is None:
        name = args.model or "gwcnet-gc"
        _warn_untrained(name)
        # Seeded, so that runs without weights are at least reproducible; fork_rng keeps the
        # caller's random state untouched.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(0)
            model = build_model(name, DEFAULT_MAXDISP if args.maxdisp is None else args.maxdisp,
                                args.impl)
        return LoadedModel(configure_model(model, args).to(device).eval(), device,
                           "UNTRAINED (random initialisation)", False)
    model = load_model(path, impl=args.impl, map_location=device, maxdisp=args.maxdisp)
    if args.model is not None and args.model != model.name:
        raise CommandError(f"--model {args.model} but checkpoint {path} holds a {model.name}")
    return LoadedModel(configure_model(model, args), device, str(path), True)


def write_prediction(out_dir: Path, stem: str, disp: np.ndarray,
                     gt: Optional[np.ndarray] = None, gt_valid: Optional[np.ndarray] = None,
                     vmax: Optional[float] = None) -> List[Path]:
    """Write ``{stem}_disp.pfm`` (float), ``{stem}_disp.png`` (KITTI 16-bit) and
    ``{stem}_color.png`` (colour map with bar, range ``[0, vmax]``, default the largest
    disparity) into ``out_dir``; with ground truth (``[H, W]`` and its validity mask) also
    ``{stem}_error.png``.  Returns the paths written."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{stem}_disp.pfm", out_dir / f"{stem}_disp.png",
             out_dir / f"{stem}_color.png"]
    write_pfm(paths[0], disp)
    write_kitti_disparity(paths[1], disp)
    write_disparity_image(paths[2], disp, vmax=vmax)
    if gt is not None:
        paths.append(out_dir / f"{stem}_error.png")
        write_error_image(paths[3], disp, gt, gt_valid)
    return paths


def format_metrics(m: dict) -> str:
    """One line: EPE in px, the rest in percent."""
    return (f"EPE {m['epe']:.3f} px  D1 {100 * m['d1']:.2f}%  bad-1 {100 * m['thres1']:.2f}%  "
            f"bad-2 {100 * m['thres2']:.2f}%  bad-3 {100 * m['thres3']:.2f}%")


# ---------------------------------------------------------------------------- gwcnet predict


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
        _warn_untrained(loaded.model.name)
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
