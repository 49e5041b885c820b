"""Merges bench_ops.py result files of one device (several runs, e.g. one per shape or
dtype) into one: OUT_DIR/<the first file's name>, rows in the order given, the first run's
meta with each run's measured copy bandwidth under "copy_bandwidth_GBps_runs".

Use it where rows are measured in several processes, as the torch.compile(reference) rows
are (tools/gpu_check.sh with COMPILE=1: one process per shape keeps each compile's memory
and caches to itself).

    python tools/merge_results.py OUT_DIR A.json B.json ...
"""
import json
import sys
from pathlib import Path


def merge(paths: list[Path]) -> dict:
    runs = [json.loads(p.read_text()) for p in paths]
    devices = {r["meta"]["device"] for r in runs}
    if len(devices) != 1:
        raise SystemExit(f"merge_results: the files come from several devices: {sorted(devices)}")
    meta = dict(runs[0]["meta"])
    meta["copy_bandwidth_GBps_runs"] = [r["meta"]["copy_bandwidth_GBps"] for r in runs]
    return {"meta": meta, "rows": [row for r in runs for row in r["rows"]]}


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__, file=sys.stderr)
        return 2
    out_dir, paths = Path(argv[0]), [Path(a) for a in argv[1:]]
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / paths[0].name
    out.write_text(json.dumps(merge(paths), indent=1))
    print(f"wrote {out} ({len(paths)} runs)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
