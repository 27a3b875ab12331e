"""Progress and warnings through :mod:`logging`: the packages log, the command lines show it.

The packages never print progress: they log to loggers under their own names
(``telemicro_id.estimation`` ...), which show nothing until the application configures logging
(``logging.basicConfig(level=logging.INFO)`` in a script or notebook).  The command lines
configure it with :func:`cli_logging`: progress (INFO) and warnings go to stderr, ``--quiet``
keeps only warnings and errors.  Code that writes progress to a file-like ``stream`` (the IPOPT
iteration lines of a fit) is given a :class:`LogStream`, which turns each line into a record.
"""
from __future__ import annotations

import contextlib
import logging
import sys
import warnings
from typing import Iterator

__all__ = ["PACKAGE_LOGGERS", "LogStream", "cli_logging"]

#: The loggers of the packages (children inherit the command line's handler).
PACKAGE_LOGGERS = ("telemicro_contract", "telemicro_id", "telemicro_design", "telemicro_runtime", "telemicro_demo")


class LogStream:
    """A write-only text stream whose lines become INFO records of ``logger``.

    Parameters
    ----------
    logger : logging.Logger or str
        The logger (or its name).
    level : int, optional
        Level of the records (default INFO).
    """

    def __init__(self, logger, level: int = logging.INFO) -> None:
        self.logger = logging.getLogger(logger) if isinstance(logger, str) else logger
        self.level = level
        self._buf = ""

    def write(self, text: str) -> int:
        """Log every complete line of ``text`` (the rest waits for its end of line).

        Parameters
        ----------
        text : str
            Text as a ``print(..., file=stream)`` writes it.

        Returns
        -------
        int
            Characters taken.
        """
        self._buf += text
        *lines, self._buf = self._buf.split("\n")
        for line in lines:
            if line.strip():
                self.logger.log(self.level, line.rstrip())
        return len(text)

    def flush(self) -> None:
        """Nothing to flush: records are emitted per line."""


@contextlib.contextmanager
def cli_logging(prog: str, command: str | None, quiet: bool = False) -> Iterator[None]:
    """Show the packages' log records and Python warnings on stderr while a command runs.

    Progress (INFO) lines are printed as they are; warnings as ``PROG COMMAND: warning: ...``.

    Parameters
    ----------
    prog : str
        The program, e.g. ``"telemicro-id"``.
    command : str or None
        The sub-command.
    quiet : bool, optional
        Only warnings and errors (``--quiet``).
    """
    head = f"{prog} {command}" if command else prog

    class _Format(logging.Formatter):
        def format(self, record):
            msg = record.getMessage()
            return f"{head}: {record.levelname.lower()}: {msg}" if record.levelno >= logging.WARNING else msg

    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(_Format())
    loggers = [logging.getLogger(n) for n in PACKAGE_LOGGERS]
    saved = [(lg, lg.level, lg.propagate) for lg in loggers]
    for lg in loggers:
        lg.addHandler(handler)
        lg.setLevel(logging.WARNING if quiet else logging.INFO)
        lg.propagate = False
    show = logging.getLogger(PACKAGE_LOGGERS[0])
    with warnings.catch_warnings():
        warnings.showwarning = lambda message, *a, **k: show.warning(str(message))
        try:
            yield
        finally:
            handler.flush()
            for lg, level, propagate in saved:
                lg.removeHandler(handler)
                lg.setLevel(level)
                lg.propagate = propagate
