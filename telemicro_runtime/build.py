"""Build a generated directory with its own Makefile: ``telemicro-runtime build DIR``.

The Makefile written by :func:`telemicro_runtime.codegen.generate` is standalone (``make -C DIR``
works without Python); this is the launcher that runs it and turns a failure into an error
naming the directory and the compiler's message.
"""
from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from telemicro_contract.errors import SolverError

from .seal import IntegrityError, verify_directory

__all__ = ["BuildError", "IntegrityError", "build", "binary", "check_object_symbols", "FORBIDDEN_SYMBOLS"]

#: Undefined symbols a generated object must not reference: it allocates nothing.
FORBIDDEN_SYMBOLS = ("malloc", "calloc", "realloc", "free", "aligned_alloc", "posix_memalign", "alloca")


class BuildError(SolverError):
    """``make`` failed, or the generated code breaks a rule of the runtime."""


def binary(directory: str | Path, name: str = "telemicro_rt") -> Path:
    """Path of a program built in ``directory`` (``telemicro_rt`` or ``tm_bench``).

    Parameters
    ----------
    directory : str or Path
        A generated and built directory.
    name : str, optional
        ``telemicro_rt`` or ``tm_bench``.
    """
    return Path(directory) / name


def build(directory: str | Path, jobs: int = 2, targets: tuple[str, ...] = ("all",)) -> Path:
    """Run ``make`` in a directory written by ``telemicro-runtime generate``.

    Parameters
    ----------
    directory : str or Path
        The generated directory (holds ``Makefile`` and ``manifest.json``).
    jobs : int
        Parallel make jobs.
    targets : tuple of str
        Make targets (default ``all``: ``telemicro_rt``, ``tm_bench``, ``libtelemicro_gen.so``).

    Returns
    -------
    Path
        The ``telemicro_rt`` program.

    Raises
    ------
    BuildError
        If the directory was not generated, ``make``/``gcc`` is missing, or the build fails
        (the message carries the compiler's output).
    IntegrityError
        If a generated file differs from ``manifest.json`` (names the file; nothing is built).
    """
    d = Path(directory)
    if not (d / "Makefile").is_file() or not (d / "manifest.json").is_file():
        raise BuildError(f"{d}: no Makefile/manifest.json here; run `telemicro-runtime generate DESIGN.toml --out {d}` first")
    verify_directory(d, inputs=False)
    if shutil.which("make") is None:
        raise BuildError("make is not installed: install make and gcc (Debian: apt-get install build-essential)")
    proc = subprocess.run(["make", "-C", str(d), f"-j{jobs}", *targets], capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(f"{d}: make failed (exit {proc.returncode}):\n{proc.stdout[-4000:]}\n{proc.stderr[-4000:]}")
    return binary(d)


def check_object_symbols(obj: str | Path) -> dict:
    """Prove that a compiled generated object allocates nothing and keeps no mutable state.

    Reads the symbol table with ``nm``: an undefined reference to any of
    :data:`FORBIDDEN_SYMBOLS` means allocation; a symbol in .data or .bss (``nm`` types
    d, D, b, B) is mutable static state.  Read-only tables (type r/R) are fine.

    Parameters
    ----------
    obj : str or Path
        A compiled object file.

    Returns
    -------
    dict
        ``{"undefined": [...], "mutable": [...]}``.

    Raises
    ------
    BuildError
        When the object breaks either rule; the message names the symbols.
    """
    obj = Path(obj)
    proc = subprocess.run(["nm", str(obj)], capture_output=True, text=True, check=False)
    if proc.returncode != 0:
        raise BuildError(f"{obj}: nm failed: {proc.stderr.strip()}")
    undefined, mutable = [], []
    for line in proc.stdout.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0] == "U":
            undefined.append(parts[1])
        elif len(parts) == 3 and parts[1] in "dDbB":
            mutable.append(parts[2])
    alloc = sorted(s for s in undefined if s.split("@")[0] in FORBIDDEN_SYMBOLS)
    if alloc or mutable:
        raise BuildError(f"{obj}: generated code must not allocate or keep static state; "
                         f"allocation calls {alloc}, mutable static symbols {mutable}")
    return {"undefined": sorted(undefined), "mutable": mutable}
