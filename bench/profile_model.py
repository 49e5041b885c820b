"""Where the time of a GwcNet step goes: device time per kernel family, modules vs fast path.

For each case (the bf16 training step, fp32 and bf16 inference) and each path of the fused
model (``modules``: ``fast=False``, the module-by-module forward; ``fast``: the default fast
path of gwcnet.model.layers) it runs ``--warmup`` steps, then profiles ``--steps`` steps with
torch.profiler and sums the self device time of every kernel into families:

``bn``           BatchNorm statistics, normalisation and backward (ATen's, cuDNN's, and the
                 fast path's Triton kernels)
``conv``         convolutions (cuDNN / CUTLASS kernels)
``layout``       memory-layout conversions and copies (cuDNN's nchwToNhwc / nhwcToNchw,
                 transposes, ``.contiguous()`` copies)
``gwc_ops``      the cost-volume and disparity-head kernels
``optimizer``    the Adam step (multi-tensor kernels)
``elementwise``  ReLU, additions, casts, fills, reductions
``other``        the rest

On the CPU (``--device cpu``, with ``--quick`` a smoke run of the script) the CPU operators'
self time is classified instead, by ATen operator name.

Prints one table (ms per step and share per family and case) and the top kernels of each case,
and writes ``profile.json`` in ``bench/results/<device-slug>/`` or ``--out-dir``.

Examples::

    python bench/profile_model.py                          # CUDA: B8 256x512 train, 960x512
    python bench/profile_model.py --quick --device cpu     # smoke run
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Dict, List, Optional

import torch
from torch.autograd import DeviceType
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gwcnet  # noqa: E402
from gwcnet.model.network import disparity_loss  # noqa: E402
from result_files import result_stem  # noqa: E402  (bench/, this folder)

FAMILIES = [
    ("gwc_ops", r"gwc_ops"),
    ("bn", r"batch_norm|batchnorm|welford|bn_fw|bn_bw|bn_b|_stats_partial|_stats_finalize|"
           r"_apply_kernel|_bwd_partial|_bwd_finalize|_bwd_elemt"),
    ("layout", r"nchwtonhwc|nhwctonchw|transpose|permute|copy_kernel|direct_copy|memcpy|"
               r"aten::copy_|aten::contiguous|aten::clone"),
    ("conv", r"conv|xmma|implicit|dgrad|wgrad|fprop|cutlass|gemm|sm90_|sm80_|cudnn|winograd|"
             r"mkldnn"),
    ("optimizer", r"multi_tensor|foreach|adam"),
    ("elementwise", r"elementwise|reduce_kernel|vectorized|unrolled|fill|threshold|relu|"
                    r"aten::add|aten::mul|clamp|aten::sum|aten::div|aten::sub|aten::where"),
]
_COMPILED = [(name, re.compile(rx)) for name, rx in FAMILIES]
PATHS = {"modules": False, "fast": True}


def family(name: str) -> str:
    low = name.lower()
    for fam, rx in _COMPILED:
        if rx.search(low):
            return fam
    return "other"


def _self_time_us(avg, cuda: bool) -> float:
    if not cuda:
        return avg.self_cpu_time_total
    for attr in ("self_device_time_total", "self_cuda_time_total"):
        if hasattr(avg, attr):
            return getattr(avg, attr)
    return 0.0


def _cases(args) -> List[dict]:
    if args.quick:
        return [
            dict(mode="train", precision="bf16", batch=1, height=64, width=128),
            dict(mode="infer", precision="fp32", batch=1, height=64, width=128),
            dict(mode="infer", precision="bf16", batch=1, height=64, width=128),
        ]
    return [
        dict(mode="train", precision="bf16", batch=8, height=256, width=512),
        dict(mode="infer", precision="fp32", batch=1, height=512, width=960),
        dict(mode="infer", precision="bf16", batch=1, height=512, width=960),
    ]


def _step_fn(model, case: dict, device: torch.device):
    gen = torch.Generator().manual_seed(0)
    b, h, w = case["batch"], case["height"], case["width"]
    left = torch.rand(b, 3, h, w, generator=gen).to(device)
    right = torch.roll(left, shifts=-8, dims=3)
    cast = torch.autocast(device.type, dtype=torch.bfloat16, enabled=case["precision"] == "bf16")
    if case["mode"] == "infer":
        model.eval()

        def step():
            with torch.inference_mode(), cast:
                model(left, right)

        return step
    model.train()
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)
    gt = (torch.rand(b, h, w, generator=gen) * model.maxdisp).to(device)

    def step():
        optimizer.zero_grad(set_to_none=True)
        with cast:
            preds = model(left, right)
        disparity_loss(preds, gt, model.maxdisp).backward()
        optimizer.step()

    return step


def profile_case(name: str, path: str, case: dict, device: torch.device, args) -> dict:
    torch.manual_seed(0)
    model = gwcnet.build_model(name, args.maxdisp, "fused", fast=PATHS[path]).to(device)
    step = _step_fn(model, case, device)
    cuda = device.type == "cuda"
    for _ in range(args.warmup):
        step()
    if cuda:
        torch.cuda.synchronize()
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    with profile(activities=activities) as prof:
        for _ in range(args.steps):
            step()
        if cuda:
            torch.cuda.synchronize()
    families: Dict[str, dict] = {fam: {"ms": 0.0, "count": 0} for fam, _ in FAMILIES}
    families["other"] = {"ms": 0.0, "count": 0}
    kernels = []
    for avg in prof.key_averages():
        if cuda and avg.device_type != DeviceType.CUDA:
            continue
        if not cuda and (not avg.key.startswith(_CPU_OPS) or avg.key in _CPU_WRAPPERS):
            continue
        ms = _self_time_us(avg, cuda) / 1e3 / args.steps
        if ms <= 0:
            continue
        fam = family(avg.key)
        families[fam]["ms"] += ms
        families[fam]["count"] += avg.count / args.steps
        kernels.append({"name": avg.key[:160], "family": fam, "ms": ms,
                        "count": avg.count / args.steps})
    total = sum(f["ms"] for f in families.values())
    for f in families.values():
        f["pct"] = 100 * f["ms"] / total if total else 0.0
    kernels.sort(key=lambda k: -k["ms"])
    del model, step
    if cuda:
        torch.cuda.empty_cache()
    return {"path": path, **case, "model": name, "maxdisp": args.maxdisp, "steps": args.steps,
            "total_ms": total, "families": families, "top": kernels[:args.top]}


# Operator namespaces that do the CPU's work (the profile also lists Python-level wrappers).
_CPU_OPS = ("aten::", "mkldnn::", "gwc_ops::")
# Composite ATen operators whose self time is their children's bookkeeping on the CPU.
_CPU_WRAPPERS = {"aten::convolution", "aten::_convolution", "aten::conv2d", "aten::conv3d",
                 "aten::batch_norm", "aten::_batch_norm_impl_index", "aten::conv_transpose3d"}


def _print(results: List[dict]) -> None:
    fams = [f for f, _ in FAMILIES] + ["other"]
    cols = [f"{r['path']} {r['mode']} {r['precision']}" for r in results]
    width = max(16, *(len(c) for c in cols))
    print(f"{'ms per step':12}" + "".join(f"{c:>{width + 2}}" for c in cols))
    for fam in fams + ["total"]:
        cells = []
        for r in results:
            if fam == "total":
                cells.append(f"{r['total_ms']:.2f}")
            else:
                f = r["families"][fam]
                cells.append(f"{f['ms']:.2f} ({f['pct']:.0f}%)")
        print(f"{fam:12}" + "".join(f"{c:>{width + 2}}" for c in cells))
    for r in results:
        print(f"\ntop kernels: {r['path']} {r['mode']} {r['precision']} B{r['batch']} "
              f"{r['width']}x{r['height']}")
        for k in r["top"]:
            print(f"  {k['ms']:8.3f} ms {k['count']:6.0f}x  {k['family']:11} {k['name'][:100]}")


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--model", default="gwcnet-gc", choices=gwcnet.MODEL_NAMES)
    p.add_argument("--maxdisp", type=int, default=None, help="default 192 (48 with --quick)")
    p.add_argument("--paths", default="modules,fast", help="comma-separated: modules, fast")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--steps", type=int, default=3)
    p.add_argument("--top", type=int, default=12, help="kernels listed per case")
    p.add_argument("--quick", action="store_true", help="tiny cases (smoke run)")
    p.add_argument("--out-dir", type=Path, help="default: bench/results/<device-slug>")
    args = p.parse_args(argv)
    args.maxdisp = args.maxdisp or (48 if args.quick else 192)
    paths = [t.strip() for t in args.paths.split(",") if t.strip()]
    if not paths or any(t not in PATHS for t in paths):
        p.error(f"--paths: a comma-separated subset of {', '.join(PATHS)}; got {args.paths!r}")
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu"
    out = result_stem("profile", device.type, args.out_dir, args.quick).with_suffix(".json")
    env = {"torch": torch.__version__, "cuda": torch.version.cuda, "device_name": name,
           "cudnn": torch.backends.cudnn.version() if torch.backends.cudnn.is_available()
           else None}
    results = []
    for case in _cases(args):
        for path in paths:
            results.append(profile_case(args.model, path, case, device, args))
            r = results[-1]
            print(f"  {path} {case['mode']} {case['precision']}: {r['total_ms']:.2f} ms of "
                  f"{'kernels' if device.type == 'cuda' else 'CPU operators'} per step",
                  flush=True)
            # After every case, so a run stopped by a time limit keeps what it measured.
            out.write_text(json.dumps({"environment": env, "results": results}, indent=2)
                           + "\n")
    print()
    _print(results)
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
