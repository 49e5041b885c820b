"""Speed of the synthetic generator (``gwcnet.data.synthetic``) on one CPU core.

Renders ``--pairs`` pairs at ``--size`` (default the training crop, 256x512, with the
disparity range ``gwcnet train`` uses for maxdisp 192) in this process, with numpy's threads
limited to one, and prints a table of CPU time per pair (median, mean, the fastest and
slowest tenth) and the pairs per second one core sustains; the same goes to
``bench/results/synthetic_<host>.json``.  CPU time (``time.process_time``) rather than wall
time, so that other processes on a shared machine inflate the numbers less (the JSON records
the load average).  The scikit-image
photographs the textures use are loaded before timing starts (once per process, as in each
data-loader worker).

    python bench/bench_synthetic.py                  # 256x512, 200 pairs
    python bench/bench_synthetic.py --size 64x128 --pairs 50
    python bench/bench_synthetic.py --baseline-rev 3d2cf24   # against an older generator

``--baseline-rev`` also times ``gwcnet/synthetic.py`` as of that git revision, pair by pair
interleaved with the current one, so that both see the same load on a shared machine.
"""

from __future__ import annotations

import os

# Before numpy is imported: one thread, as in a data-loader worker on a busy machine.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import re  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gwcnet.inference.evaluate import synthetic_config  # noqa: E402
from gwcnet.data.synthetic import _natural_pool, render_pair  # noqa: E402
from gwcnet.data.transforms import parse_size  # noqa: E402


def load_revision(rev: str):
    """``gwcnet/synthetic.py`` as of git revision ``rev``, imported as a stand-alone module."""
    source = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:gwcnet/synthetic.py"],
                            capture_output=True, text=True, check=True).stdout
    path = Path(tempfile.mkdtemp()) / f"synthetic_{re.sub(r'[^A-Za-z0-9]', '_', rev)}.py"
    path.write_text(source)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def stats(times: list) -> dict:
    ms = np.array(times)
    return {"median_ms": float(np.median(ms)), "mean_ms": float(ms.mean()),
            "p10_ms": float(np.percentile(ms, 10)), "p90_ms": float(np.percentile(ms, 90)),
            "pairs_per_s_per_core": 1e3 / float(ms.mean())}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", default="256x512", help="HxW (default %(default)s)")
    p.add_argument("--maxdisp", type=int, default=192,
                   help="network range; scenes span 0.75 of it, as in training")
    p.add_argument("--pairs", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--baseline-rev", default=None,
                   help="also time the generator of this git revision, interleaved")
    p.add_argument("--out", default=str(ROOT / "bench" / "results"))
    args = p.parse_args()
    h, w = parse_size(args.size, "--size")
    cfg = synthetic_config(h, w, args.maxdisp)
    t0 = time.process_time()
    _natural_pool()
    pool_s = time.process_time() - t0
    runs = {"current": (render_pair, cfg)}
    if args.baseline_rev:
        old = load_revision(args.baseline_rev)
        runs[args.baseline_rev] = (old.render_pair, old.SyntheticConfig(
            height=h, width=w, max_disp=cfg.max_disp))
    times = {name: [] for name in runs}
    for name, (fn, c) in runs.items():
        fn([args.seed, args.pairs], c)  # warm-up (a pair not timed)
    for i in range(args.pairs):
        for name, (fn, c) in runs.items():
            t = time.process_time()
            fn([args.seed, i], c)
            times[name].append(1e3 * (time.process_time() - t))
    rows = [{"generator": name, "size": f"{h}x{w}", "max_disp": cfg.max_disp,
             "pairs": args.pairs, **stats(times[name])} for name in runs]
    print(f"{'generator':>10} {'size':>9} {'pairs':>6} {'median ms':>10} {'mean ms':>8} "
          f"{'p10':>7} {'p90':>7} {'pairs/s/core':>13}")
    for r in rows:
        print(f"{r['generator']:>10} {r['size']:>9} {r['pairs']:>6} {r['median_ms']:>10.1f} "
              f"{r['mean_ms']:>8.1f} {r['p10_ms']:>7.1f} {r['p90_ms']:>7.1f} "
              f"{r['pairs_per_s_per_core']:>13.1f}")
    print(f"(photograph pool loaded in {pool_s:.2f} s of CPU time, once per process)")
    host = re.sub(r"[^A-Za-z0-9]+", "-", platform.machine() or "cpu").strip("-").lower()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"synthetic_{host}.json"
    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                            capture_output=True, text=True).stdout.strip()
    path.write_text(json.dumps({"processor": platform.processor() or platform.machine(),
                                "cpus": os.cpu_count(), "load_average": os.getloadavg(),
                                "numpy": np.__version__,
                                "python": platform.python_version(), "commit": commit,
                                "pool_load_s": pool_s, "rows": rows}, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
