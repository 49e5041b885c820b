"""The stop request of a run: SIGINT/SIGTERM handlers that let the step in progress finish,
so that a run stops at a step boundary with its checkpoint (:class:`StopRequest`)."""

from __future__ import annotations

import logging
import signal

from ..signals import StopSignals

__all__ = ["StopRequest"]

log = logging.getLogger(__name__)


class StopRequest(StopSignals):
    """SIGINT/SIGTERM handlers that ask the training loop to stop.

    The loop sets ``step_in_progress`` (the number of the step running, None between steps)
    and ``steps_done``, so that the message says exactly where the run stops: at the end of
    the step in progress, or at once between steps.  In a distributed run all processes stop
    after the same step: the one in progress or, between steps, the next.  A second SIGINT
    raises KeyboardInterrupt at once.  Installed only in the main thread; restored on exit.
    """

    def __init__(self, distributed: bool = False) -> None:
        super().__init__()
        self.step_in_progress: int | None = None
        self.steps_done = 0
        self.distributed = distributed

    def requested(self) -> bool:
        """Whether a stop signal came."""
        return self.signum is not None

    def _handle(self, signum, frame) -> None:
        super()._handle(signum, frame)
        name = signal.Signals(signum).name
        if self.step_in_progress is not None:
            log.warning("received %s during step %d: stopping when it ends (a second Ctrl-C "
                        "stops at once, without saving it)", name, self.step_in_progress)
        elif self.distributed:
            log.warning("received %s after step %d: stopping after the next step", name,
                        self.steps_done)
        else:
            log.warning("received %s after step %d, between steps: stopping now", name,
                        self.steps_done)
