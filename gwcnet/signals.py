"""SIGINT / SIGTERM as a recorded stop between items (:class:`StopSignals`) or held over a
block whose writes belong together (:func:`interrupts_deferred`)."""

from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator, Optional

from .errors import Interrupted

__all__ = ["StopSignals", "interrupts_deferred"]


class StopSignals:
    """SIGINT and SIGTERM recorded in ``signum`` instead of raised, for a loop that stops
    between items::

        with StopSignals() as stop:
            for item in items:
                work(item)
                if stop.signum is not None:
                    break

    A signal raised as an exception can land in a finaliser (a ``__del__``, a weakref
    callback), where Python reports and drops it: the loop would run to its end.  A second
    SIGINT raises KeyboardInterrupt at once.  Installed only in the main thread (where Python
    delivers signals); the previous handlers come back on exit."""

    def __init__(self) -> None:
        self.signum: Optional[int] = None
        self._previous: dict = {}

    def _handle(self, signum, frame) -> None:
        if self.signum is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signum = signum

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


class _HeldSignals(StopSignals):
    """StopSignals that keeps the first signal and raises on none, not even a second SIGINT."""

    def _handle(self, signum, frame) -> None:
        if self.signum is None:
            self.signum = signum


@contextlib.contextmanager
def interrupts_deferred() -> Iterator[None]:
    """Hold SIGINT and SIGTERM until the block ends, then raise :class:`Interrupted` for the
    first one: for work whose files and record must be written together (a predicted pair's
    outputs and its entry in the report), so that a stop never leaves one without the other.
    Outside the main thread (where Python delivers no signals) a plain block."""
    with _HeldSignals() as held:
        yield
    if held.signum is not None:
        raise Interrupted(held.signum)
