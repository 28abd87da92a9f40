"""One error convention for every command-line tool of the project.

A tool prints one line, ``error: <message>``, on stderr instead of a traceback, and exits

* ``2`` for bad input: bad arguments, and the input checks' errors — :class:`ValueError`
  (the project's ``EPWError``, ``DatasetError``, ``ConfigError``… derive from it; so do
  ``json.JSONDecodeError`` and ``UnicodeDecodeError``), :class:`FileNotFoundError`,
  :class:`IsADirectoryError`, :class:`NotADirectoryError`, :class:`PermissionError`, or
  an :class:`InputError`;
* ``1`` for a runtime failure (any other exception: EnergyPlus failed, a solver failed…);
* ``130`` on Ctrl-C.

``--debug`` anywhere on the command line (it is removed before the tool parses its
arguments), or ``TORCHRL_BLDG_DEBUG=1`` in the environment, prints the traceback (with the
whole message) before that line (same exit status). A multi-line message (e.g. EnergyPlus'
error file tail) is cut to its first line otherwise, with a pointer to ``--debug``.

Usage — the tool's ``main`` raises on errors (so it stays callable from tests and other
code) and returns ``None``/``0`` or an exit status; the module ends with::

    from torchrl_bldg.cli import run_main

    if __name__ == "__main__":
        sys.exit(run_main(main))

and builds its parser with :class:`ArgumentParser` (argparse's, whose usage errors print
one ``error: …`` line and exit 2 instead of the usage block).

This module imports nothing from the rest of the package: every layer uses it.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from typing import Any, TextIO

__all__ = [
    "DEBUG_ENV",
    "DEBUG_FLAG",
    "EXIT_FAILURE",
    "EXIT_INTERRUPTED",
    "EXIT_OK",
    "EXIT_USAGE",
    "ArgumentParser",
    "InputError",
    "debug_enabled",
    "exit_code_for",
    "format_error",
    "run_main",
]

EXIT_OK = 0
EXIT_FAILURE = 1  # runtime failure
EXIT_USAGE = 2  # bad input: arguments, missing/unreadable/malformed files
EXIT_INTERRUPTED = 130

DEBUG_FLAG = "--debug"
DEBUG_ENV = "TORCHRL_BLDG_DEBUG"

#: exception types that mean "the input is bad" (exit 2); anything else is a runtime failure
INPUT_ERRORS: tuple[type[BaseException], ...] = (
    ValueError,
    FileNotFoundError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
)


class InputError(Exception):
    """Bad input that is not naturally a ValueError / FileNotFoundError (exit 2)."""


class ArgumentParser(argparse.ArgumentParser):
    """:class:`argparse.ArgumentParser` whose usage errors are one line:
    ``error: <prog>: <message> (see --help)`` on stderr, then ``SystemExit(2)`` as argparse does."""

    def error(self, message: str) -> None:  # type: ignore[override]
        _print_line(f"error: {self.prog}: {message} (see --help)", sys.stderr)
        raise SystemExit(EXIT_USAGE)


def debug_enabled(argv: Sequence[str] | None = None) -> bool:
    """``--debug`` in ``argv`` or ``TORCHRL_BLDG_DEBUG`` set to a true value (1, true, yes, on)."""
    if argv is not None and DEBUG_FLAG in argv:
        return True
    return os.environ.get(DEBUG_ENV, "").strip().lower() in ("1", "true", "yes", "on")


def exit_code_for(exc: BaseException) -> int:
    """The exit status of an exception under this convention (2 bad input, 1 runtime failure)."""
    if isinstance(exc, KeyboardInterrupt):
        return EXIT_INTERRUPTED
    if isinstance(exc, (InputError, *INPUT_ERRORS)):
        return EXIT_USAGE
    return EXIT_FAILURE


def format_error(exc: BaseException, full: bool = False, hint: bool = True) -> str:
    """``error: <message>`` on one line. Bad-input errors show their message only; runtime
    failures are prefixed with their type. A multi-line message is cut to its first line,
    with (``hint``) a pointer to ``--debug``, which shows all of it — or kept whole (``full``)."""
    if isinstance(exc, KeyboardInterrupt):
        return "error: interrupted"
    msg = str(exc).strip()
    if isinstance(exc, KeyError) and len(exc.args) == 1 and isinstance(exc.args[0], str):
        msg = exc.args[0]  # str(KeyError('x')) is "'x'"
    if not msg:
        msg = type(exc).__name__
    elif exit_code_for(exc) == EXIT_FAILURE:
        msg = f"{type(exc).__name__}: {msg}"
    lines = msg.splitlines() or [msg]
    if full or len(lines) == 1:
        return "error: " + "\n".join(lines)
    first = lines[0].rstrip().rstrip(":")
    more = f" [{len(lines) - 1} more lines: rerun with {DEBUG_FLAG} or {DEBUG_ENV}=1]" if hint else ""
    return f"error: {first}{more}"


def run_main(
    main: Callable[[list[str]], Any],
    argv: Sequence[str] | None = None,
    *,
    stderr: TextIO | None = None,
) -> int:
    """Run a tool's ``main(argv)`` under the project's error convention; return the exit status.

    Args:
        main: ``argv list → None | int | result``: an ``int`` is the exit status, anything
            else means 0; it raises on errors.
        argv: the arguments (default ``sys.argv[1:]``). ``--debug`` is removed from them
            before ``main`` sees them.
        stderr: where the error line goes (default ``sys.stderr`` at call time).
    Returns:
        ``main``'s status, ``SystemExit``'s code (argparse's ``--help``/usage errors), or
        :func:`exit_code_for` of the exception after printing :func:`format_error`'s line.
    """
    args = list(sys.argv[1:] if argv is None else argv)
    debug = debug_enabled(args)
    args = [a for a in args if a != DEBUG_FLAG]
    try:
        rc = main(args)
    except SystemExit as e:  # argparse (--help, usage errors) or an explicit sys.exit in main
        code = e.code
        if code is None:
            return EXIT_OK
        if isinstance(code, int):
            return code
        _print_line(f"error: {code}", stderr or sys.stderr)
        return EXIT_FAILURE
    except BaseException as e:  # the whole point: one line instead of a traceback
        if not isinstance(e, Exception) and not isinstance(e, KeyboardInterrupt):
            raise  # GeneratorExit and the like are not errors of the tool
        out = stderr or sys.stderr
        if debug:  # the traceback holds the whole message; the last line stays the one-line summary
            traceback.print_exception(e, file=out)
        _print_line(format_error(e, hint=not debug), out)
        return exit_code_for(e)
    if isinstance(rc, int) and not isinstance(rc, bool):
        return rc
    return EXIT_OK  # None, or a result (e.g. a benchmark's dict): success


def _print_line(text: str, stream: TextIO) -> None:
    try:
        print(text, file=stream, flush=True)
    except (BrokenPipeError, ValueError):  # closed stream: nothing left to tell
        pass
