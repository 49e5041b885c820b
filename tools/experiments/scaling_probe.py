"""An experiment (issue 3): how the CUDA kernels' times scale with the shape, to tell a
per-tile (or per-thread-chain) cost from a per-byte one.

- gwc_volume fp32 forward at C320 D48 G40 over W and H.  Its persistent grid walks tiles of
  128 pixels and 48 disparities: since 2026-12-20 runs of 128 consecutive pixels of a
  plane, B * G * ceil(H * W / 128) tiles; before, of one image row, B * G * H * ceil(W /
  128), which left a partial tile at the end of each row.  Run on 0a4c03a (row tiles) it
  showed the time following the tile count, about 10 ns a tile, a partial tile costing
  nearly a full one (bench/NOTES.md, the twenty-fifth session); hence the flat runs.
- concat_volume backward alone (fp32, bf16) at H128 W240 D48 over C: C = 12 puts ~23 warps
  per SM in bf16; a time that grows much slower than C says too few loads are in flight.
  Beside it, torch's own sum over the D planes of the same tensor (`grad.sum(2)`, the
  left half's sums without the masks): what a stock strided reduction of those bytes takes.

Lines "GWC ...", "CATB ..." and "SUM ...": µs (median of bench_ops.median_time, L2 flushed;
CATB and SUM from both of its L2 states), the bytes' floor at the copy bandwidth measured
here, and for gwc the tiles of either tiling and the ns per tile of the current one.
    PYTHONPATH=. python tools/experiments/scaling_probe.py [gwc] [catb]   (default: both)
"""
import math
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "bench"))
import bench_ops  # noqa: E402

import gwc_ops  # noqa: E402, F401  (registers torch.ops.gwc_ops)

dev = "cuda"
bw = bench_ops.copy_bandwidth(dev)
sms = torch.cuda.get_device_properties(0).multi_processor_count
print(f"copy {bw / 1e9:.0f} GB/s, {sms} SMs")
parts = set(sys.argv[1:]) or {"gwc", "catb"}
for h, w in [(128, 128), (128, 192), (128, 224), (128, 240), (128, 256), (132, 240), (120, 240),
             (128, 320), (128, 384), (96, 312)] if "gwc" in parts else []:
    inputs, fused, _, _, fwd_bytes, _, _ = bench_ops.make_case("gwc_volume", (1, 320, h, w, 48, 40),
                                                               torch.float32, dev)
    t = bench_ops.median_time(lambda: fused(*inputs), dev, 30, 3)
    tiles, row_tiles = 40 * math.ceil(h * w / 128), 40 * h * math.ceil(w / 128)
    floor = fwd_bytes / bw
    print(f"GWC H{h} W{w}: {t * 1e6:6.1f} us, floor {floor * 1e6:5.1f} us ({100 * floor / t:4.1f}%), "
          f"{tiles} tiles ({row_tiles} by rows), {t * 1e9 / tiles:5.2f} ns per tile")
for dtype in (torch.float32, torch.bfloat16) if "catb" in parts else ():
    for c in (12, 24, 48):
        grad = torch.randn(1, 2 * c, 48, 128, 240, device=dev, dtype=dtype)
        floor = (grad.numel() + 2 * c * 128 * 240) * grad.element_size() / bw
        for name, fn in (("CATB", lambda: torch.ops.gwc_ops._concat_volume_backward(grad)),
                         ("SUM ", lambda: grad.sum(2))):
            t = {l2: bench_ops.median_time(fn, dev, 30, 3, l2=l2) for l2 in bench_ops.L2_MODES}
            print(f"{name} {str(dtype)[6:]} C{c}: floor {floor * 1e6:5.1f} us; " + ", ".join(
                f"{l2} {t[l2] * 1e6:6.1f} us ({100 * floor / t[l2]:4.1f}%)" for l2 in t))
