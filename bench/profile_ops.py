"""Where the time of a fused op's forward+backward goes, on the GPU: the step's wall time
(CUDA events, as bench_ops.py measures it), the backward op called alone, and the kernels
torch.profiler sees in the step with their device times.  A step slower than its kernels'
sum points at gaps (host work, synchronisation); an unexpected kernel, at extra work.  Use
it when a fwd+bwd row of bench_ops.py is slower than its forward and backward kernels
would make it, or to see what else a step launches.

    python bench/profile_ops.py [--ops gwc_volume,concat_volume,cost_volume,soft_argmin]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

import gwc_ops

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_ops import median_time  # noqa: E402  (bench/ is a folder of scripts)

B, C, H, W, D, G, CC = 1, 320, 128, 240, 48, 40, 12  # Scene Flow test shape


def cases():
    """name: (forward function, inputs, the backward op alone as a function of the output
    gradient)."""
    gl, gr = (torch.randn(B, C, H, W, device="cuda") for _ in range(2))
    cl, cr = (torch.randn(B, CC, H, W, device="cuda") for _ in range(2))
    cost = torch.randn(B, 4 * D, 4 * H, 4 * W, device="cuda") * 4
    ops = torch.ops.gwc_ops
    return {
        "gwc_volume": (
            lambda x, y: gwc_ops.gwc_volume(x, y, D, G),
            [gl, gr],
            lambda g: ops._gwc_volume_backward(g, gl, gr, D, G),
        ),
        "concat_volume": (
            lambda x, y: gwc_ops.concat_volume(x, y, D),
            [cl, cr],
            lambda g: ops._concat_volume_backward(g),
        ),
        "cost_volume": (
            lambda a, b, c, d: gwc_ops.cost_volume(a, b, c, d, D, G),
            [gl, gr, cl, cr],
            None,
        ),
        "soft_argmin": (gwc_ops.soft_argmin, [cost], None),
    }


def event_median(fn) -> float:
    """Median microseconds of fn(), timed as bench_ops.py times it (CUDA events)."""
    return median_time(fn, "cuda", reps=30, warmup=5) * 1e6


def write_bandwidth() -> None:
    """What writing the gwc volume alone costs: a fill of its size (the forward's floor
    counts its bytes at the copy bandwidth, which reads as many bytes as it writes)."""
    vol = torch.empty(B, G, D, H, W, device="cuda")
    src = torch.empty_like(vol)
    t_fill = event_median(lambda: vol.fill_(1.0))
    t_copy = event_median(lambda: vol.copy_(src))
    nbytes = vol.numel() * 4
    print(f"fill of the gwc volume ({nbytes / 1e6:.0f} MB): {t_fill:.1f} us "
          f"({nbytes / t_fill / 1e3:.0f} GB/s written); copy: {t_copy:.1f} us "
          f"({2 * nbytes / t_copy / 1e3:.0f} GB/s read + written)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--ops", default="gwc_volume,concat_volume,cost_volume,soft_argmin")
    args = parser.parse_args()
    write_bandwidth()
    all_cases = cases()
    for name in args.ops.split(","):
        fwd, inputs, bwd_alone = all_cases[name]
        leaves = [x.detach().clone().requires_grad_() for x in inputs]
        grad = torch.randn_like(fwd(*leaves).detach())

        def step():
            for x in leaves:
                x.grad = None
            fwd(*leaves).backward(grad)

        def fwd_only():
            with torch.no_grad():
                fwd(*inputs)

        line = f"{name}: fwd {event_median(fwd_only):.1f} us, fwd+bwd {event_median(step):.1f} us"
        if bwd_alone is not None:
            line += f", backward op alone {event_median(lambda: bwd_alone(grad)):.1f} us"
        print(line)
        step()
        torch.cuda.synchronize()
        with profile(activities=[ProfilerActivity.CPU, ProfilerActivity.CUDA]) as prof:
            for _ in range(10):
                step()
            torch.cuda.synchronize()
        print(prof.key_averages().table(sort_by="self_device_time_total", row_limit=12,
                                        max_name_column_width=60))


if __name__ == "__main__":
    main()
