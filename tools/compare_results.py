"""Compares two bench_ops.py result files and prints the comparison as a Markdown table.

Use it to judge a kernel change (this tree's ops.json against the one before it, timed on
the same machine: tools/gpu_check.sh with BASE does both) or to write a README table.

    python tools/compare_results.py NEW.json [--base OLD.json] [--impl fused] [--csv OUT.csv]

Prints one row per case of NEW (shape, op, dtype, pass), each time as "µs (% of floor)", and
for cases that OLD also has, OLD's time and NEW's speedup over it.  --csv writes NEW's rows
as CSV with bench_ops.py's columns (for a JSON whose CSV was not kept).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
from result_files import write_csv  # noqa: E402  (bench/ is a folder of scripts)


def load_rows(path: Path) -> list[dict]:
    with open(path) as f:
        return json.load(f)["rows"]


def case(row: dict) -> tuple:
    return row["shape"], row["op"], row["dtype"], row["pass"]


def cell(row: dict | None) -> str:
    if row is None:
        return "-"
    pct = row.get("pct_of_floor")
    us = f"{row['time_ms'] * 1e3:.0f}"
    return f"{us} ({pct:.0f}%)" if pct is not None else us


def table(new: list[dict], base: list[dict] | None, impl: str) -> list[str]:
    old = {case(r): r for r in base or [] if r["impl"] == impl}
    columns = ["shape", "op", "dtype", "pass"] + (["base", "new", "speedup"] if base else ["new"])
    lines = ["| " + " | ".join(columns) + " |", "|---" * len(columns) + "|"]
    for r in new:
        if r["impl"] != impl:
            continue
        shape, op, dtype, pas = case(r)
        row = f"| {shape} | {op} | {dtype} | {pas} | "
        if base:
            o = old.get(case(r))
            speedup = f"{o['time_ms'] / r['time_ms']:.2f}" if o else "-"
            row += f"{cell(o)} | {cell(r)} | {speedup} |"
        else:
            row += f"{cell(r)} |"
        lines.append(row)
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("new", type=Path, help="bench_ops.py JSON of the code under test")
    p.add_argument("--base", type=Path, help="bench_ops.py JSON of the code to compare against")
    p.add_argument("--impl", default="fused", help="which implementation's rows to compare (default fused)")
    p.add_argument("--csv", type=Path, help="write NEW's rows to this CSV file")
    args = p.parse_args(argv)
    new = load_rows(args.new)
    print("\n".join(table(new, load_rows(args.base) if args.base else None, args.impl)))
    if args.csv:
        write_csv(args.csv, new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
