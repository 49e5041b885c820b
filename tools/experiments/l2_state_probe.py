"""An experiment (issue 3): how much of an op's benchmarked time is the write-back of dirty
lines that the L2 flush leaves behind.

bench_ops.flush_l2 zeroes a buffer of twice the L2 before each timed run (as
triton.testing.do_bench does), so every run starts with an L2 full of dirty lines, up to
the L2's size (50 MB on an H100 or H200), which the run has to write back as it evicts
them, and it leaves up to that much of its own output dirty, unpaid.  For an op that writes
more than the L2 the two roughly cancel; an op that mostly reads (the concat backward reads
a 71 MB gradient and writes 1.5 MB at Scene Flow's bf16 shape) pays for up to 50 MB it
never wrote, about 12 us at 4.2 TB/s against its 17 us floor.  Per case, medians of 30 runs:

- dirty: bench_ops.median_time(l2="dirty"), after flush_l2 (bench_ops.py's default,
  and what it has always reported);
- clean: after flush_l2 and then bench_ops.read_flush_buffer, which writes those lines back
  and leaves the L2 full of clean ones: the inputs still come from device memory, and
  nothing the op did not write is written back during its run, but its own last writes
  stay in the L2, unpaid;
- paid: bench_ops.median_time(l2="paid"): clean start, the timing ending after another
  read of the buffer (which writes the op's dirty lines back), less that read's time.

Lines "L2 case: dirty .. us (..%), clean .. us (..%), paid .. us (..%)", % of the case's
floor at the copy bandwidth measured here with l2="paid".
    PYTHONPATH=. python tools/experiments/l2_state_probe.py
"""
import statistics
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import bench_ops  # noqa: E402

import gwc_ops  # noqa: E402, F401  (registers torch.ops.gwc_ops)

dev = "cuda"
REPS = 30


def clean_start_us(fn) -> float:
    for _ in range(3):
        fn()
    return statistics.median(bench_ops.cuda_run_seconds(fn, dev, clean_start=True)
                             for _ in range(REPS)) * 1e6


def report(name, fn, nbytes, bw):
    t = {l2: bench_ops.median_time(fn, dev, REPS, 3, l2=l2) * 1e6 for l2 in bench_ops.L2_MODES}
    t["clean"] = clean_start_us(fn)
    floor = nbytes / bw * 1e6
    print(f"L2 {name}: floor {floor:5.1f} us; " + ", ".join(
        f"{k} {t[k]:6.1f} us ({100 * floor / t[k]:5.1f}%)" for k in ("dirty", "clean", "paid")), flush=True)


def main():
    bw = {l2: bench_ops.copy_bandwidth(dev, l2) for l2 in bench_ops.L2_MODES}
    print("copy " + ", ".join(f"{k} {v / 1e9:.0f} GB/s" for k, v in bw.items()) + ", L2 "
          f"{torch.cuda.get_device_properties(0).L2_cache_size / 2**20:.0f} MiB")
    bw = bw["paid"]
    n = (1 << 30) // 4
    src, dst = torch.randn(n, device=dev), torch.empty(n, device=dev)
    report("copy 1 GiB fp32", lambda: dst.copy_(src), 2 * n * 4, bw)
    del src, dst
    for c in (12, 48):
        for dtype in (torch.bfloat16, torch.float32):
            grad = torch.randn(1, 2 * c, 48, 128, 240, device=dev, dtype=dtype)
            nbytes = (grad.numel() + 2 * c * 128 * 240) * grad.element_size()
            report(f"concat bwd alone {str(dtype)[6:]} C{c}",
                   lambda: torch.ops.gwc_ops._concat_volume_backward(grad), nbytes, bw)
            del grad
    sceneflow = (1, 320, 128, 240, 48, 40)
    for op in ("concat_volume", "gwc_volume"):
        for dtype in (torch.bfloat16, torch.float32):
            inputs, fused, _, _, fwd_bytes, train_bytes, _ = bench_ops.make_case(op, sceneflow, dtype, dev)
            for backward, nbytes in ((False, fwd_bytes), (True, train_bytes)):
                report(f"{op} sceneflow {str(dtype)[6:]} {'fwd+bwd' if backward else 'fwd'}",
                       bench_ops.make_step(fused, inputs, backward), nbytes, bw)


if __name__ == "__main__":
    main()
