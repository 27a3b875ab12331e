"""Writing results: never half-written, never silently replaced, never left by a failed command.

:func:`atomic_write` is the one write-to-a-temporary-name-then-rename of the packages: a reader
sees the old file or the new one, never a part.  :class:`Outputs` is the set of files one command
writes: it refuses existing results unless told to replace them, stages every file under a
temporary name and renames them into place only when the whole command succeeded, so nothing
is left written when a later step fails.  A file system that refuses a write (read-only or full
directory) becomes an :class:`~telemicro_contract.errors.OutputError` naming the file and the fix.
"""
from __future__ import annotations

import errno
import os
import secrets
from pathlib import Path
from typing import Callable, Iterable

from .errors import OutputError

__all__ = ["read_text", "atomic_write", "temporary_path", "write_failure", "Outputs"]

_FULL = {errno.ENOSPC, errno.EFBIG, errno.EDQUOT}
_DENIED = {errno.EACCES, errno.EPERM, errno.EROFS}


def read_text(path: str | Path, error: type, what: str = "file") -> str:
    """The text of a UTF-8 file (without a byte-order mark), or ``error`` naming the file and what is wrong.

    Parameters
    ----------
    path : str or Path
        The file.
    error : type
        The :class:`~telemicro_contract.errors.InputError` subclass to raise.
    what : str, optional
        What the file should be (``"CSV"``, ``"TOML"`` ...), for the message.

    Returns
    -------
    str

    Raises
    ------
    InputError
        (``error``) when the file cannot be read or is not UTF-8 text (a binary file, another
        encoding): the message gives the byte offset.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise error(f"{path}: cannot read ({exc.strerror or exc}): check the path and its permissions") from None
    try:
        return data.decode("utf-8-sig")  # a UTF-8 byte-order mark (spreadsheet exports) is dropped
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not a UTF-8 text {what} (byte 0x{data[exc.start]:02x} at offset {exc.start}): "
                    f"save it as UTF-8 text") from None


def temporary_path(path: str | Path) -> Path:
    """A fresh hidden name beside ``path`` with the same suffix (``.NAME.<random>.tmp.SUFFIX``).

    Parameters
    ----------
    path : str or Path
        The final file.

    Returns
    -------
    Path
    """
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}{secrets.token_hex(3)}.tmp{path.suffix}")


def write_failure(path: str | Path, exc: OSError, action: str = "write") -> OutputError:
    """The :class:`OutputError` for an access to ``path`` that the file system refused.

    Parameters
    ----------
    path : str or Path
        The file.
    exc : OSError
        What the file system said.
    action : str, optional
        ``"write"`` (default) or ``"access"`` (when it is not known whether it was read or written).

    Returns
    -------
    OutputError
        Naming the file, the reason and the fix.
    """
    reason = exc.strerror or str(exc)
    if exc.errno in _FULL:
        fix = "free space on that disk or write somewhere else"
    elif exc.errno in _DENIED:
        fix = "it is not accessible: choose a writable directory or fix the permissions"
    elif exc.errno in (errno.ENOENT, errno.ENOTDIR):
        fix = "the file or its directory does not exist: check the path"
    elif exc.errno == errno.EISDIR:
        fix = "it is a directory: give a file"
    else:
        fix = "check the path"
    return OutputError(f"{path}: cannot {action} ({reason}): {fix}")


def atomic_write(path: str | Path, content: str | bytes | Callable[[Path], None]) -> Path:
    """Write ``path`` under a temporary name in its directory, then rename it over ``path``.

    Parameters
    ----------
    path : str or Path
        The file to (re)place.
    content : str, bytes or callable
        The text or bytes, or ``write(tmp_path)`` that writes the file (e.g. ``fig.savefig``);
        the temporary name keeps the suffix, so writers that infer the format from it work.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OutputError
        When the file system refuses (read-only or full directory); ``path`` is then untouched
        and no temporary file is left.
    """
    path = Path(path)
    tmp = temporary_path(path)
    try:
        if callable(content):
            content(tmp)
        elif isinstance(content, bytes):
            tmp.write_bytes(content)
        else:
            tmp.write_text(content)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise write_failure(path, exc) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


class Outputs:
    """The files one command writes, committed together when it succeeds.

    Parameters
    ----------
    paths : iterable of str or Path or None
        The results the command will write (``None`` entries are ignored, for optional outputs).
    force : bool, optional
        Replace existing files; without it an existing one is refused before anything runs.
    option : str, optional
        The command-line option that replaces them (named in the refusal), default ``--force``.

    Raises
    ------
    OutputError
        When a result exists and ``force`` is false, or its directory does not exist.

    Notes
    -----
    Use::

        outs = Outputs([out_json, plot_png], force=ns.force)   # refuses before the work
        ...                                                    # the work
        with outs:
            write_report(report, outs.path(out_json))
            save_figure(plot_fit(res), outs.path(plot_png))    # fails: neither file is written
    """

    def __init__(self, paths: Iterable, force: bool = False, option: str = "--force") -> None:
        self.targets = [Path(p) for p in paths if p is not None]
        self.force = bool(force)
        self._staged: dict = {}
        for p in self.targets:
            if p.exists() and not self.force:
                raise OutputError(f"{p} exists (an earlier result): pass {option} to replace it, "
                                  "or choose another name")
            if p.exists() and p.is_dir():
                raise OutputError(f"{p} is a directory: give a file name")
        self._check_directories()  # before the work: a fit of minutes is not lost to a mistyped folder

    def _check_directories(self) -> None:
        for p in self.targets:
            if not p.parent.is_dir():
                raise OutputError(f"{p}: its directory {p.parent} does not exist: create it or give another path")

    def path(self, target: str | Path) -> Path:
        """The temporary file to write instead of ``target`` (one of the declared paths).

        Parameters
        ----------
        target : str or Path
            A declared result.

        Returns
        -------
        Path
        """
        target = Path(target)
        if target not in self.targets:
            raise KeyError(f"{target} is not one of the declared outputs {self.targets}")
        if target not in self._staged:
            self._staged[target] = temporary_path(target)
        return self._staged[target]

    def __enter__(self) -> "Outputs":
        self._check_directories()  # again: it may have gone during the work
        return self

    def __exit__(self, kind, exc, tb) -> bool:
        if kind is not None:
            named = {str(tmp): target for target, tmp in self._staged.items()}
            self.discard()
            if isinstance(exc, OSError) and exc.filename is not None:
                raise write_failure(named.get(str(exc.filename), exc.filename), exc) from None
            return False
        try:
            for target, tmp in self._staged.items():
                if tmp.exists():
                    os.replace(tmp, target)
        except OSError as e:
            self.discard()
            raise write_failure(target, e) from None
        self._staged.clear()
        return False

    def discard(self) -> None:
        """Remove every staged file (nothing of this command stays on disk)."""
        for tmp in self._staged.values():
            try:
                tmp.unlink(missing_ok=True)
            except OSError:  # pragma: no cover - best effort on a broken file system
                pass
        self._staged.clear()
