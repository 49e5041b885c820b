"""``gwcnet export``: the eval-mode network as an ONNX file, a torch.export ``.pt2`` or an
AOTInductor package (:mod:`gwcnet.inference.export`)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Tuple

import torch

from ..inference.export import (AMP_MODES, FORMATS, ONNX_OPSET, SUFFIXES, export_aoti,
                                export_onnx, export_pt2, untrained_model)
from ..model.checkpoint import load_model
from ..model.network import DEFAULT_MAXDISP, MODEL_NAMES, GwcNet
from ..model.ops import IMPLS
from ..model.pretrained import WEIGHTS_ENV

__all__ = ["add_parser", "main"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``export`` on an argparse subparsers object."""
    parser = subparsers.add_parser(
        "export", help="export for deployment (ONNX, torch.export .pt2, AOTInductor)",
        description="Export GwcNet (eval mode) as a function (left, right) [B, 3, H, W] -> "
                    "disparity [B, H, W] of ImageNet-normalised images whose H and W are "
                    "multiples of 16.  Batch, height and width are dynamic unless fixed "
                    "with --batch / --height and --width.  See docs/export.md.")
    parser.add_argument("--format", choices=FORMATS, required=True,
                        help="onnx: ONNX file in standard operators; pt2: torch.export "
                             "ExportedProgram; aoti: AOTInductor package compiled for --device")
    parser.add_argument("--out", required=True, metavar="FILE",
                        help="output file (.onnx for onnx, .pt2 otherwise)")
    weights = parser.add_mutually_exclusive_group()
    weights.add_argument("--loadckpt", metavar="PATH",
                         help="checkpoint (authors' or gwcnet format); default $GWCNET_WEIGHTS")
    weights.add_argument("--untrained", action="store_true",
                         help="export random (seeded) weights, e.g. to test a deployment "
                              "pipeline; the output is meaningless")
    parser.add_argument("--model", choices=MODEL_NAMES, default=None,
                        help="network with --untrained (default gwcnet-gc); with a checkpoint, "
                             "checked against it")
    parser.add_argument("--maxdisp", type=int, default=None,
                        help=f"disparity range (default: the checkpoint's, else {DEFAULT_MAXDISP})")
    parser.add_argument("--impl", choices=IMPLS, default="fused",
                        help="cost-volume operators (default: %(default)s; 'reference' needs no "
                             "gwc_ops where a .pt2 is loaded, but is slower and, in ONNX, "
                             "unrolled per disparity)")
    parser.add_argument("--height", type=int, default=None,
                        help="fixed image height, a multiple of 16 (with --width)")
    parser.add_argument("--width", type=int, default=None,
                        help="fixed image width, a multiple of 16 (with --height)")
    parser.add_argument("--batch", type=int, default=None, help="fixed batch size")
    parser.add_argument("--device", default=None,
                        help="device of the exported program (default: cuda if available for "
                             "aoti, else cpu)")
    parser.add_argument("--amp", choices=AMP_MODES, default="none",
                        help="pt2 / aoti: bfloat16 autocast inside the program (default: "
                             "%(default)s)")
    parser.add_argument("--opset", type=int, default=ONNX_OPSET,
                        help="onnx: opset version (default: %(default)s, the lowest supported)")
    parser.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    parser.set_defaults(func=main)
    return parser


def _model_from_args(args: argparse.Namespace, device: torch.device) -> Tuple[GwcNet, str]:
    path = args.loadckpt or os.environ.get(WEIGHTS_ENV) or None
    if path is None:
        if not args.untrained:
            raise ValueError(f"give --loadckpt CHECKPOINT (or set ${WEIGHTS_ENV}), or "
                             "--untrained to export random weights")
        model = untrained_model(args.model or "gwcnet-gc", args.maxdisp or DEFAULT_MAXDISP,
                                args.impl)
        return model.to(device), ("UNTRAINED (random weights, "
                                  "gwcnet.inference.export.untrained_model)")
    model = load_model(path, impl=args.impl, map_location=device, maxdisp=args.maxdisp)
    if args.model is not None and args.model != model.name:
        raise ValueError(f"--model {args.model} but checkpoint {path} holds a {model.name}")
    return model, str(path)


def main(args: argparse.Namespace) -> int:
    """Run ``gwcnet export``; returns the exit status."""
    out = Path(args.out)
    if out.suffix != SUFFIXES[args.format]:
        raise ValueError(f"--out must end in {SUFFIXES[args.format]} for --format "
                         f"{args.format}; got {args.out}")
    if out.exists() and not args.force:
        raise ValueError(f"--out {args.out} exists; pass --force to overwrite it")
    if (args.height is None) != (args.width is None):
        raise ValueError("give both --height and --width (a fixed size) or neither (dynamic)")
    size = None if args.height is None else (args.height, args.width)
    if args.format == "onnx" and args.amp != "none":
        raise ValueError("--amp bf16 applies to pt2 / aoti; an ONNX file is float32")
    if args.device is not None:
        try:
            device = torch.device(args.device)
        except RuntimeError as exc:
            raise ValueError(f"--device {args.device!r} is not a torch device: {exc}") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"--device {args.device} but CUDA is not available here")
    else:
        cuda = args.format == "aoti" and torch.cuda.is_available()
        device = torch.device("cuda" if cuda else "cpu")
    model, weights = _model_from_args(args, device)
    shape = (f"{'B' if args.batch is None else args.batch} x 3 x "
             + ("H x W (dynamic)" if size is None else f"{size[0]} x {size[1]}"))
    print(f"exporting {model.name} (maxdisp {model.maxdisp}, impl {args.impl}) as {args.format} "
          f"for inputs {shape} on {device}; weights: {weights}", flush=True)
    kwargs = dict(batch=args.batch, size=size)
    if args.format == "onnx":
        export_onnx(model, out, opset_version=args.opset, **kwargs)
        load_hint = "onnxruntime.InferenceSession(path)"
    elif args.format == "pt2":
        export_pt2(model, out, amp=args.amp, **kwargs)
        load_hint = "import gwc_ops; torch.export.load(path).module()"
    else:
        export_aoti(model, out, amp=args.amp, **kwargs)
        load_hint = "import gwc_ops; torch._inductor.aoti_load_package(path)"
    print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB); load with: {load_hint}")
    if weights.startswith("UNTRAINED"):
        print("WARNING: the exported weights are UNTRAINED (random): its disparities are "
              "meaningless", file=sys.stderr)
    return 0
