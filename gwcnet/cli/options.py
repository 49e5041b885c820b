"""Options that several commands share: which network and weights run (``predict``, ``demo``,
``evaluate``), and which data set is read (``train``, ``evaluate``, ``make-lists``)."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass

import torch
from torch import nn

from ..data.datasets import DATASETS
from ..device import resolve_device
from ..errors import CommandError
from ..inference.predict import AMP_MODES
from ..model.checkpoint import load_model
from ..model.network import DEFAULT_MAXDISP, MODEL_NAMES, build_model
from ..model.ops import IMPLS
from ..model.pretrained import DEFAULT_PRETRAINED, WEIGHTS_ENV, WeightsNotShipped, load_pretrained
from .args import maxdisp_value, non_negative_int

__all__ = ["add_model_arguments", "configure_model", "LoadedModel", "model_from_args",
           "warn_untrained", "add_data_arguments", "add_discovery_arguments"]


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


def warn_untrained(name: str) -> None:
    bar = "!" * 78
    print(f"{bar}\nWARNING: no trained weights: {name} runs with UNTRAINED random weights.\n"
          f"         Its disparities and every metric below are meaningless.\n{bar}",
          file=sys.stderr, flush=True)


def model_from_args(args: argparse.Namespace) -> LoadedModel:
    """The model of the command line, on ``--device``, in eval mode.

    Weights, first found: ``--loadckpt``, ``$GWCNET_WEIGHTS``, the pretrained
    :data:`~gwcnet.model.pretrained.DEFAULT_PRETRAINED` that ships with gwcnet (said on stderr);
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
        warn_untrained(name)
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


def add_data_arguments(parser: argparse.ArgumentParser) -> None:
    """Data set selection options shared by ``train`` and ``evaluate``."""
    g = parser.add_argument_group("data")
    g.add_argument("--dataset", choices=DATASETS, default="synthetic",
                   help="data set (default: synthetic, generated on the fly)")
    g.add_argument("--datapath", default=None, help="root folder of the data set")
    add_discovery_arguments(g)
    g.add_argument("--workers", type=non_negative_int, default=None,
                   help="data loading processes (default: 0 on the CPU, else up to 12)")


def add_discovery_arguments(parser) -> None:
    """``--pass``, ``--gt``, ``--resolution``: which variant of a data set discovery finds
    (for ``make-lists``, ``train`` and ``evaluate``); ``parser`` may be an argument group."""
    parser.add_argument("--pass", dest="pass_", choices=("finalpass", "cleanpass"),
                        default="finalpass", help="Scene Flow render pass (default: finalpass)")
    parser.add_argument("--gt", choices=("occ", "noc"), default="occ",
                        help="KITTI ground truth: all pixels (occ) or non-occluded (noc)")
    parser.add_argument("--resolution", choices=("Q", "H", "F"), default="Q",
                        help="MiddEval3 resolution (default: Q)")
