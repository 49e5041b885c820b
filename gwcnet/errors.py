"""The errors and exit statuses shared by the library and the command line.

Library code raises :class:`CommandError` for a problem the user can fix (a bad option or
input file) and :class:`Interrupted` for a stop by signal; :mod:`gwcnet.cli` turns both into
one line on stderr and the exit status below.  Importing this module imports nothing else.
"""

from __future__ import annotations

import signal

__all__ = ["EXIT_OK", "EXIT_FAILURE", "EXIT_USAGE", "CommandError", "Interrupted"]

EXIT_OK = 0
EXIT_FAILURE = 1  # the work started and could not finish
EXIT_USAGE = 2  # a bad option or input, found before any work (argparse's status too)


class CommandError(Exception):
    """A problem a command reports as ``gwcnet <command>: error: <message>`` (one line) and
    exit status ``code`` (:data:`EXIT_USAGE` by default, :data:`EXIT_FAILURE` once the work
    has started)."""

    def __init__(self, message: str, code: int = EXIT_USAGE):
        super().__init__(message)
        self.code = code


class Interrupted(KeyboardInterrupt):
    """A stop by signal ``signum`` (the ``gwcnet`` command raises it for SIGTERM, as Python
    raises KeyboardInterrupt for SIGINT); ``str()`` says what was saved, where known."""

    def __init__(self, signum: int = signal.SIGINT, message: str = ""):
        super().__init__(message)
        self.signum = int(signum)
        self.message = message
