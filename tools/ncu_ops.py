"""One launch of each op's kernels at the Scene Flow shape, for Nsight Compute, and a
summary of what it measured.

Use it to see why a kernel takes the time it does (memory throughput, issue rate, warps,
registers, stall reasons), or how a change moved those: tools/gpu_check.sh with NCU=1
runs it under ncu for this tree (and the base's).  By hand:

    ncu --clock-control none -k regex:"gwc_|concat_|soft_argmin_" --csv --page raw \
        --metrics "$(python tools/ncu_ops.py --metrics)" python tools/ncu_ops.py > ncu_ops.csv
    python tools/ncu_ops.py --print ncu_ops.csv      # a line per kernel

The launches: gwc_volume forward and backward in float32 and bfloat16, concat_volume
forward and backward (C = 12), soft_argmin forward and backward (D = 192 at 4x the
resolution), float32 but for gwc_volume's bf16.
"""

from __future__ import annotations

import argparse
import csv
import re
import sys

# What the summary shows of each kernel: time, instructions, how often a warp issued, the
# warps resident, registers, the stall reasons that have mattered here, DRAM and L1 load.
STALLS = ("long_scoreboard", "short_scoreboard", "barrier", "not_selected", "wait")
METRICS = [
    "gpu__time_duration.sum",
    "smsp__inst_executed.sum",
    "smsp__issue_active.avg.pct_of_peak_sustained_active",
    "sm__warps_active.avg.pct_of_peak_sustained_active",
    "launch__registers_per_thread",
    *(f"smsp__average_warps_issue_stalled_{r}_per_issue_active.ratio" for r in STALLS),
    "dram__throughput.avg.pct_of_peak_sustained_elapsed",
    "l1tex__throughput.avg.pct_of_peak_sustained_active",
]


def launch() -> None:
    import torch

    import gwc_ops

    for dtype in (torch.float32, torch.bfloat16):
        left, right = (torch.randn(1, 320, 128, 240, device="cuda", dtype=dtype, requires_grad=True)
                       for _ in range(2))
        out = gwc_ops.gwc_volume(left, right, 48, 40)
        out.backward(torch.randn_like(out))
    left, right = (torch.randn(1, 12, 128, 240, device="cuda", requires_grad=True) for _ in range(2))
    out = gwc_ops.concat_volume(left, right, 48)
    out.backward(torch.randn_like(out))
    cost = torch.randn(1, 192, 512, 960, device="cuda", requires_grad=True)
    disp = gwc_ops.soft_argmin(cost)
    disp.backward(torch.randn_like(disp))
    torch.cuda.synchronize()


def summary(path: str) -> list[str]:
    """A line "kernel: metric=value; ..." per kernel of an `ncu --csv --page raw` file, for
    the METRICS it holds (the raw page's first two rows are the metric names and units; it
    also has every device attribute)."""
    # ncu writes its ==PROF== progress lines to stdout ahead of the CSV header.
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].startswith("==")]
    if len(rows) < 3:
        return [f"{path}: no kernels profiled"]
    head = rows[0]
    lines = []
    for row in rows[2:]:
        d = dict(zip(head, row))
        # "void <anonymous>::gwc_forward_kernel<float, 4>(const T1 *, ...)": the name and
        # template arguments before the parameter list.
        match = re.search(r"(\w+(<[^()]*>)?)\(", d.get("Kernel Name", ""))
        name = match.group(1) if match else "?"
        metrics = "; ".join(
            f"{k.replace('smsp__average_warps_issue_stalled_', 'stall_').replace('_per_issue_active.ratio', '')}={d[k]}"
            for k in METRICS if k in d)
        lines.append(f"{name}: {metrics}")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--print", dest="csv", metavar="CSV", help="summarise this ncu raw-page CSV instead")
    p.add_argument("--metrics", action="store_true", help="print the metrics for ncu's --metrics instead")
    args = p.parse_args(argv)
    if args.metrics:
        print(",".join(METRICS))
    elif args.csv:
        print("\n".join(summary(args.csv)))
    else:
        launch()
    return 0


if __name__ == "__main__":
    sys.exit(main())
