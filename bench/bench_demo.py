"""The Motorcycle demo pair through ``gwcnet.predict``: paths side by side, bf16 vs fp32.

Runs :func:`gwcnet.predict` on scikit-image's Middlebury Motorcycle pair exactly as ``gwcnet
demo`` does (741x500, padded to 752x512, GwcNet-gc, maxdisp 192) for each configuration:

``reference``  impl="reference" on the modules path (``fast=False``): the authors' computation
``modules``    impl="fused", ``fast=False`` (the default before the fast path)
``fast``       impl="fused", the default fast path

interleaved (one call of each per round, ``--reps`` rounds after one warm-up round), so a
machine whose load changes (other jobs) slows all of them alike; reports the median and
minimum seconds per call and each one's speed-up over ``reference``. Then (unless
``--no-bf16``) it runs the default path under bf16 autocast and reports its disparity against
the fp32 one (mean and max absolute difference, and the EPE of each against the ground truth,
which means something only for trained weights: ``--loadckpt`` or ``$GWCNET_WEIGHTS``; random
weights otherwise). ``fast_vs_reference_max_abs_px`` likewise: a freshly initialised network's
eval-mode costs are huge and its softmax flips between near-ties at rounding differences (the
paths' agreement is tested on the authors' conditioned weights, tests/test_model.py).

Writes ``<out-dir>/demo_<device>.json``.

Examples::

    python bench/bench_demo.py --reps 3                     # CPU, full size (minutes)
    python bench/bench_demo.py --device cuda --reps 10
    python bench/bench_demo.py --quick                      # half size, maxdisp 96
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path
from typing import List, Optional

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gwcnet  # noqa: E402
from gwcnet.model.checkpoint import load_model  # noqa: E402
from gwcnet.inference.demo import _upsample_disparity, load_motorcycle, resize  # noqa: E402
from gwcnet.inference.metrics import valid_mask  # noqa: E402
from gwcnet.inference.predict import predict  # noqa: E402
from gwcnet.model.pretrained import WEIGHTS_ENV  # noqa: E402
from result_files import result_stem  # noqa: E402  (bench/, this folder)

CONFIGS = {"reference": ("reference", False), "modules": ("fused", False), "fast": ("fused", True)}


def _model(args, device: torch.device) -> gwcnet.GwcNet:
    weights = args.loadckpt or os.environ.get(WEIGHTS_ENV)
    if weights:
        model = load_model(weights, impl="fused")
    else:
        torch.manual_seed(0)
        model = gwcnet.build_model("gwcnet-gc", args.maxdisp, "fused")
    return model.to(device).eval()


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--reps", type=int, default=3, help="timed rounds (default 3)")
    p.add_argument("--configs", default="reference,modules,fast")
    p.add_argument("--maxdisp", type=int, default=192)
    p.add_argument("--scale", type=float, default=1.0, help="as gwcnet demo --scale")
    p.add_argument("--loadckpt", help="trained weights (default $GWCNET_WEIGHTS, else random)")
    p.add_argument("--no-bf16", action="store_true",
                   help="skip the bf16 run (slow on CPUs without bfloat16 instructions)")
    p.add_argument("--quick", action="store_true", help="--scale 0.5 --maxdisp 96 --reps 1")
    p.add_argument("--out-dir", type=Path, help="default: bench/results/<device-slug>")
    args = p.parse_args(argv)
    if args.quick:
        args.scale, args.maxdisp, args.reps = 0.5, 96, 1
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    if not configs or any(c not in CONFIGS for c in configs):
        p.error(f"--configs: a comma-separated subset of {', '.join(CONFIGS)}")
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    left, right, gt = load_motorcycle()
    left, right = resize(left, args.scale), resize(right, args.scale)
    model = _model(args, device)
    h, w = left.shape[:2]
    print(f"torch {torch.__version__}, {device}, {torch.get_num_threads()} threads; "
          f"Motorcycle {w}x{h} (scale {args.scale:g}), maxdisp {model.maxdisp}, "
          f"load average {os.getloadavg()[0]:.1f}", flush=True)

    def run(config: str, amp: str = "none") -> tuple:
        impl, fast = CONFIGS[config]
        model.set_impl(impl).fast = fast
        _sync(device)
        start = time.perf_counter()
        disp = predict(model, left, right, amp=amp)
        _sync(device)
        return time.perf_counter() - start, disp

    times = {c: [] for c in configs}
    outputs = {}
    for round_ in range(args.reps + 1):  # round 0 warms up (allocator, autotuning, JIT)
        for c in configs:
            seconds, outputs[c] = run(c)
            if round_:
                times[c].append(seconds)
            print(f"  {'round ' + str(round_) if round_ else 'warm-up'}: {c} {seconds:.2f} s "
                  f"(load {os.getloadavg()[0]:.1f})", flush=True)
    rows = {}
    base = statistics.median(times["reference"]) if "reference" in times else None
    for c in configs:
        med = statistics.median(times[c])
        rows[c] = {"median_s": med, "min_s": min(times[c]), "times_s": times[c],
                   "speedup_vs_reference": base / med if base else None}
        print(f"{c:10} median {med:8.3f} s  min {min(times[c]):8.3f} s"
              + (f"  {base / med:5.2f}x reference" if base else ""))
    fp32 = outputs.get("fast")
    if fp32 is None:
        _, fp32 = run("fast")
    valid = valid_mask(gt, model.maxdisp / args.scale)
    full32 = _upsample_disparity(fp32, gt.shape, args.scale)
    numerics = {
        "epe_fp32": float(np.abs(full32 - gt)[valid].mean()),
        "weights": args.loadckpt or os.environ.get(WEIGHTS_ENV) or "random (untrained)",
    }
    if not args.no_bf16:
        run("fast", amp="bf16")  # warm-up (autotuning for the bf16 kernels)
        bf16_s, bf16 = run("fast", amp="bf16")
        diff = np.abs(bf16 - fp32)
        full16 = _upsample_disparity(bf16, gt.shape, args.scale)
        numerics.update({
            "bf16_s": bf16_s,
            "bf16_vs_fp32_mean_abs_px": float(diff.mean()),
            "bf16_vs_fp32_max_abs_px": float(diff.max()),
            "epe_bf16": float(np.abs(full16 - gt)[valid].mean()),
        })
    if len(configs) > 1 and "reference" in outputs:
        numerics["fast_vs_reference_max_abs_px"] = float(
            np.abs(outputs["reference"] - fp32).max())
    print("numerics: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}"
                                   for k, v in numerics.items()))
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    out = result_stem("demo", device.type, args.out_dir, args.quick).with_suffix(".json")
    env = {"torch": torch.__version__, "device_name": name, "threads": torch.get_num_threads(),
           "cpu": platform.processor() or platform.machine(), "size": [w, h],
           "scale": args.scale, "maxdisp": model.maxdisp, "reps": args.reps}
    out.write_text(json.dumps({"environment": env, "results": rows, "numerics": numerics},
                              indent=2) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
