"""Bit-for-bit comparison of two builds of gwc_volume and cost_volume.

Use it for a kernel change that keeps every output's summation order (a new thread mapping,
copy or loop structure): such a change must give the same bits as the kernel before it, on
the device it targets.  tools/gpu_check.sh runs it with BASE set.  Both builds register the
same torch ops, so each runs in its own process:

  PYTHONPATH=TREE_A python tools/bitwise_ab.py --save a.pt
  PYTHONPATH=TREE_B python tools/bitwise_ab.py --save b.pt
  python tools/bitwise_ab.py --compare a.pt b.pt        (exit status 1 on any difference)

--save writes, for every case below, two digests of the bits of gwc_volume's forward and
both input gradients (for a fixed random output gradient), and of cost_volume's forward
and gradients, computed from seeded inputs on --device (the benchmark shapes' volumes are
GBs, too much to write whole).  The cases are the test suite's volume shapes (awkward), more
planes than a CUDA x tile (D > kXT), bench_ops.py's three GPU shapes, and storage offsets
of one element (no vector path) at all but the GPU shapes.
"""
import argparse
import sys
import zlib
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
# (B, C, H, W, max_disp, num_groups), beside the test suite's shapes: D > kXT = 128
MANY_PLANES = [(1, 24, 3, 256, 200, 3), (1, 16, 4, 264, 129, 2)]
DTYPES = [torch.float32, torch.float64, torch.float16, torch.bfloat16]


def cases(small, test_shapes, gpu_shapes):
    for shape in test_shapes + MANY_PLANES + ([] if small else gpu_shapes):
        big = shape in gpu_shapes
        for dtype in DTYPES:
            if big and dtype == torch.float64:
                continue
            for offset in (False, True) if not big else (False,):
                yield shape, dtype, offset


def digest(t):
    """Two int64 sums of t's bit patterns, plain and position-weighted (wrapping)."""
    as_int = {2: torch.int16, 4: torch.int32, 8: torch.int64}[t.element_size()]
    bits = t.detach().contiguous().view(as_int).reshape(-1).to(torch.int64)
    weights = torch.arange(bits.numel(), device=bits.device) % 1000003 + 1
    return [int(bits.sum()), int((bits * weights).sum())]


def save(path, device, small):
    # The suite's shapes and storage-offset helper and the benchmark's shapes and concat
    # channels, from where they are defined.  bench_ops imports gwc_ops, the build on
    # PYTHONPATH.
    sys.path[:0] = [str(ROOT / "bench"), str(ROOT / "tests")]
    import bench_ops
    from conftest import VOLUME_SHAPES, at_storage_offset_one

    gwc_ops = bench_ops.gwc_ops
    results = {}
    for shape, dtype, offset in cases(small, VOLUME_SHAPES, list(bench_ops.GPU_SHAPES.values())):
        b, c, h, w, d, g = shape
        key = f"B{b}C{c}H{h}W{w}D{d}G{g} {str(dtype)[6:]}{' offset' if offset else ''}"
        gen = torch.Generator(device=device).manual_seed(zlib.crc32(key.encode()))
        make = lambda *s: torch.randn(*s, generator=gen, device=device).to(dtype)  # noqa: E731
        left, right = make(b, c, h, w), make(b, c, h, w)
        cc = bench_ops.CONCAT_CHANNELS
        cl, cr = make(b, cc, h, w), make(b, cc, h, w)
        if offset:
            left, right, cl, cr = map(at_storage_offset_one, (left, right, cl, cr))
        ins = [t.detach().requires_grad_() for t in (left, right)]
        out = gwc_ops.gwc_volume(*ins, d, g)
        go = make(*out.shape)
        results[key + " gwc"] = [digest(t) for t in [out, *torch.autograd.grad(out, ins, go)]]
        del out, go
        ins = [t.detach().requires_grad_() for t in (left, right, cl, cr)]
        out = gwc_ops.cost_volume(*ins, d, g)
        go = make(*out.shape)
        results[key + " cost"] = [digest(t) for t in [out, *torch.autograd.grad(out, ins, go)]]
        del out, go
    torch.save(results, path)
    print(f"saved {len(results)} cases to {path}")


def compare(path_a, path_b):
    a, b = torch.load(path_a, weights_only=True), torch.load(path_b, weights_only=True)
    if a.keys() != b.keys():
        print("the two files hold different cases")
        return 1
    bad = 0
    for key in a:
        for name, da, db in zip(("out", "grad 0", "grad 1", "grad 2", "grad 3"), a[key], b[key]):
            if da != db:
                bad += 1
                print(f"DIFFERS {key} {name}")
    print(f"{len(a)} cases compared, {bad} tensors differ")
    return 1 if bad else 0


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--save", metavar="FILE")
    group.add_argument("--compare", nargs=2, metavar=("A", "B"))
    parser.add_argument("--device", default="cuda", help="where --save computes (default cuda)")
    parser.add_argument("--small", action="store_true",
                        help="--save: leave out the benchmark shapes")
    args = parser.parse_args()
    if args.save:
        save(args.save, args.device, args.small)
        return 0
    return compare(*args.compare)


if __name__ == "__main__":
    sys.exit(main())
