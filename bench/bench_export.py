"""AOTInductor package of GwcNet against eager PyTorch: agreement and speed.

For each precision (fp32; bf16 = bfloat16 autocast recorded in the program) it

1. runs the eager model (``gwcnet.inference.export.InferenceModule``) at each ``--sizes`` (batch 1),
   timing it on its default fast path and layer by layer (``fast=False``, the "modules"
   column) and keeping its disparities;
2. builds one AOTInductor package with a dynamic batch, height and width
   (``gwcnet.inference.export.export_aoti``), timing the compilation;
3. in a separate process that imports torch and gwc_ops only (as a deployment would, no
   gwcnet), loads the package, runs it at the same sizes on the same inputs and times it.

Differences are in pixels, the max and the mean over the image of |package - eager| in the
same precision, and the max against the float32 eager model ("max vs fp32": what bf16
costs); the fp32 target is 1e-2 px.  Timing: ``--warmup`` untimed calls, then ``--reps`` timed
calls, each between CUDA events (``time.perf_counter`` on the CPU); the median, min and max
are reported, with the peak allocated GPU memory of the timed calls.  fp32 runs with TF32
off in both processes unless ``--tf32`` (so that "fp32" means float32 arithmetic; eager and
the package read the same flags).  Without ``--loadckpt`` the weights are
``gwcnet.inference.export.untrained_model``'s: random, but with matching costs of order 1, so
that the comparison is not dominated by near-ties of a saturated softmax.

Results: a table on stdout and ``export.csv`` / ``.json`` (``--quick``: ``export-quick``) with
the environment, in ``bench/results/<device-slug>/`` or ``--out-dir``.

Examples::

    python bench/bench_export.py                          # H100: fp32 + bf16, 960x512 and 1248x384
    python bench/bench_export.py --precisions fp32        # one package instead of two
    python bench/bench_export.py --quick --device cpu     # smoke run on the CPU (minutes)
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Callable, Dict, List, Optional, Tuple

import torch

ROOT = Path(__file__).resolve().parents[1]
# Benchmark the checkout this script lives in, installed or not.  The worker process imports
# gwc_ops from it, never gwcnet.
sys.path.insert(0, str(ROOT))

PRECISIONS = ("fp32", "bf16")
_DEFAULTS = {"sizes": [(512, 960), (384, 1248)], "precisions": list(PRECISIONS),
             "reps": 20, "warmup": 5}
_QUICK_DEFAULTS = {"sizes": [(64, 128), (96, 160)], "precisions": ["fp32"], "reps": 2,
                   "warmup": 1}
# fp32 agreement target of the package with eager PyTorch, in pixels.
FP32_TARGET_PX = 1e-2


def _parse_size(text: str) -> Tuple[int, int]:
    """"WxH" -> (H, W)."""
    match = re.fullmatch(r"(\d+)x(\d+)", text.strip())
    if not match:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, e.g. 960x512; got {text!r}")
    return int(match.group(2)), int(match.group(1))


def _parse_precisions(text: str) -> List[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if not items or any(t not in PRECISIONS for t in items):
        raise argparse.ArgumentTypeError(
            f"expected a comma-separated subset of {', '.join(PRECISIONS)}; got {text!r}")
    return items


def _parse_args(argv: Optional[List[str]]) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--model", choices=("gwcnet-g", "gwcnet-gc"), default="gwcnet-gc")
    p.add_argument("--maxdisp", type=int, default=192)
    p.add_argument("--loadckpt", metavar="PATH", help="checkpoint (default: random weights)")
    p.add_argument("--sizes", type=lambda s: [_parse_size(t) for t in s.split(",")],
                   help="comma-separated WxH sizes, batch 1 (default 960x512,1248x384)")
    p.add_argument("--precisions", type=_parse_precisions, help="default fp32,bf16")
    p.add_argument("--reps", type=int, help="timed calls per configuration (default 20)")
    p.add_argument("--warmup", type=int, help="untimed calls before timing (default 5)")
    p.add_argument("--tf32", action="store_true", help="allow TF32 in the fp32 runs")
    p.add_argument("--keep-packages", type=Path, metavar="DIR",
                   help="write the packages there (default: a temporary folder, deleted)")
    p.add_argument("--out-dir", type=Path, help="default: bench/results/<device-slug>")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: 128x64 and 160x96, fp32, 2 reps after 1 warm-up "
                        "(explicit options still win)")
    # The separate process: --worker SPEC loads a package and times it (internal).
    p.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker is not None:
        return args
    for key, value in (_QUICK_DEFAULTS if args.quick else _DEFAULTS).items():
        if getattr(args, key) is None:
            setattr(args, key, value)
    if args.reps < 1 or args.warmup < 0:
        p.error("--reps must be >= 1 and --warmup >= 0")
    return args


def _set_tf32(allowed: bool) -> None:
    torch.backends.cudnn.allow_tf32 = allowed
    torch.backends.cuda.matmul.allow_tf32 = allowed


def _time(fn: Callable[[], torch.Tensor], device: torch.device, reps: int,
          warmup: int) -> Dict[str, Optional[float]]:
    """Median / min / max milliseconds of fn() and the peak allocated MiB of the timed calls."""
    with torch.no_grad():
        for _ in range(warmup):
            fn()
        cuda = device.type == "cuda"
        times = []
        if cuda:
            torch.cuda.synchronize(device)
            torch.cuda.reset_peak_memory_stats(device)
            for _ in range(reps):
                start = torch.cuda.Event(enable_timing=True)
                end = torch.cuda.Event(enable_timing=True)
                start.record()
                fn()
                end.record()
                end.synchronize()
                times.append(start.elapsed_time(end))
        else:
            for _ in range(reps):
                start = time.perf_counter()
                fn()
                times.append((time.perf_counter() - start) * 1e3)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times),
            "peak_mem_mib": torch.cuda.max_memory_allocated(device) / 2**20 if cuda else None}


# ------------------------------------------------------------------------ separate process


def _worker(spec_path: Path) -> int:
    """Load a package with torch and gwc_ops alone, time it, compare it with eager."""
    import gwc_ops  # noqa: F401  (the custom ops the package calls)

    spec = torch.load(spec_path, weights_only=True)
    device = torch.device(spec["device"])
    _set_tf32(spec["tf32"])
    torch.backends.cudnn.benchmark = device.type == "cuda"
    start = time.perf_counter()
    runner = torch._inductor.aoti_load_package(spec["package"])
    load_s = time.perf_counter() - start
    rows = []
    for case in spec["cases"]:
        left, right = case["left"].to(device), case["right"].to(device)
        with torch.no_grad():
            out = runner(left, right)
        out = out.float().cpu()
        diff = (out - case["eager"]).abs()
        row = {"height": case["height"], "width": case["width"], "load_s": load_s,
               "max_abs_diff_px": diff.max().item(), "mean_abs_diff_px": diff.mean().item(),
               "vs_eager_fp32_px": (out - case["eager_fp32"]).abs().max().item(),
               "shape_ok": tuple(out.shape) == tuple(case["eager"].shape)}
        row.update(_time(lambda: runner(left, right), device, spec["reps"], spec["warmup"]))
        rows.append(row)
    result = {"rows": rows, "gwcnet_imported": "gwcnet" in sys.modules}
    Path(spec["result"]).write_text(json.dumps(result))
    return 0


def _run_worker(spec: dict, folder: Path) -> dict:
    spec_path, result_path = folder / "spec.pt", folder / "result.json"
    spec["result"] = str(result_path)
    torch.save(spec, spec_path)
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker",
                           str(spec_path)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"the package's process failed:\n{proc.stderr[-4000:]}")
    return json.loads(result_path.read_text())


# ---------------------------------------------------------------------------- main process


def _model(args, device: torch.device):
    import gwcnet
    from gwcnet.inference.export import untrained_model

    if args.loadckpt:
        return gwcnet.load_model(args.loadckpt, map_location=device, maxdisp=args.maxdisp)
    return untrained_model(args.model, args.maxdisp).to(device)


def _stereo_pair(height: int, width: int, device: torch.device, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    left = torch.randn(1, 3, height, width, generator=gen)
    right = torch.roll(left, shifts=-8, dims=3) + 0.1 * torch.randn(left.shape, generator=gen)
    return left.to(device), right.to(device)


def _eager_rows(model, precision, pairs, eager_fp32, device, args):
    """Time the eager model at every size; returns (rows, cases for the package's process)."""
    from gwcnet.inference.export import InferenceModule

    module = InferenceModule(model, amp="bf16" if precision == "bf16" else "none").eval()
    rows, cases = [], []
    for (h, w), (left, right) in pairs.items():
        with torch.no_grad():
            out = module(left, right).float().cpu()
        row = {"model": model.name, "precision": precision, "height": h, "width": w,
               "impl": "eager",
               **_time(lambda: module(left, right), device, args.reps, args.warmup)}
        # The same model on the layer-by-layer path (fast=False), the plain eager baseline.
        model.fast = False
        try:
            row["modules_ms"] = _time(lambda: module(left, right), device, args.reps,
                                      args.warmup)["median_ms"]
        finally:
            model.fast = True
        if precision != "fp32":
            row["vs_eager_fp32_px"] = (out - eager_fp32[(h, w)]).abs().max().item()
        rows.append(row)
        cases.append({"height": h, "width": w, "left": left.cpu(), "right": right.cpu(),
                      "eager": out, "eager_fp32": eager_fp32[(h, w)]})
        print(f"  eager {precision} {w}x{h}: {row['median_ms']:.2f} ms", flush=True)
    return rows, cases


def _package_rows(model, precision, cases, eager_rows, folder, device, args):
    """Compile the package, run it in a separate process; returns its rows."""
    from gwcnet.inference.export import export_aoti

    package = folder / f"gwcnet_{precision}.pt2"
    start = time.perf_counter()
    export_aoti(model, package, amp="bf16" if precision == "bf16" else "none")
    compile_s = time.perf_counter() - start
    print(f"  compiled {package.name} in {compile_s:.0f} s", flush=True)
    result = _run_worker({"package": str(package), "device": str(device),
                          "tf32": args.tf32 or precision != "fp32", "reps": args.reps,
                          "warmup": args.warmup, "cases": cases}, folder)
    rows = []
    for worker_row, eager_row in zip(result["rows"], eager_rows):
        h, w = worker_row["height"], worker_row["width"]
        row = {"model": model.name, "precision": precision, "height": h, "width": w,
               "impl": "aoti",
               **{k: worker_row[k] for k in ("median_ms", "min_ms", "max_ms", "peak_mem_mib",
                                             "max_abs_diff_px", "mean_abs_diff_px",
                                             "vs_eager_fp32_px", "load_s", "shape_ok")},
               "speedup": eager_row["median_ms"] / worker_row["median_ms"],
               "compile_s": compile_s, "package_mib": package.stat().st_size / 2**20,
               "loaded_without_gwcnet": not result["gwcnet_imported"]}
        if precision == "fp32" and row["max_abs_diff_px"] > FP32_TARGET_PX:
            print(f"  WARNING: the fp32 package differs from eager by "
                  f"{row['max_abs_diff_px']:.2e} px (target {FP32_TARGET_PX} px)")
        print(f"  aoti  {precision} {w}x{h}: {row['median_ms']:.2f} ms, max |diff| "
              f"{row['max_abs_diff_px']:.2e} px", flush=True)
        rows.append(row)
    return rows


def _bench(args) -> int:
    import bench_model  # the environment record shared with the model benchmark
    from result_files import write_csv

    from gwcnet.inference.export import InferenceModule

    device = torch.device(args.device)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
    env = bench_model._environment(device, args)
    model = _model(args, device)
    env.update({"model": model.name, "maxdisp": model.maxdisp, "tf32_in_fp32": args.tf32,
                "weights": args.loadckpt or "random (gwcnet.inference.export.untrained_model)"})
    print(f"torch {env['torch']}, CUDA {env['cuda']}, device {env['device_name']} ({device}); "
          f"{model.name} maxdisp {model.maxdisp}, weights: {env['weights']}", flush=True)
    pairs = {size: _stereo_pair(*size, device) for size in args.sizes}
    # The float32 disparities that every precision is also compared with.
    _set_tf32(args.tf32)
    with torch.no_grad():
        eager_fp32 = {size: InferenceModule(model)(*pair).float().cpu()
                      for size, pair in pairs.items()}
    rows, failed = [], False
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(args.keep_packages or tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for precision in args.precisions:
            _set_tf32(args.tf32 or precision != "fp32")
            eager_rows, cases = _eager_rows(model, precision, pairs, eager_fp32, device, args)
            rows += eager_rows
            try:
                package_rows = _package_rows(model, precision, cases, eager_rows, folder,
                                             device, args)
            # Whatever fails in the compilation or the package's process is recorded and the
            # next precision still runs (the traceback is printed).
            except Exception as exc:
                traceback.print_exc()
                failed = True
                first_line = (str(exc).splitlines() or [""])[0]
                rows.append({"model": model.name, "precision": precision, "impl": "aoti",
                             "error": f"{type(exc).__name__}: {first_line}"})
                continue
            failed |= not all(r["shape_ok"] for r in package_rows)
            rows += package_rows
    _print_table(rows)
    _write(rows, env, args, write_csv)
    return 1 if failed else 0


def _fmt(value, width: int, spec: str) -> str:
    return f"{'-':>{width}}" if value is None else f"{value:{width}{spec}}"


def _print_table(rows: List[dict]) -> None:
    header = (f"{'prec':4} {'WxH':>9} {'modules ms':>10} {'fast ms':>9} {'aoti ms':>9} "
              f"{'speedup':>7} "
              f"{'max |aoti-eager|':>16} {'mean':>8} {'max vs fp32':>11} {'aoti MiB':>9}")
    print("\n" + header + "\n" + "-" * len(header))
    for r in rows:
        if r["impl"] != "aoti":
            continue
        if "error" in r:
            print(f"{r['precision']:4} package failed: {r['error'][:100]}")
            continue
        size = f"{r['width']}x{r['height']}"
        eager = next(e for e in rows if e["impl"] == "eager" and e["precision"] == r["precision"]
                     and (e["height"], e["width"]) == (r["height"], r["width"]))
        print(f"{r['precision']:4} {size:>9} {_fmt(eager.get('modules_ms'), 10, '.2f')} "
              f"{_fmt(eager['median_ms'], 9, '.2f')} "
              f"{_fmt(r['median_ms'], 9, '.2f')} {_fmt(r['speedup'], 7, '.2f')} "
              f"{_fmt(r['max_abs_diff_px'], 16, '.2e')} {_fmt(r['mean_abs_diff_px'], 8, '.1e')} "
              f"{_fmt(r['vs_eager_fp32_px'], 11, '.2e')} "
              f"{_fmt(r['peak_mem_mib'], 9, '.0f')}")
    loaded = [r["loaded_without_gwcnet"] for r in rows if "loaded_without_gwcnet" in r]
    if loaded:
        print(f"the packages ran in a process that imported torch and gwc_ops only: "
              f"{all(loaded)}")


def _write(rows, env, args, write_csv) -> None:
    from result_files import result_stem

    stem = result_stem("export", torch.device(env["device"]).type, args.out_dir, args.quick)
    csv_path, json_path = stem.with_suffix(".csv"), stem.with_suffix(".json")
    env_columns = {key: env[key] for key in ("torch", "cuda", "device_name")}
    write_csv(csv_path, [{**row, **env_columns} for row in rows])
    json_path.write_text(json.dumps({"environment": env, "results": rows}, indent=2) + "\n")
    print(f"\nwrote {csv_path} and {json_path}")


def main(argv: Optional[List[str]] = None) -> int:
    args = _parse_args(argv)
    if args.worker is not None:
        return _worker(args.worker)
    return _bench(args)


if __name__ == "__main__":
    sys.exit(main())
