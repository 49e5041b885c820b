"""The ``gwcnet train`` command: the authors' recipe on one CPU/GPU or many under ``torchrun``.

Defaults are the paper's: Adam (0.9, 0.999), learning rate 1e-3 divided by 2 at epochs 10, 12,
14 and 16 (``--lrepochs "10,12,14,16:2"``), 16 epochs, global batch 16, random 256x512 crops,
smooth-L1 on the pixels with ``0 < gt < maxdisp`` over the four outputs weighted 0.5, 0.5, 0.7,
1.0.  The data set defaults to the synthetic one, generated on the fly.

Distributed: ``torchrun --nproc_per_node N -m gwcnet train ...`` (any number of nodes) runs
DDP; ``--batch-size`` is the global batch.  The training loop, its checkpoints, resume and
limits are :class:`gwcnet.training.Trainer`'s.

Exit status (the convention of :mod:`gwcnet.cli`): 0 when the run ends (completed or
``--max-steps``; also a ``--resume`` of a run already there, which changes nothing), 1 when it
cannot go on (:class:`gwcnet.training.TrainingError`), 2 for a bad option or file, 128 + the
signal number after SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import signal

from ..device import AMP_DTYPES
from ..errors import EXIT_FAILURE, CommandError
from ..model.network import MODEL_NAMES
from ..model.ops import IMPLS
from ..training.run import run_training
from ..training import LATEST, TrainingError
from .args import (ArgumentParser, fraction, maxdisp_value, non_negative_int, positive_float,
                   positive_int)
from .options import add_data_arguments

__all__ = ["add_arguments", "add_parser", "parse_args", "main"]


# ---------------------------------------------------------------------------- command line

def _scale_range(text: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN,MAX such as 0.8,1.2, got {text!r}"
                                         ) from None
    if not 0 < lo <= hi:
        raise argparse.ArgumentTypeError(f"need 0 < MIN <= MAX, got {text!r}")
    return lo, hi


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``train`` options (also used by :func:`parse_args`)."""
    p.add_argument("--logdir", required=True,
                   help="folder for checkpoints, logs, steps.csv, summary.json, TensorBoard")
    add_data_arguments(p)
    g = p.add_argument_group("training data")
    g.add_argument("--trainlist", default=None,
                   help="training list file (default: discovered under --datapath)")
    g.add_argument("--testlist", default=None,
                   help="validation list file (default: the data set's validation split)")
    g.add_argument("--crop", default="256x512", help="random training crop HxW (multiples of 16)")
    g.add_argument("--synthetic-size", type=positive_int, default=4000,
                   help="synthetic scenes per epoch (default %(default)s)")
    g.add_argument("--color-jitter", action="store_true", help="photometric jitter")
    g.add_argument("--asymmetric", type=fraction, default=0.0, metavar="P",
                   help="probability that the right view gets its own colour jitter")
    g.add_argument("--eraser", type=fraction, default=0.0, metavar="P",
                   help="probability of occluding rectangles in the right view")
    g.add_argument("--scale", type=_scale_range, default=None, metavar="MIN,MAX",
                   help="random rescaling range, e.g. 0.8,1.2")
    g.add_argument("--max-bad-samples", type=non_negative_int, default=100,
                   help="stop when more unreadable samples were replaced (default 100)")

    g = p.add_argument_group("model")
    g.add_argument("--model", choices=MODEL_NAMES, default=None,
                   help="network (default: the checkpoint's, else gwcnet-gc)")
    g.add_argument("--maxdisp", type=maxdisp_value, default=None,
                   help="disparity range, a multiple of 16 (default: the checkpoint's, else 192)")
    g.add_argument("--impl", choices=IMPLS, default="fused",
                   help="cost-volume operators (default: %(default)s)")
    g.add_argument("--base-channels", type=positive_int, default=None,
                   help="width of the 3D network (paper 32; reduced variants 16, 8, 4, 2)")
    g.add_argument("--num-groups", type=positive_int, default=None, help="correlation groups")
    g.add_argument("--concat-channels", type=positive_int, default=None,
                   help="GwcNet-gc concatenation channels")
    g.add_argument("--loadckpt", default=None,
                   help="initial weights (fine-tuning, e.g. KITTI from Scene Flow); the "
                        "optimizer and schedule start fresh")
    g.add_argument("--activation-checkpointing", action="store_true",
                   help="recompute the activations of each block in the backward pass: much "
                        "less GPU memory for about one more forward pass per step")
    g.add_argument("--no-fast", action="store_true",
                   help="run the layers one by one as the authors' code does, not the default "
                        "fast path (same results; for comparisons)")

    g = p.add_argument_group("optimisation")
    g.add_argument("--lr", type=positive_float, default=1e-3,
                   help="base learning rate (default 1e-3)")
    g.add_argument("--lrepochs", default="10,12,14,16:2",
                   help="epochs at which the lr is divided, and the divisor (default %(default)s;"
                        " KITTI fine-tuning: 200:10)")
    g.add_argument("--epochs", type=positive_int, default=16, help="epochs (default 16)")
    g.add_argument("--batch-size", type=positive_int, default=16,
                   help="global batch size, split over the processes (default 16)")
    g.add_argument("--accum-steps", type=positive_int, default=1,
                   help="split each process's batch into this many sequential micro-batches")
    g.add_argument("--max-steps", "--steps", type=positive_int, default=None,
                   help="stop after this many steps in total (checkpoint and summary written)")
    g.add_argument("--amp", choices=tuple(AMP_DTYPES), default="none",
                   help="autocast: bf16, or fp16 with a grad scaler (default: none)")
    g.add_argument("--sync-bn", action="store_true",
                   help="SyncBatchNorm across processes (CUDA only)")
    g.add_argument("--seed", type=int, default=1, help="seed of init, data order, augmentation")
    g.add_argument("--deterministic", action="store_true",
                   help="deterministic algorithms (slower on the GPU)")
    g.add_argument("--max-nonfinite", type=non_negative_int, default=20,
                   help="stop after more consecutive non-finite steps (default 20)")
    g.add_argument("--device", default="auto",
                   help="auto (CUDA if available), cpu, cuda or cuda:N")

    g = p.add_argument_group("checkpoints and logging")
    g.add_argument("--resume", action="store_true",
                   help=f"continue from LOGDIR/{LATEST} if it exists")
    g.add_argument("--save-every", type=positive_int, default=1000,
                   help="checkpoint every N steps, besides every epoch (default 1000)")
    g.add_argument("--log-every", type=positive_int, default=20,
                   help="TensorBoard scalars and a log line every N steps (default 20)")
    g.add_argument("--image-every", type=positive_int, default=500,
                   help="TensorBoard images every N steps (default 500)")
    g.add_argument("--no-tensorboard", action="store_true", help="no TensorBoard logging")
    g.add_argument("--no-progress", action="store_true", help="no progress bar")

    g = p.add_argument_group("validation")
    g.add_argument("--no-val", action="store_true", help="no validation")
    g.add_argument("--val-every", type=positive_int, default=1,
                   help="validate every N epochs, and at the end (default 1)")
    g.add_argument("--val-samples", type=positive_int, default=None,
                   help="synthetic validation scenes (default 32) / first N samples of a "
                        "validation list (default all)")
    g.add_argument("--val-size", default=None,
                   help="HxW of synthetic validation scenes (default: the crop)")
    g.add_argument("--val-batch-size", type=positive_int, default=4)


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "train", help="train GwcNet",
        description="Train GwcNet (the paper's recipe by default) on the synthetic set or "
                    "Scene Flow / KITTI / Middlebury; one device, or DDP under torchrun.")
    add_arguments(p)
    p.set_defaults(func=main)
    return p


def parse_args(argv: list[str]) -> argparse.Namespace:
    p = ArgumentParser(prog="gwcnet train")
    add_arguments(p)
    return p.parse_args(argv)


def main(args: argparse.Namespace) -> int:
    try:
        summary = run_training(args)
    except TrainingError as exc:
        raise CommandError(str(exc), EXIT_FAILURE) from None
    if summary["status"] == "interrupted":
        # The shell's convention: 130 for SIGINT, 143 for SIGTERM (also when the signal went to
        # another process of a distributed run).
        return 128 + (summary["signal"] or signal.SIGTERM)
    return 0
