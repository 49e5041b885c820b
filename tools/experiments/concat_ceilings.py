"""An experiment (issue 3): the library's concat_volume CUDA forward and backward beside a
plain streaming write and read of the same bytes (concat_ceilings.cu): how far each kernel
is from what any kernel that short can reach on the card.

Builds concat_ceilings.cu as its own extension (ninja, under /tmp/concat_ceilings_build),
then times under both L2 modes of bench_ops.median_time (30 runs, median), at the cases
and floors of bench_ops.make_case("concat_volume", ...) for its GPU shapes, in bf16 and
fp32: the forward beside `out.zero_()` and write_ceiling (4 and 16 vectors per thread), the
backward beside read_ceiling of its gradient (4, 8 and 16).  Lines "CC shape dtype what: l2
us (% of floor), ...", each against the op's floor at the copy bandwidth of that L2 mode.
    PYTHONPATH=<built tree> python tools/experiments/concat_ceilings.py [build]
(on the device; `build`: only build the extension; CC_SHAPES=sceneflow,kitti: only those)
"""
import os
import sys
from pathlib import Path

import torch
from torch.utils.cpp_extension import load

ROOT = Path(__file__).resolve().parents[2]
build = Path("/tmp/concat_ceilings_build")
build.mkdir(exist_ok=True)
ext = load("concat_ceilings", [str(Path(__file__).with_suffix(".cu"))], build_directory=str(build),
           extra_cuda_cflags=["-O3"], verbose=False)
if sys.argv[1:] == ["build"]:
    sys.exit()

sys.path.insert(0, str(ROOT / "bench"))
import bench_ops  # noqa: E402  (imports gwc_ops, which registers torch.ops.gwc_ops)

dev = "cuda"
ops = torch.ops.gwc_ops
bw = {l2: bench_ops.copy_bandwidth(dev, l2) for l2 in bench_ops.L2_MODES}
print("CC copy " + ", ".join(f"{l2} {bw[l2] / 1e9:.0f} GB/s" for l2 in bw) + f"; {torch.cuda.get_device_name()}")


def line(label, fn, nbytes):
    t = {l2: bench_ops.median_time(fn, dev, 30, 3, l2=l2) for l2 in bench_ops.L2_MODES}
    print(f"CC {label}: " + ", ".join(
        f"{l2} {t[l2] * 1e6:6.1f} us ({100 * nbytes / bw[l2] / t[l2]:5.1f}%)" for l2 in t), flush=True)


only = set(os.environ.get("CC_SHAPES", "").split(",")) - {""}
for name, shape in bench_ops.GPU_SHAPES.items():
    name = name.split()[0]
    if only and name not in only:
        continue
    for dtype in (torch.bfloat16, torch.float32):
        (left, right), fused, _, _, fwd_bytes, train_bytes, _ = bench_ops.make_case(
            "concat_volume", shape, dtype, dev)
        out = fused(left, right)
        grad = torch.randn_like(out)
        tag = f"{name} {str(dtype)[6:]}"
        line(f"{tag} fwd library", lambda: fused(left, right), fwd_bytes)
        line(f"{tag} fwd ceiling zero_", lambda: out.zero_(), fwd_bytes)
        for u in (4, 16):
            line(f"{tag} fwd ceiling write u{u}", lambda u=u: ext.write_ceiling(out, u), fwd_bytes)
        bwd_bytes = train_bytes - fwd_bytes
        line(f"{tag} bwd library", lambda: ops._concat_volume_backward(grad), bwd_bytes)
        sink = torch.empty(grad.numel() * grad.element_size() // 16 // 4 + 256, device=dev)
        for u in (4, 8, 16):
            line(f"{tag} bwd ceiling read u{u}", lambda u=u: ext.read_ceiling(grad, sink, u), bwd_bytes)
