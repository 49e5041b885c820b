"""Run several ``gwcnet`` command lines in one child process, for the CLI tests.

``python tests/cli_batch.py RESULTS.json < cases.json`` reads a JSON list of argument lists
and runs each through :func:`gwcnet.cli.main`, as ``python -m gwcnet`` does, with its own
stdout and stderr; it writes a JSON list of ``{"argv", "code", "stdout", "stderr"}`` to
RESULTS.json.  An exception that escapes ``main`` is written to that command's stderr as the
interpreter would (a traceback) with status 1, and ``SystemExit`` gives its status, so the
tests see what a user would see, while Python and torch start once per batch instead of once
per command line.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import traceback


def run_one(argv: list[str]) -> dict:
    from gwcnet import cli

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = cli.main(argv)
        except SystemExit as exc:
            if exc.code is None or isinstance(exc.code, int):
                code = exc.code or 0
            else:  # SystemExit("message"): the interpreter prints it and exits with 1
                print(exc.code, file=sys.stderr)
                code = 1
        except BaseException:  # noqa: BLE001 - reported like the interpreter would
            traceback.print_exc()
            code = 1
    return {"argv": argv, "code": code, "stdout": out.getvalue(), "stderr": err.getvalue()}


if __name__ == "__main__":
    results = [run_one(argv) for argv in json.load(sys.stdin)]
    with open(sys.argv[1], "w") as f:
        json.dump(results, f)
