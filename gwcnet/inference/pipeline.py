"""A three-stage pipeline for sequences: decode the next items in background threads while the
calling thread runs the network on this one, and write the outputs of the last ones in other
background threads (:func:`run_pipeline`; ``gwcnet predict`` on a folder or glob of frames).

The calling thread keeps the network (and its CUDA graph) to itself; decoding (Pillow, zlib)
and writing (numpy, zlib, file I/O) release the GIL for most of their time, so they overlap
with it.  Results are taken in order, and each stage is bounded (``prefetch`` items decoded
ahead, ``backlog`` outputs waiting to be written), so memory stays flat on any length.

Faults and stops: an exception in a reader or a writer is raised in the calling thread (from
where the item's result is taken, so at most a few items later), and so is one of the calling
thread itself (``KeyboardInterrupt`` included).  Either way the pipeline then stops reading,
waits for the writes already handed out, calls ``done`` for each of them that succeeded, in
order and with SIGINT / SIGTERM held (:func:`gwcnet.signals.interrupts_deferred`), and
re-raises the first exception: what ``done`` recorded is exactly what was written.  No thread
is left running.
"""

from __future__ import annotations

import contextlib
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any, Callable, Deque, Optional, Sequence, Tuple

from ..errors import Interrupted
from ..signals import interrupts_deferred

__all__ = ["run_pipeline"]


def run_pipeline(items: Sequence[Any], read: Callable[[Any], Any],
                 compute: Callable[[int, Any, Any], Any], write: Callable[[int, Any], Any],
                 done: Callable[[int, Any], None], readers: int = 2, writers: int = 2,
                 prefetch: Optional[int] = None, backlog: Optional[int] = None) -> None:
    """Run every item through ``read`` -> ``compute`` -> ``write`` -> ``done``.

    Args:
        items: what to process, in order.
        read: ``read(item) -> data``, in one of ``readers`` threads, up to ``prefetch``
            (default ``2 * readers``) items ahead.
        compute: ``compute(index, item, data) -> output`` in the calling thread, in order;
            ``None``: nothing to write for this item.
        write: ``write(index, output) -> record``, in one of ``writers`` threads.
        done: ``done(index, record)`` in the calling thread, in order, after the write.
        readers, writers: thread counts, >= 1.
        backlog: outputs handed to the writers and not yet done, at most (default
            ``2 * writers``); the calling thread waits beyond it.

    Raises:
        whatever ``read``, ``compute``, ``write`` or ``done`` raised first (see the module
        docstring for what happens before).
    """
    if readers < 1 or writers < 1:
        raise ValueError(f"readers and writers must be >= 1, got {readers} and {writers}")
    prefetch = 2 * readers if prefetch is None else max(1, prefetch)
    backlog = 2 * writers if backlog is None else max(1, backlog)
    read_pool = ThreadPoolExecutor(readers, thread_name_prefix="gwcnet-read")
    write_pool = ThreadPoolExecutor(writers, thread_name_prefix="gwcnet-write")
    reads: Deque[Future] = deque()
    writes: Deque[Tuple[int, Future]] = deque()
    try:
        upcoming = iter(enumerate(items))
        for index, item in upcoming:
            reads.append(read_pool.submit(read, item))
            if len(reads) >= prefetch:
                break
        for index, item in enumerate(items):
            data = reads.popleft().result()
            for _, ahead in upcoming:
                reads.append(read_pool.submit(read, ahead))
                break
            output = compute(index, item, data)
            if output is not None:
                writes.append((index, write_pool.submit(write, index, output)))
            # The writes finished so far, in order; and a wait where they fall behind.
            while writes and (writes[0][1].done() or len(writes) > backlog):
                finished, future = writes.popleft()
                done(finished, future.result())
        while writes:
            finished, future = writes.popleft()
            done(finished, future.result())
    except BaseException:
        read_pool.shutdown(wait=True, cancel_futures=True)
        _finish_writes(writes, done)
        raise
    finally:
        read_pool.shutdown(wait=True, cancel_futures=True)
        write_pool.shutdown(wait=True)


def _finish_writes(writes: Deque[Tuple[int, Future]], done: Callable[[int, Any], None]) -> None:
    """After a fault or a stop: wait for the writes handed out and record those that
    succeeded, in order, with signals held until all are recorded."""
    # A stop while finishing (held here, or by a deferral inside ``done`` after its record)
    # changes nothing: the first exception says it all, and the rest is recorded too.
    with contextlib.suppress(Interrupted), interrupts_deferred():
        while writes:
            index, future = writes.popleft()
            if future.exception() is None:
                with contextlib.suppress(Interrupted):
                    done(index, future.result())
