"""Benchmark of the whole GwcNet model: inference and training step, fused vs reference ops.

For each model, impl ("fused" / "reference"), variant and precision (fp32 / bf16 autocast) it
measures

* inference (eval mode, ``torch.inference_mode``) at each ``--infer-sizes`` (batch 1), and
* one training step (train mode, forward + the authors' four-output smooth-L1 loss + backward
  + Adam step) at ``--train-size`` for each ``--train-batches``,

and reports the median wall time per call, the first call's time (cuDNN autotuning, Triton
compilation; for ``compile`` the compilation) and the peak allocated GPU memory of the timed
calls (``torch.cuda.max_memory_allocated``, so model, gradients and Adam state are included for
training). A configuration that runs out of GPU memory is recorded as ``oom`` and the run goes
on; any other failure of a configuration is recorded as ``error`` (and makes the exit status 1).

Rows with ``impl`` "reference" are the baseline: the plain-PyTorch operators on the modules
path (``fast=False``), the authors' computation. Rows with ``impl`` "fused" and no ``variant``
are the default model as users get it (``build_model(...)``: fused operators, the fast path of
gwcnet.model.layers); other settings of the fused model carry a ``variant``:

``modules``     ``fast=False``: the modules one by one (the default before the fast path)
``checkpoint``  ``activation_checkpointing=True``: activation checkpointing (training rows only)
``cudagraph``   ``cuda_graphs=True``: CUDA graph replay (inference rows only, CUDA only)
``compile``     ``torch.compile(model)`` of the default model (only when asked for:
                ``--variants default,compile``; the first call compiles for minutes)

The ``x ref`` columns of the table divide each row's time by the reference impl's fp32 row
and its peak memory by the reference row of the same precision.

Results: a table on stdout, and ``model.csv`` / ``.json`` (``--quick``: ``model-quick``) with the
environment (torch, CUDA, cuDNN, device, settings, commit) in ``bench/results/<device-slug>/``
or ``--out-dir``.

Examples::

    python bench/bench_model.py                       # full run on cuda if available
    python bench/bench_model.py --quick --device cpu  # tiny smoke run
    python bench/bench_model.py --impls fused --precisions bf16 --train-batches 8
    python bench/bench_model.py --impls fused --variants default,compile --modes infer
"""

from __future__ import annotations

import argparse
import csv
import gc
import json
import platform
import re
import statistics
import sys
import time
import traceback
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, List, Optional, Tuple

import torch

# Benchmark the checkout this script lives in, installed or not.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gwcnet  # noqa: E402
from result_files import device_dir, device_name, source_commit  # noqa: E402  (bench/, this folder)
from gwcnet.model.network import disparity_loss  # noqa: E402
from gwcnet.model.ops import IMPLS  # noqa: E402

PRECISIONS = ("fp32", "bf16")
# "default" on the command line; "" in the results (the default path carries no variant).
VARIANTS = ("default", "modules", "checkpoint", "cudagraph", "compile")
_DEFAULT_VARIANTS = ["default", "modules", "checkpoint", "cudagraph"]
_MODE_ONLY = {"checkpoint": "train", "cudagraph": "infer"}
# Sizes are (H, W); on the command line they are written WxH.
_DEFAULTS = {
    "infer_sizes": [(512, 960), (384, 1248)],
    "train_size": (256, 512),
    "train_batches": [2, 8],
    "maxdisp": 192,
    "reps": 20,
    "warmup": 5,
}
_QUICK_DEFAULTS = {
    "infer_sizes": [(64, 128)],
    "train_size": (64, 128),
    "train_batches": [1],
    "maxdisp": 48,
    "reps": 2,
    "warmup": 1,
}


@dataclass
class Result:
    model: str
    impl: str
    variant: str  # "" for the default path (see the module doc)
    precision: str
    mode: str  # "infer" or "train"
    batch: int
    height: int
    width: int
    maxdisp: int
    status: str  # "ok", "oom" or "error"
    median_ms: Optional[float] = None
    min_ms: Optional[float] = None
    max_ms: Optional[float] = None
    peak_mem_mib: Optional[float] = None
    first_s: Optional[float] = None  # the first call (autotuning, compilation)
    reps: int = 0
    error: str = ""


def _parse_size(text: str) -> Tuple[int, int]:
    """"WxH" -> (H, W)."""
    match = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if not match:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, e.g. 960x512; got {text!r}")
    return int(match.group(2)), int(match.group(1))


def _parse_list(choices: Tuple[str, ...]) -> Callable[[str], List[str]]:
    def parse(text: str) -> List[str]:
        items = [t.strip() for t in text.split(",") if t.strip()]
        bad = [t for t in items if t not in choices]
        if bad or not items:
            raise argparse.ArgumentTypeError(
                f"expected a comma-separated subset of {', '.join(choices)}; got {text!r}"
            )
        return items

    return parse


def _parse_args(argv: Optional[List[str]]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument(
        "--models", type=_parse_list(gwcnet.MODEL_NAMES), default=list(gwcnet.MODEL_NAMES)
    )
    p.add_argument("--impls", type=_parse_list(IMPLS), default=list(IMPLS))
    p.add_argument(
        "--variants", type=_parse_list(VARIANTS), default=list(_DEFAULT_VARIANTS),
        help="variants of the fused model (default: default,modules,checkpoint,cudagraph; "
        "compile on request); reference rows are always the modules path",
    )
    p.add_argument("--precisions", type=_parse_list(PRECISIONS), default=list(PRECISIONS))
    p.add_argument("--modes", type=_parse_list(("infer", "train")), default=["infer", "train"])
    p.add_argument(
        "--infer-sizes",
        type=lambda s: [_parse_size(t) for t in s.split(",")],
        help="comma-separated WxH inference sizes, batch 1 (default 960x512,1248x384)",
    )
    p.add_argument("--train-size", type=_parse_size, help="WxH training crop (default 512x256)")
    p.add_argument(
        "--train-batches",
        type=lambda s: [int(t) for t in s.split(",")],
        help="comma-separated training batch sizes (default 2,8)",
    )
    p.add_argument("--maxdisp", type=int, help="default 192")
    p.add_argument("--reps", type=int, help="timed calls per configuration (default 20)")
    p.add_argument("--warmup", type=int, help="untimed calls before timing, >= 1, the first "
                   "one timed alone as first_s (default 5)")
    p.add_argument("--no-cudnn-benchmark", action="store_true")
    p.add_argument("--out-dir", type=Path, help="default: bench/results/<device-slug>")
    p.add_argument("--name", help="file name stem of the results (default model)")
    p.add_argument(
        "--quick",
        action="store_true",
        help="smoke run; defaults become 128x64 inference, 128x64 training with batch 1, "
        "maxdisp 48, 2 reps after 1 warm-up (explicit options still win)",
    )
    args = p.parse_args(argv)
    for key, value in (_QUICK_DEFAULTS if args.quick else _DEFAULTS).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.reps < 1 or args.warmup < 1:
        p.error("--reps and --warmup must be >= 1")
    return args


class _Clock:
    """Wall time of a call, synchronising the device so queued GPU work is included."""

    def __init__(self, device: torch.device):
        self.cuda = device.type == "cuda"

    def sync(self) -> None:
        if self.cuda:
            torch.cuda.synchronize()

    def time(self, fn: Callable[[], None]) -> float:
        self.sync()
        start = time.perf_counter()
        fn()
        self.sync()
        return (time.perf_counter() - start) * 1e3


def _autocast(device: torch.device, precision: str):
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=precision == "bf16")


def _stereo_batch(batch: int, height: int, width: int, device: torch.device):
    gen = torch.Generator().manual_seed(0)
    left = torch.rand(batch, 3, height, width, generator=gen)
    right = torch.roll(left, shifts=-8, dims=3)
    return left.to(device), right.to(device)


def _measure(
    step: Callable[[], None], clock: _Clock, device: torch.device, args: argparse.Namespace
):
    first = clock.time(step) / 1e3
    for _ in range(args.warmup - 1):
        step()
    clock.sync()
    if clock.cuda:
        # After warm-up: cuDNN autotuning's trial workspaces would otherwise set the peak.
        torch.cuda.reset_peak_memory_stats(device)
    times = [clock.time(step) for _ in range(args.reps)]
    peak = torch.cuda.max_memory_allocated(device) / 2**20 if clock.cuda else None
    return times, peak, first


def _build(res: Result, device: torch.device, mode: str):
    torch.manual_seed(0)  # the same weights for every configuration of a model
    model = gwcnet.build_model(
        res.model, res.maxdisp, res.impl,
        fast=res.impl == "fused" and res.variant != "modules",
        activation_checkpointing=res.variant == "checkpoint",
        cuda_graphs=res.variant == "cudagraph",
    ).to(device)
    model.train(mode == "train")
    return torch.compile(model) if res.variant == "compile" else model


def _run_infer(res: Result, device: torch.device, clock: _Clock, args):
    model = _build(res, device, "infer")
    left, right = _stereo_batch(res.batch, res.height, res.width, device)

    def step():
        with torch.inference_mode(), _autocast(device, res.precision):
            model(left, right)

    return _measure(step, clock, device, args)


def _run_train(res: Result, device: torch.device, clock: _Clock, args):
    model = _build(res, device, "train")
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, betas=(0.9, 0.999))
    left, right = _stereo_batch(res.batch, res.height, res.width, device)
    gen = torch.Generator().manual_seed(1)
    gt = (torch.rand(res.batch, res.height, res.width, generator=gen) * res.maxdisp).to(device)

    def step():
        optimizer.zero_grad(set_to_none=True)
        with _autocast(device, res.precision):
            preds = model(left, right)
        disparity_loss(preds, gt, res.maxdisp).backward()
        optimizer.step()

    return _measure(step, clock, device, args)


def _configs(args, device: torch.device):
    for name in args.models:
        for impl in args.impls:
            variants = [""] if impl == "reference" else [
                "" if v == "default" else v for v in args.variants
            ]
            for variant in variants:
                if variant == "cudagraph" and device.type != "cuda":
                    continue
                for precision in args.precisions:
                    for mode in args.modes:
                        if _MODE_ONLY.get(variant, mode) != mode:
                            continue
                        if mode == "infer":
                            shapes = [(1, h, w) for h, w in args.infer_sizes]
                        else:
                            shapes = [(b, *args.train_size) for b in args.train_batches]
                        for b, h, w in shapes:
                            yield Result(name, impl, variant, precision, mode, b, h, w,
                                         args.maxdisp, "")


def _first_line(exc: BaseException) -> str:
    return (str(exc).splitlines() or [""])[0]


def _run_one(res: Result, device: torch.device, clock: _Clock, args) -> None:
    run = _run_infer if res.mode == "infer" else _run_train
    try:
        times, peak, first = run(res, device, clock, args)
    except torch.cuda.OutOfMemoryError as exc:
        res.status, res.error = "oom", _first_line(exc)
    except (RuntimeError, NotImplementedError, ValueError, ImportError) as exc:
        res.status, res.error = "error", f"{type(exc).__name__}: {_first_line(exc)}"
        traceback.print_exc()
    else:
        res.status, res.reps = "ok", len(times)
        res.median_ms = statistics.median(times)
        res.min_ms, res.max_ms = min(times), max(times)
        res.peak_mem_mib = peak
        res.first_s = first
    # Outside the except blocks, so the traceback (which holds the failed call's tensors) is
    # gone before the cached memory is released for the next configuration.
    gc.collect()
    if clock.cuda:
        torch.cuda.empty_cache()


def _cpu_name() -> str:
    # platform.processor() is empty on many Linux systems; /proc/cpuinfo names the model.
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def _environment(device: torch.device, args) -> dict:
    env = {
        "timestamp": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "cudnn": torch.backends.cudnn.version() if torch.backends.cudnn.is_available() else None,
        "device": str(device),
        "device_name": _cpu_name(),
        "cpu_threads": torch.get_num_threads(),
        "cudnn_benchmark": torch.backends.cudnn.benchmark,
        "cudnn_allow_tf32": torch.backends.cudnn.allow_tf32,
        "matmul_allow_tf32": torch.backends.cuda.matmul.allow_tf32,
        "quick": args.quick,
        "reps": args.reps,
        "warmup": args.warmup,
        "commit": source_commit(Path(gwcnet.__file__).parents[1]),
    }
    if device.type == "cuda":
        props = torch.cuda.get_device_properties(device)
        env["device_name"] = props.name
        env["device_memory_gib"] = round(props.total_memory / 2**30, 1)
        env["compute_capability"] = f"{props.major}.{props.minor}"
    try:
        import gwc_ops

        env["gwc_ops"] = gwc_ops.build_info()
    except (ImportError, AttributeError) as exc:
        env["gwc_ops"] = f"unavailable ({type(exc).__name__}: {exc})"
    return env


def _fmt(value: Optional[float], width: int, decimals: int) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:{width}.{decimals}f}"


def _ratio(value: Optional[float], base: Optional[float]) -> Optional[float]:
    return None if value is None or not base else value / base


def _print_table(results: List[Result]) -> None:
    """The results, with time / reference fp32 time and memory / reference memory."""
    ref = {
        (r.model, r.mode, r.batch, r.height, r.width, r.precision): r
        for r in results
        if r.impl == "reference" and r.status == "ok"
    }
    header = f"{'model':10} {'impl':9} {'variant':10} {'prec':4} {'mode':5} {'B':>2} "
    header += f"{'WxH':>9} {'median ms':>10} {'min ms':>9} {'first s':>8} {'peak MiB':>9} "
    header += f"{'x ref32':>7} {'x ref':>6} {'mem x':>6}  status"
    print(header)
    print("-" * len(header))
    for r in results:
        key = (r.model, r.mode, r.batch, r.height, r.width)
        ref32, same = ref.get((*key, "fp32")), ref.get((*key, r.precision))
        print(
            f"{r.model:10} {r.impl:9} {r.variant or '-':10} {r.precision:4} {r.mode:5} "
            f"{r.batch:>2} {f'{r.width}x{r.height}':>9} {_fmt(r.median_ms, 10, 2)} "
            f"{_fmt(r.min_ms, 9, 2)} {_fmt(r.first_s, 8, 1)} {_fmt(r.peak_mem_mib, 9, 0)} "
            f"{_fmt(_ratio(r.median_ms, ref32 and ref32.median_ms), 7, 3)} "
            f"{_fmt(_ratio(r.median_ms, same and same.median_ms), 6, 3)} "
            f"{_fmt(_ratio(r.peak_mem_mib, same and same.peak_mem_mib), 6, 3)}  {r.status}"
            + (f" ({r.error[:80]})" if r.error else "")
        )


def _write(results: List[Result], env: dict, args) -> Tuple[Path, Path]:
    # The CPU's folder is bench_ops.py's (named by its architecture, not its model name).
    cpu = env["device"] == "cpu"
    out_dir = args.out_dir or device_dir(device_name("cpu") if cpu else env["device_name"])
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = args.name or ("model-quick" if args.quick else "model")
    csv_path, json_path = out_dir / f"{stem}.csv", out_dir / f"{stem}.json"
    rows = [asdict(r) for r in results]
    # Each CSV row names its environment, so rows from several files can be concatenated.
    env_columns = {key: env[key] for key in ("torch", "cuda", "device_name")}
    with open(csv_path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) + list(env_columns))
        writer.writeheader()
        writer.writerows({**row, **env_columns} for row in rows)
    json_path.write_text(json.dumps({"environment": env, "results": rows}, indent=2) + "\n")
    return csv_path, json_path


def main(argv: Optional[List[str]] = None) -> int:
    args = _parse_args(argv)
    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = not args.no_cudnn_benchmark
    clock = _Clock(device)
    env = _environment(device, args)
    print(
        f"torch {env['torch']}, CUDA {env['cuda']}, cuDNN {env['cudnn']}, "
        f"device {env['device_name']} ({device})"
    )
    results = []
    for res in _configs(args, device):
        _run_one(res, device, clock, args)
        results.append(res)
        print(
            f"  {res.model} {res.impl} {res.variant or 'default'} {res.precision} {res.mode} "
            f"B{res.batch} {res.width}x{res.height}: {res.status} "
            f"{_fmt(res.median_ms, 0, 2)} ms (first call {_fmt(res.first_s, 0, 1)} s)",
            flush=True,
        )
        # After every configuration, so a run stopped by a time limit keeps what it measured.
        _write(results, env, args)
    print()
    _print_table(results)
    csv_path, json_path = _write(results, env, args)
    print(f"\nwrote {csv_path} and {json_path}")
    return 1 if any(r.status == "error" for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
