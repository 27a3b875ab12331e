"""The two kinds of error every telemicro tool raises on purpose.

:class:`InputError` is bad input -- a file, a field, an option or a value that cannot be used; its
message names the offender and the fix, and every command line exits 2 with it.
:class:`SolverError` is a computation, a build or a run on valid input that did not succeed (a fit
that does not converge, a design the gate refuses, a compiler failure); the command lines exit 1.
Every error class of the packages derives from one of them, so a caller catches
``TelemicroError`` (or one of the two) and nothing else.  :class:`TelemicroWarning` is the base of
the warnings: input that is usable but suspect (a record that looks like a unit mistake); the
command lines print them as ``PROG COMMAND: warning: ...``.
"""
from __future__ import annotations

__all__ = ["TelemicroError", "InputError", "SolverError", "OutputError", "TelemicroWarning"]


class TelemicroError(Exception):
    """Base of every error telemicro raises on purpose; the message names the input and the fix."""


class InputError(TelemicroError, ValueError):
    """Bad input (file, field, option, value): the command lines exit 2 with the message."""


class SolverError(TelemicroError, RuntimeError):
    """A computation, build or run on valid input did not succeed: the command lines exit 1."""


class OutputError(InputError):
    """An output cannot be written (exists, read-only or full directory); names the file and the fix."""


class TelemicroWarning(UserWarning):
    """Base of every warning telemicro issues: usable but suspect input; the message names it and the fix."""
