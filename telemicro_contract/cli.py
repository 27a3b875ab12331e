"""The command-line contract shared by ``telemicro-id``, ``telemicro-design`` and ``telemicro-runtime``.

Exit status 0 on success, 1 when a computation on valid input did not succeed
(:class:`~telemicro_contract.errors.SolverError`), 2 on bad input
(:class:`~telemicro_contract.errors.InputError`, or a file the file system refuses): one line
on stderr, ``PROG COMMAND: error: MESSAGE``, naming the file or field and the fix; never a
traceback for bad input.
"""
from __future__ import annotations

import sys
from typing import Callable

from .errors import InputError, SolverError
from .io import write_failure

__all__ = ["EXIT_OK", "EXIT_FAILED", "EXIT_BAD_INPUT", "run_command", "error_line"]

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2


def error_line(prog: str, command: str | None, message: object) -> str:
    """``PROG COMMAND: error: MESSAGE`` on one line (newlines of the message become ``; ``).

    Parameters
    ----------
    prog : str
        The program, e.g. ``"telemicro-id"``.
    command : str or None
        The sub-command.
    message : object
        The error (its ``str``).

    Returns
    -------
    str
    """
    text = "; ".join(line.strip() for line in str(message).splitlines() if line.strip())
    head = f"{prog} {command}" if command else prog
    return f"{head}: error: {text}"


def run_command(prog: str, command: str | None, func: Callable, *args) -> int:
    """Run a sub-command's handler under the exit-status contract of the module docstring.

    Parameters
    ----------
    prog : str
        The program name.
    command : str or None
        The sub-command (for the message).
    func : callable
        The handler; returns the exit status.
    *args
        Passed to ``func``.

    Returns
    -------
    int
        ``func``'s status, 2 for bad input, 1 for a failed computation.
    """
    try:
        return func(*args)
    except InputError as exc:
        print(error_line(prog, command, exc), file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:  # the file system refused a file named on the command line
        msg = write_failure(exc.filename, exc, "access") if exc.filename is not None else exc
        print(error_line(prog, command, msg), file=sys.stderr)
        return EXIT_BAD_INPUT
    except SolverError as exc:
        print(error_line(prog, command, exc), file=sys.stderr)
        return EXIT_FAILED
