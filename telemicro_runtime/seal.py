"""The binary bound to its gate: what ``generate`` seals, and what ``build``, ``run`` and the binary check.

Three hashes, all SHA-256:

``design_sha256``
    the fully resolved design: the design TOML, every parameter file it references
    (``[master] file = ...``, ``[slave] file = ...``) and whether the gate was forced
    (:func:`design_digest`).  The binary carries it, every run summary and log reports it, and a
    tuning update must carry it to be applied (``tm_tuning.c``).
``files``
    every file ``generate`` wrote, in ``manifest.json`` and in ``SHA256SUMS`` (``sha256sum``
    format).  ``build`` and ``run`` refuse a directory whose files differ
    (:func:`verify_directory`); the generated Makefile compiles the names of the files that
    differ into the binary (``build/tm_sources.c``), which then refuses to start.
``tables_sha256``
    the constant tables compiled into the binary (``tm_design.c``: parameters, initial states,
    limits, names, the tuning box, the design hash and the forced flag), serialised as
    :func:`tables_digest` does.  The binary recomputes it at start-up (``tm_seal.c``) and
    refuses to run when it differs from the value sealed at generation, or from the
    manifest's when the launcher passes ``--expect-tables``.

An edit of ``tm_design.c`` followed by ``make`` (the careless-user case the issue names) is
caught three times: by ``SHA256SUMS`` (compiled in), by the table hash, and by ``run``.
"""
from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from telemicro_contract.errors import InputError

__all__ = ["IntegrityError", "MANIFEST", "SUMS", "file_sha256", "design_inputs", "design_digest",
           "tables_digest", "write_sums", "verify_directory"]

MANIFEST = "manifest.json"
SUMS = "SHA256SUMS"


class IntegrityError(InputError):
    """A generated directory, its design or its binary is not what the gate sealed; the message
    names the file and the fix (exit 2 from the CLI)."""


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes, as 64 hex digits.

    Parameters
    ----------
    path : str or Path
        The file.
    """
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def design_inputs(design) -> dict[str, Path]:
    """The files a design is made of: ``{"design": TOML, "master": FILE, "slave": FILE}`` (the
    parameter entries only when ``[master]`` / ``[slave]`` reference a file).

    Parameters
    ----------
    design : telemicro_design.design.Design
        A design loaded from a file.
    """
    out = {"design": Path(design.path).resolve()}
    for part in ("master", "slave"):
        src = design.sources.get(part, "inline")
        if src != "inline":
            out[part] = Path(src).resolve()
    return out


def design_digest(design, forced: bool) -> tuple[str, dict]:
    """``design_sha256`` of the resolved design and the record of its inputs.

    The digest is the SHA-256 of the canonical JSON ``{"forced": bool, "inputs": {role: sha256}}``
    (keys sorted, no whitespace), so it changes with any byte of the TOML or of a referenced
    parameter file, and with ``--force``; it does not depend on where the files are.

    Parameters
    ----------
    design : telemicro_design.design.Design
        A design loaded from a file.
    forced : bool
        Whether the gate was overridden.

    Returns
    -------
    (str, dict)
        The digest and ``{role: {"path": str, "sha256": str}}``.
    """
    inputs = {role: {"path": str(p), "sha256": file_sha256(p)} for role, p in design_inputs(design).items()}
    canon = json.dumps({"forced": bool(forced), "inputs": {r: v["sha256"] for r, v in inputs.items()}},
                       sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest(), inputs


def _put_str(h, s: str) -> None:
    b = s.encode("utf-8")
    h.update(struct.pack("<Q", len(b)) + b)


def tables_digest(tables: Iterable[tuple[str, str, Sequence]]) -> str:
    """SHA-256 of the constant tables, serialised exactly as ``tm_seal.c`` does.

    Each table is ``(tag, kind, values)`` with kind ``"f64"`` (doubles, IEEE-754 little-endian),
    ``"i64"`` (integers, little-endian) or ``"str"`` (UTF-8 strings); it contributes its tag,
    the number of values (u64) and the values, strings each as u64 length + bytes.

    Parameters
    ----------
    tables : iterable of (str, str, sequence)
        The tables, in the order ``tm_design_seal`` reads them.
    """
    h = hashlib.sha256()
    for tag, kind, values in tables:
        values = list(values)
        _put_str(h, tag)
        h.update(struct.pack("<Q", len(values)))
        for v in values:
            if kind == "f64":
                h.update(struct.pack("<d", float(v)))
            elif kind == "i64":
                h.update(struct.pack("<q", int(v)))
            elif kind == "str":
                _put_str(h, str(v))
            else:  # pragma: no cover - a bug of the caller
                raise ValueError(f"table {tag}: unknown kind {kind!r}")
    return h.hexdigest()


def write_sums(directory: str | Path, files: Iterable[str | Path]) -> dict[str, str]:
    """Write ``SHA256SUMS`` (``sha256sum -c`` format) for ``files`` and return
    ``{relative path: sha256}``.

    Parameters
    ----------
    directory : str or Path
        The generated directory.
    files : iterable of str or Path
        Paths relative to ``directory``.
    """
    d = Path(directory)
    sums = {str(Path(f)): file_sha256(d / f) for f in sorted(str(Path(f)) for f in files)}
    (d / SUMS).write_text("".join(f"{h}  {rel}\n" for rel, h in sums.items()))
    return sums


def _differ(d: Path, files: Mapping[str, str]) -> list[str]:
    bad = []
    for rel, want in files.items():
        p = d / rel
        if not p.is_file():
            bad.append(f"{p}: missing")
        elif file_sha256(p) != want:
            bad.append(f"{p}: changed")
    return bad


def verify_directory(directory: str | Path, *, inputs: bool = True) -> dict:
    """Check a generated directory against its ``manifest.json``: every generated file, and
    (``inputs=True``) the design files it was generated from.

    Parameters
    ----------
    directory : str or Path
        A directory written by ``telemicro-runtime generate``.
    inputs : bool, optional
        Also check the design TOML and the parameter files it references.

    Returns
    -------
    dict
        The manifest.

    Raises
    ------
    IntegrityError
        Naming the first file that is missing or differs, and the fix.
    """
    d = Path(directory)
    try:
        man = json.loads((d / MANIFEST).read_text())
    except FileNotFoundError:
        raise IntegrityError(f"{d / MANIFEST}: missing; run `telemicro-runtime generate DESIGN.toml --out {d}`") from None
    except (ValueError, UnicodeDecodeError) as exc:
        raise IntegrityError(f"{d / MANIFEST}: not valid JSON ({exc}); regenerate {d}") from None
    files = man.get("files")
    if not isinstance(files, dict) or not files:
        raise IntegrityError(f"{d / MANIFEST}: no file hashes (generated by an older telemicro); regenerate {d}")
    bad = _differ(d, files)
    if bad:
        raise IntegrityError(f"{bad[0]} since generate (sha256 differs from {d / MANIFEST}"
                             + (f"; {len(bad) - 1} more file(s) differ" if len(bad) > 1 else "")
                             + "): generated files must not be edited; change the design and run "
                             f"`telemicro-runtime generate {man.get('design', 'DESIGN.toml')} --out {d}`")
    if inputs:
        for role, rec in (man.get("inputs") or {}).items():
            p = Path(rec["path"])
            if not p.is_file():
                raise IntegrityError(f"{p}: the {role} file {d} was generated from is missing; restore it or "
                                     "regenerate from the design you mean to run")
            if file_sha256(p) != rec["sha256"]:
                raise IntegrityError(f"{p}: the {role} file changed since {d} was generated (sha256 differs from "
                                     f"{d / MANIFEST}): the binary runs what the gate checked then; regenerate "
                                     f"(`telemicro-runtime generate {man.get('design', p)} --out {d}`) and build")
    return man
