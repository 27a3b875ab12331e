"""Reading experiment files as they come from a logger or from MATLAB: named columns and metadata.

The readers return ``(columns, metadata)`` in the file's own names and units; mapping the names
to ours and the units to SI (the sidecar's ``"columns"`` / ``"units"``,
:func:`telemicro_contract.formats.resolve_columns`) and validating the record is
:mod:`telemicro_id.experiments`' job.

* CSV: a header row and numbers, comma-separated (a UTF-8 byte-order mark is fine).  The body is
  parsed from disk by :func:`numpy.loadtxt` in one call; only when that fails is the file read
  again as text, row by row, to name the row, the column and the cell.  A last row cut by a writer that stopped
  mid-row (no end of line, fewer fields) is dropped with a warning; so is any last row without an end
  of line in a file whose writer ends every row (``rows_ended``: the C loop's log), however many
  fields it has.
* MATLAB ``.mat``: variables named like the columns (``time``, ``voltage``, ``position`` ...,
  ``kind``, ``sample_time``), or one struct holding them (``save x.mat exp``), or iddata-style
  ``y``, ``u``, ``Ts`` (also as ``OutputData``, ``InputData``, ``Tstart``, ``TimeUnit``,
  ``OutputUnit``, ``InputUnit`` from ``struct(data)``); v4-v7 files through
  :func:`scipy.io.loadmat`, v7.3 (HDF5) through h5py.
"""
from __future__ import annotations

import csv
import io
import warnings
from pathlib import Path

import numpy as np

from telemicro_contract.formats import ANGLE, POSITION, SIDECAR_UNITS, TIME, UNITS, VOLTAGE
from telemicro_contract.io import read_text

__all__ = ["read_csv", "read_mat", "IDDATA_TIME_UNITS"]

#: iddata's ``TimeUnit`` names -> our time units.
IDDATA_TIME_UNITS = {"seconds": "s", "milliseconds": "ms", "microseconds": "us"}


def _err(error: type, path, msg: str):
    return error(f"{path}: {msg}")


# ---------------------------------------------------------------------------------------- CSV

def read_csv(path: str | Path, error: type, *, rows_ended: bool = False) -> dict[str, np.ndarray]:
    """The columns of a CSV file with a header row, by the header's names.

    The usual file (UTF-8, every row ended) is parsed straight from disk by one
    :func:`numpy.loadtxt` call; anything else -- a bad cell, a cut last row, another encoding --
    goes through the text, row by row, to name the problem.

    Parameters
    ----------
    path : str or Path
        The file.
    error : type
        The :class:`~telemicro_contract.errors.InputError` subclass to raise.
    rows_ended : bool
        The file's writer ends every row (the C loop's log, whose sidecar names
        :data:`~telemicro_contract.formats.LOG_SOURCE`): a last row without an end of line was cut
        and is dropped even when it has all its fields (a value cut inside its digits is still a
        number).  Otherwise such a row is kept when it is complete (a hand-written file).

    Returns
    -------
    dict
        ``{name: samples}`` in file order.
    """
    path = Path(path)
    try:
        with open(path, "rb") as f:
            first = f.readline()
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 1))
            ended = f.read(1) == b"\n"
        header = _header(path, first.decode("utf-8-sig"), error)
    except (OSError, UnicodeDecodeError):
        header, ended = None, False  # the text path names the problem
    if header is not None and ended and size > len(first):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # loadtxt warns on an input without data
                data = np.loadtxt(path, delimiter=",", skiprows=1, encoding="utf-8-sig", comments=None,
                                  quotechar='"', ndmin=2)
            if data.shape[1] == len(header):
                return {h: data[:, j] for j, h in enumerate(header)}
        except (ValueError, UserWarning, UnicodeDecodeError):
            pass
    return _read_csv_text(path, error, rows_ended)


def _header(path: Path, line: str, error: type) -> list[str] | None:
    if not line.strip():
        return None
    try:
        header = [h.strip() for h in next(csv.reader([line]))]
    except csv.Error as exc:
        raise _err(error, path, f"row 1: not a CSV header ({exc}): expected names separated by commas") from None
    if len(set(header)) != len(header):
        raise _err(error, path, f"duplicate column names in header {header}")
    return header


def _read_csv_text(path: Path, error: type, rows_ended: bool) -> dict[str, np.ndarray]:
    """The slow path: the whole text, a cut last row dropped, every bad cell named."""
    text = read_text(path, error, "CSV file")
    if not text.strip():
        raise _err(error, path, "file is empty: expected a header row 'time,voltage,...' and samples")
    first, _, body = text.partition("\n")
    header = _header(path, first, error)
    body = _drop_cut_row(path, body, len(header), rows_ended)
    if not body.strip():
        raise _err(error, path, f"no samples after the header row {header}")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            data = np.loadtxt(io.StringIO(body), delimiter=",", comments=None, quotechar='"', ndmin=2)
    except (ValueError, UserWarning):
        _diagnose(path, body, header, error)  # raises, naming row and column
        raise  # pragma: no cover - _diagnose always raises when loadtxt refuses
    if data.shape[1] != len(header):
        raise _err(error, path, f"row 2 has {data.shape[1]} fields, the header has {len(header)}")
    return {h: data[:, j] for j, h in enumerate(header)}


def _drop_cut_row(path: Path, body: str, width: int, rows_ended: bool) -> str:
    """``body`` without a last row that a writer stopped in the middle of (no end of line)."""
    if not body or body.endswith("\n"):
        return body
    head, _, last = body.rpartition("\n")
    cells = last.split(",")
    try:
        [float(c) for c in cells]
        complete = len(cells) == width
    except ValueError:
        complete = False
    if (complete and not rows_ended) or not last.strip():
        return body
    rows = head.count("\n") + (2 if head else 1) + 1
    why = "its writer ends every row" if complete else f"{len(cells)} of {width} fields"
    warnings.warn(f"{path}: the last row ({rows}) is cut ({why}, no end of line): dropped", stacklevel=4)
    return head + "\n" if head else ""


def _diagnose(path: Path, body: str, header: list, error: type) -> None:
    """Find the first bad row of a body :func:`numpy.loadtxt` refused and raise naming it."""
    reader = csv.reader(body.splitlines())
    try:
        for row in reader:
            line = reader.line_num + 1
            if not any(c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise _err(error, path, f"row {line} has {len(row)} fields, the header has {len(header)}")
            for j, cell in enumerate(row):
                try:
                    float(cell)
                except ValueError:
                    raise _err(error, path, f"row {line}, column '{header[j]}': {cell!r} is not a number") from None
    except csv.Error as exc:  # e.g. a field over csv.field_size_limit() (128 kB): not a number
        raise _err(error, path, f"row {reader.line_num + 1}: not CSV the loader reads ({exc}): expected numbers "
                                "separated by commas") from None
    raise _err(error, path, "not CSV the loader reads: expected numbers separated by commas after the header")


# ---------------------------------------------------------------------------------------- MATLAB

def read_mat(path: str | Path, error: type) -> tuple[dict[str, np.ndarray], dict]:
    """The sample vectors and the scalar/string metadata of a MATLAB ``.mat`` file.

    Parameters
    ----------
    path : str or Path
        The file (v4-v7 or v7.3).
    error : type
        The :class:`~telemicro_contract.errors.InputError` subclass to raise.

    Returns
    -------
    tuple of (dict, dict)
        ``({name: samples}, {key: value})``; iddata-style ``y``/``u``/``Ts`` come back as the
        columns ``time``, ``voltage`` and ``y`` (the measurement, named by the caller from the
        kind) with their units in the metadata's ``"units"``.
    """
    path = Path(path)
    raw = _read_hdf5_mat(path, error) if _is_hdf5(path) else _read_v5_mat(path, error)
    raw = _unwrap_struct(path, raw, error)
    if _is_iddata(raw):
        return _from_iddata(path, raw, error)
    cols, meta = {}, {}
    for key, val in raw.items():
        if isinstance(val, (str, dict)) or np.ndim(val) == 0:
            meta[key] = val if isinstance(val, (str, dict)) else float(val)
        else:
            cols[key] = _vector(path, key, val, error)
    if not cols:
        raise _err(error, path, "file is empty: no sample vectors 'time', 'voltage', ... found")
    return cols, meta


_HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"


def _is_hdf5(path: Path) -> bool:
    """A v7.3 MAT file is HDF5 with a 512-byte MATLAB header in front (the signature at 0 or 512)."""
    with open(path, "rb") as f:
        head = f.read(520)
    return head[:8] == _HDF5_SIGNATURE or head[512:520] == _HDF5_SIGNATURE


def _read_v5_mat(path: Path, error: type) -> dict:
    from scipy.io import loadmat

    try:
        raw = loadmat(path, squeeze_me=True, struct_as_record=False, chars_as_strings=True)
    except Exception as exc:  # scipy raises several types for corrupt files
        raise _err(error, path, f"cannot read as a MATLAB .mat file: {exc}") from None
    return {k: _plain(path, k, v, error) for k, v in raw.items() if not k.startswith("__")}


def _plain(path: Path, name: str, val, error: type):
    """A scipy.io value as str, float, ndarray, dict (struct) or list (cell)."""
    from scipy.io.matlab import mat_struct

    if isinstance(val, mat_struct):
        return {f: _plain(path, f"{name}.{f}", getattr(val, f), error) for f in val._fieldnames}
    if isinstance(val, str):
        return val
    if isinstance(val, np.ndarray):
        if val.dtype.kind in "US":
            return str(val) if val.ndim == 0 else [str(v) for v in val.ravel()]
        if val.dtype == object:
            return [_plain(path, f"{name}{{{i + 1}}}", v, error) for i, v in enumerate(val.ravel())]
        if val.dtype.kind in "biuf":
            return val
    elif isinstance(val, (int, float, np.number, bool)):
        return val
    raise _err(error, path, f"variable '{name}' is a MATLAB {type(val).__name__} this reader cannot use: "
                            "save numbers, strings and structs (an iddata object: y = data.y; u = data.u; "
                            "Ts = data.Ts; save FILE.mat y u Ts)")


def _read_hdf5_mat(path: Path, error: type) -> dict:
    try:
        import h5py
    except ImportError:  # pragma: no cover - h5py is a dependency
        raise _err(error, path, "a MATLAB v7.3 (HDF5) file needs h5py: pip install h5py") from None
    try:
        with h5py.File(path, "r") as f:
            return {k: _h5_value(path, k, f[k], f, error) for k in f if not k.startswith("#")}
    except OSError as exc:
        raise _err(error, path, f"cannot read as a MATLAB v7.3 (HDF5) .mat file: {exc}") from None


_H5_NUMERIC = {"double", "single", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
               "uint64", "logical"}


def _h5_value(path: Path, name: str, node, root, error: type):
    """One MATLAB v7.3 variable (a dataset or a struct group) as str, float, ndarray, dict or list."""
    import h5py

    cls = node.attrs.get("MATLAB_class", b"")
    cls = cls.decode() if isinstance(cls, bytes) else str(cls)
    if isinstance(node, h5py.Group):
        if cls not in ("struct", ""):
            raise _err(error, path, f"variable '{name}' is a MATLAB {cls} object this reader cannot use: "
                                    "save its fields as numbers, strings or a struct")
        return {k: _h5_value(path, f"{name}.{k}", node[k], root, error) for k in node}
    if node.attrs.get("MATLAB_empty", 0):
        return "" if cls == "char" else np.zeros(0)
    data = node[()]
    if cls == "char":
        return "".join(chr(c) for c in np.asarray(data).T.ravel())
    if cls == "cell":
        return [_h5_value(path, f"{name}{{{i + 1}}}", root[ref], root, error)
                for i, ref in enumerate(np.asarray(data).T.ravel())]
    if cls in _H5_NUMERIC:
        arr = np.asarray(data).T  # MATLAB is column-major: HDF5 holds the transpose
        arr = np.squeeze(arr)
        return arr if arr.ndim else arr.item()
    raise _err(error, path, f"variable '{name}' is a MATLAB {cls or 'unknown'} this reader cannot use: "
                            "save numbers, strings and structs")


def _unwrap_struct(path: Path, raw: dict, error: type) -> dict:
    """A file holding one struct (``save x.mat exp``) -> its fields."""
    structs = [k for k, v in raw.items() if isinstance(v, dict)]
    vectors = [k for k, v in raw.items() if not isinstance(v, (str, dict)) and np.ndim(v) > 0]
    if vectors or not structs:
        return raw
    if len(structs) > 1:
        raise _err(error, path, f"holds several structs {structs} and no sample vectors: save one experiment "
                                "per file (one struct, or its fields as variables)")
    inner = raw[structs[0]]
    return {**{k: v for k, v in raw.items() if k != structs[0]}, **inner}


def _vector(path: Path, name: str, val, error: type) -> np.ndarray:
    arr = np.asarray(val)
    if arr.dtype.kind not in "biuf":
        raise _err(error, path, f"variable '{name}' is not numeric ({arr.dtype}): save sample vectors as numbers")
    if arr.ndim > 1 and sorted(arr.shape)[-2] > 1:
        raise _err(error, path, f"variable '{name}' is a {'x'.join(map(str, arr.shape))} matrix: save each "
                                "signal as its own vector (one column per signal)")
    return arr.astype(float).ravel()


def _pick(raw: dict, *names):
    low = {k.lower(): k for k in raw}
    for n in names:
        if n.lower() in low:
            return raw[low[n.lower()]]
    return None


def _is_iddata(raw: dict) -> bool:
    return TIME not in raw and _pick(raw, "y", "OutputData") is not None and _pick(raw, "u", "InputData") is not None


def _unit_text(val) -> str | None:
    if isinstance(val, list):
        val = val[0] if len(val) == 1 else None
    return val.strip() if isinstance(val, str) and val.strip() else None


def _from_iddata(path: Path, raw: dict, error: type) -> tuple[dict, dict]:
    """iddata-style ``y, u, Ts`` (+ ``Tstart``, ``TimeUnit``, ``OutputUnit``, ``InputUnit``)."""
    y = _vector(path, "y", _pick(raw, "y", "OutputData"), error)
    u = _vector(path, "u", _pick(raw, "u", "InputData"), error)
    if len(y) != len(u):
        raise _err(error, path, f"iddata-style y has {len(y)} samples, u has {len(u)}: give one output and one "
                                "input of the same length")
    Ts = _pick(raw, "Ts")
    if Ts is None or np.ndim(Ts) != 0:
        raise _err(error, path, "iddata-style y, u without a scalar Ts: save the sample time as Ts "
                                "(in the iddata's TimeUnit, seconds by default)")
    t0 = _pick(raw, "Tstart")
    t0 = 0.0 if t0 is None or np.ndim(t0) != 0 else float(t0)
    meta = {k: v for k, v in raw.items() if isinstance(v, (str, dict)) or np.ndim(v) == 0}
    for k in ("y", "u", "Ts", "Tstart", "OutputData", "InputData", "TimeUnit", "OutputUnit", "InputUnit"):
        meta.pop(next((m for m in meta if m.lower() == k.lower()), k), None)
    units = dict(meta.get(SIDECAR_UNITS) or {})
    time_unit = _unit_text(_pick(raw, "TimeUnit")) or "seconds"
    if time_unit not in IDDATA_TIME_UNITS:
        raise _err(error, path, f"iddata TimeUnit '{time_unit}': use one of {sorted(IDDATA_TIME_UNITS)}")
    to_s = UNITS["time"][IDDATA_TIME_UNITS[time_unit]]
    out_unit, in_unit = _unit_text(_pick(raw, "OutputUnit")), _unit_text(_pick(raw, "InputUnit"))
    if out_unit:
        units.setdefault("y", out_unit)
        if "kind" not in meta:  # the output's unit says which model it is
            if out_unit in UNITS["position"]:
                meta["iddata_kind"] = "slave_response"
            elif out_unit in UNITS["angle"]:
                meta["iddata_kind"] = "master_response"
    if in_unit:
        units.setdefault(VOLTAGE, in_unit)
    if units:
        meta[SIDECAR_UNITS] = units
    meta["sample_time"] = float(Ts) * to_s  # sample_time is in seconds; Ts in the iddata's TimeUnit
    meta["iddata"] = True
    return {TIME: (t0 + float(Ts) * np.arange(len(y))) * to_s, VOLTAGE: u, "y": y}, meta


#: What an iddata output becomes, by model.
IDDATA_MEASUREMENT = {"master": ANGLE, "slave": POSITION}
