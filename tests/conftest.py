"""Shared pytest configuration: devices, dtypes, cases and helpers for the op tests."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
import torch

CUDA = torch.cuda.is_available()

DEVICES = [
    "cpu",
    pytest.param("cuda", marks=pytest.mark.skipif(not CUDA, reason="CUDA is not available")),
]

FLOAT_DTYPES = [torch.float32, torch.float64, torch.float16, torch.bfloat16]

# The tests of tensors past 2^31 elements take several GB: they run wherever the device has
# the memory (require_memory), on the CPU one at a time across xdist workers (the
# `large_cpu` fixture below) in 20-70 s each on 2 cores; GWC_TEST_LARGE=0 skips the CPU ones.
LARGE_DEVICES = [
    pytest.param(
        "cpu",
        marks=[pytest.mark.large_cpu,
               pytest.mark.skipif(os.environ.get("GWC_TEST_LARGE") == "0",
                                  reason="GWC_TEST_LARGE=0 skips the large CPU tests")],
    ),
    pytest.param("cuda", marks=pytest.mark.skipif(not CUDA, reason="CUDA is not available")),
]


# gwc_volume and concat_volume cases: (B, C, H, W, max_disp, num_groups).
VOLUME_SHAPES = [
    (1, 8, 5, 7, 3, 2),  # basic
    (2, 6, 4, 5, 9, 3),  # max_disp > W, B > 1
    (1, 4, 3, 1, 4, 2),  # W = 1
    (1, 4, 1, 9, 4, 4),  # H = 1, G = C
    (1, 5, 3, 6, 2, 1),  # G = 1 (full correlation), odd C
    (2, 16, 3, 133, 50, 2),  # more than one x tile and one disparity block on CUDA
    (1, 20, 2, 37, 13, 1),  # C/G = 20: several channel chunks on CUDA
    (1, 18, 2, 21, 8, 2),  # C/G = 9: a partial channel chunk
    (1, 8, 3, 24, 11, 2),  # W a multiple of 8: the CUDA kernels' vector paths
    (2, 16, 3, 136, 50, 4),  # ... with two x tiles and two disparity blocks
    (1, 40, 2, 40, 13, 2),  # ... with C/G = 20
    (2, 8, 200, 16, 5, 2),  # more tiles than the CUDA forward's persistent grid has blocks
    (1, 2, 2, 1030, 70, 1),  # W > 1024, D > 64: rows wider than a block's x tile, many planes
    (0, 4, 3, 6, 4, 2),  # B = 0
    (1, 4, 0, 6, 4, 2),  # H = 0
    (1, 4, 3, 0, 4, 2),  # W = 0
]
VOLUME_SHAPE_IDS = ["B{}C{}H{}W{}D{}G{}".format(*s) for s in VOLUME_SHAPES]
# Shapes small enough for float64 gradcheck.
VOLUME_GRAD_SHAPES = [(1, 4, 2, 5, 3, 2), (2, 3, 2, 3, 5, 3), (1, 2, 1, 1, 2, 1), (1, 6, 2, 4, 4, 6)]
# Bad arguments of gwc_volume (concat_volume takes the first six, without num_groups) and
# the error message each must give.
BAD_FEATURES = [
    (lambda l, r: (l[0], r[0], 4, 2), "expected left to be a 4-D tensor"),
    (lambda l, r: (l, r[0], 4, 2), "expected right to be a 4-D tensor"),
    (lambda l, r: (l, r[:, :, :, :5], 4, 2), "same shape"),
    (lambda l, r: (l, r.double(), 4, 2), "same dtype"),
    (lambda l, r: (l.int(), r.int(), 4, 2), "floating-point"),
    (lambda l, r: (l, r, 0, 2), "max_disp >= 1"),
    (lambda l, r: (l, r, 4, 0), "num_groups >= 1"),
    (lambda l, r: (l, r, 4, 3), "divisible by num_groups"),
]


def pytest_configure(config):
    config.addinivalue_line("markers", "cuda: needs a CUDA GPU")
    config.addinivalue_line("markers", "slow: takes more than a few seconds on 2 CPU cores")
    config.addinivalue_line("markers", "large_cpu: needs over 10 GB of memory, one at a time")
    workers = os.environ.get("PYTEST_XDIST_WORKER_COUNT")
    if workers:
        # Under pytest-xdist (`make test` runs one worker per core), each worker and the
        # processes it starts take their share of the cores: with torch's default of one
        # thread per core in every worker, their OpenMP threads spin against each other.
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        threads = str(max(1, (cores or 1) // int(workers)))
        os.environ.setdefault("OMP_NUM_THREADS", threads)
        torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


# Layouts of test inputs: contiguous; a strided view of a larger tensor; contiguous but one
# element into its storage, so that no row is aligned for the kernels' vector accesses.
LAYOUTS = [True, False, "offset"]
LAYOUT_IDS = ["contig", "strided", "offset"]


def at_storage_offset_one(t):
    """A contiguous copy of t whose data starts one element into its storage."""
    flat = torch.empty(t.numel() + 1, dtype=t.dtype, device=t.device)
    view = flat[1:].view(t.shape)
    view.copy_(t)
    return view


def make_features(shape, dtype, device, contiguous, requires_grad=False):
    """Two [B, C, H, W] tensors in one of LAYOUTS (contiguous: True, False or "offset")."""
    b, c, h, w = shape
    out = []
    for _ in range(2):
        if contiguous is False:
            t = torch.randn(b, c, w, 2 * h + 1, dtype=torch.float64).transpose(2, 3)[:, :, 1::2]
        else:
            t = torch.randn(b, c, h, w, dtype=torch.float64)
        t = t.to(device=device, dtype=dtype)
        if contiguous == "offset":
            t = at_storage_offset_one(t)
        if min(shape) > 1:  # torch calls views with size-1 or empty dims contiguous
            assert t.is_contiguous() == (contiguous is not False)
        out.append(t.requires_grad_(requires_grad))
    return out


def make_cost(shape, dtype, device, contiguous, scale=4.0):
    """A [B, D, H, W] cost in one of LAYOUTS."""
    b, d, h, w = shape
    if contiguous is False:
        t = torch.randn(b, h, w, d, dtype=torch.float64).permute(0, 3, 1, 2)
    else:
        t = torch.randn(b, d, h, w, dtype=torch.float64)
    t = (t * scale).to(device=device, dtype=dtype)
    return at_storage_offset_one(t) if contiguous == "offset" else t


def assert_close_as_precise_as_reference(ours, ref_same_dtype, ref64):
    """Ours must be at least as accurate (vs float64) as the reference run in the same dtype.

    For float32/float64 that is an allclose at the dtype's tolerance; for half types the
    max error against float64 may exceed the same-precision reference's only by rounding
    noise.
    """
    assert ours.shape == ref64.shape and ours.dtype == ref_same_dtype.dtype
    if ours.numel() == 0:
        return
    assert torch.isfinite(ours).all()
    err = (ours.double() - ref64).abs().max().item()
    if ours.dtype in (torch.float16, torch.bfloat16):
        ref_err = (ref_same_dtype.double() - ref64).abs().max().item()
        ulp = torch.finfo(ours.dtype).eps * ref64.abs().max().item()
        assert err <= 1.01 * ref_err + 0.5 * ulp, (err, ref_err)
    else:
        tol = 1e-12 if ours.dtype == torch.float64 else 1e-5
        scale = max(1.0, ref64.abs().max().item())
        assert err <= tol * scale, err


def to_reference_dtype(x):
    return x.detach().double().cpu()


def grads(fn, inputs, grad_out):
    inputs = [x.detach().clone().requires_grad_() for x in inputs]
    out = fn(*inputs)
    if not out.requires_grad:  # the reference loop builds no graph when W = 0
        return [torch.zeros_like(x) for x in inputs]
    out.backward(grad_out)
    return [x.grad for x in inputs]


def assert_grads_as_precise_as_reference(fn, ref_fn, inputs, grad_out):
    """fn's input gradients for grad_out, each at least as accurate (vs ref_fn in float64)
    as ref_fn's run on the CPU in the inputs' dtype (assert_close_as_precise_as_reference)."""
    ours = grads(fn, inputs, grad_out)
    ref64 = grads(ref_fn, [to_reference_dtype(t) for t in inputs], grad_out.double().cpu())
    ref = grads(ref_fn, [t.cpu() for t in inputs], grad_out.cpu())
    for o, r, r64 in zip(ours, ref, ref64):
        assert_close_as_precise_as_reference(o.cpu(), r, r64)


def assert_compiled_matches_eager(fn, inputs, dynamic):
    """torch.compile(fn, fullgraph=True) (inductor, or aot_eager with dynamic shapes) gives
    eager's outputs and input gradients."""
    torch._dynamo.reset()
    backend = "inductor" if not dynamic else "aot_eager"
    compiled = torch.compile(fn, fullgraph=True, dynamic=dynamic, backend=backend)
    out = compiled(*inputs)
    grad_out = torch.randn_like(out)
    got = torch.autograd.grad(out, inputs, grad_out)
    expected_out = fn(*inputs)
    expected = torch.autograd.grad(expected_out, inputs, grad_out)
    torch.testing.assert_close(out, expected_out)
    for a, b in zip(got, expected):
        torch.testing.assert_close(a, b)


def assert_independent_of_thread_count(run):
    """run() gives bitwise-equal tensors on one CPU thread and on several."""
    threads = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = run()
        torch.set_num_threads(max(2, threads))
        many = run()
    finally:
        torch.set_num_threads(threads)
    for a, b in zip(one, many):
        assert torch.equal(a, b)


def capture_and_replay(step, leaves):
    """Runs step() (which calls backward on leaves) captured in a CUDA graph and replayed;
    returns (the replay's output, the eager output of a fresh step())."""
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(side):  # warm up outside the capture, as CUDA graphs require
        for _ in range(2):
            step()
    torch.cuda.current_stream().wait_stream(side)
    for t in leaves:
        t.grad = None
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        captured = step()
    for t in leaves:
        t.grad.zero_()
    graph.replay()
    torch.cuda.synchronize()
    return captured, step()


def _available_memory() -> int:
    """Bytes of memory the kernel can give without swapping (MemAvailable: free memory plus
    the page cache it can drop), or the free pages where /proc/meminfo is absent."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_AVPHYS_PAGES")


# What the CPU's other processes (another xdist worker: up to ~2 GB) may still need while a
# large test runs.
CPU_HEADROOM = 2 * 2**30


def require_memory(device, nbytes):
    """Skips the test unless nbytes are free on device (on the CPU, with CPU_HEADROOM to spare)."""
    if device == "cuda":
        torch.cuda.empty_cache()
        free = torch.cuda.mem_get_info()[0]
    else:
        free = _available_memory() - CPU_HEADROOM
    if free < nbytes:
        pytest.skip(f"needs {nbytes / 2**30:.1f} GiB free on {device}, {free / 2**30:.1f} GiB are")


@pytest.fixture(autouse=True)
def large_cpu(request):
    """Tests marked large_cpu run one at a time across processes (an exclusive lock on a file
    in the temporary folder), so that two xdist workers never hold two of them in memory."""
    if request.node.get_closest_marker("large_cpu") is None:
        yield
        return
    import fcntl  # POSIX: the one place of the suite that needs it

    with open(Path(tempfile.gettempdir()) / "gwc_ops_large_cpu_tests.lock", "a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def rows_to_check(h, w, index):
    """Row slices of a tensor [..., H, W]: its first two rows, its last two, and the three
    around the row that holds the element at flat index `index` (such as 2^31, where a
    32-bit offset would wrap)."""
    y = (index // w) % h
    return [slice(0, min(2, h)), slice(max(0, y - 1), min(h, y + 2)), slice(max(0, h - 2), h)]


def assert_rows_match_op_on_rows(fn, inputs, index=2**31):
    """fn(*inputs) and its inputs' gradients, for a random output gradient, checked row by
    row against fn run on those rows of the inputs alone (the rows of rows_to_check).

    inputs: leaf tensors [B, *, H, W] that require grad; fn gives [..., H, W] whose row y
    depends only on row y of each input (the cost-volume ops and soft_argmin).
    """
    out = fn(*inputs)
    h, w = out.shape[-2:]
    grad = torch.randn_like(out)
    out.backward(grad)
    out = out.detach()
    for rows in rows_to_check(h, w, index):
        part = [x.detach()[:, :, rows].contiguous().requires_grad_() for x in inputs]
        o = fn(*part)
        o.backward(grad[..., rows, :].contiguous())
        torch.testing.assert_close(out[..., rows, :], o.detach(), msg=lambda m: f"rows {rows}: {m}")
        for x, p in zip(inputs, part):
            torch.testing.assert_close(x.grad[:, :, rows], p.grad, msg=lambda m: f"grad, rows {rows}: {m}")
