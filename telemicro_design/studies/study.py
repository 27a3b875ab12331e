"""Study files: a base design, fixed changes and the axes of a sweep (docs/studies.md).

::

    [study]
    design = "../designs/corrected_table_iv.toml"   # the base design, relative to this file
    method = "grid"            # grid | lhs (Latin hypercube) | monte_carlo
    samples = 32               # points of lhs / monte_carlo (grid: the product of the axes)
    seed = 0                   # lhs / monte_carlo draws
    simulate = true            # run the design's [scenario] at every point (false: the gate only)
    timeout = 300              # seconds one point may take (optional)

    [set]                      # fixed changes of the base design, dotted keys
    "scenario.duration" = 3.0

    [[axis]]                   # one table per axis
    key = "controller.Kp"      # any dotted design key (telemicro_design.studies.keys.DESIGN_KEYS)
    values = [2e6, 5e6, 1e7]   # grid: the values ...
    # min = 1e6, max = 1e7, num = 5, scale = "log"   # ... or a range (num: grid only)
    # relative = true          # min/max/values are factors of the base design's value
    # median = 1.0, spread = 0.3   # monte_carlo only: log-normal, median * exp(spread * N(0, 1))

Every point is validated by the design loader's own validator before anything runs: a value
the design file could not hold is refused with the study file, the axis key, the value and the
loader's reason.
"""
from __future__ import annotations

import hashlib
import itertools
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import numpy as np
from scipy.stats import qmc

from telemicro_contract.errors import InputError
from telemicro_contract.io import read_text
from telemicro_contract.values import check_number

from ..design import Design, DesignError, design_to_dict, load_design
from .keys import key_value, resolve_key, with_values

__all__ = ["StudyError", "METHODS", "Axis", "Study", "load_study", "study_from_dict"]

METHODS = ("grid", "lhs", "monte_carlo")
_STUDY_KEYS = ("design", "method", "samples", "seed", "simulate", "timeout")
_AXIS_KEYS = ("key", "values", "min", "max", "num", "scale", "relative", "median", "spread")
_TOP = ("study", "set", "axis")


class StudyError(InputError):
    """A study file is not acceptable; the message names the file, the key and the fix."""


@dataclass(frozen=True)
class Axis:
    """One axis of a study.

    Attributes
    ----------
    key : str
        Dotted design key.
    values : tuple or None
        Explicit values (grid).
    low, high : float or None
        Range (in the key's unit, or factors when ``relative``).
    num : int or None
        Grid points over the range.
    scale : {"linear", "log"}
        Spacing of the range.
    relative : bool
        Values are factors of the base design's value.
    median, spread : float or None
        Log-normal draws (monte_carlo): median * exp(spread * N(0, 1)).
    base : object
        The base design's value of ``key``.
    """

    key: str
    values: tuple | None = None
    low: float | None = None
    high: float | None = None
    num: int | None = None
    scale: str = "linear"
    relative: bool = False
    median: float | None = None
    spread: float | None = None
    base: object = None

    def grid(self) -> list:
        """The grid values (explicit values, or ``num`` points over the range)."""
        if self.values is not None:
            raw = list(self.values)
        elif self.scale == "log":
            raw = list(np.geomspace(self.low, self.high, self.num))
        else:
            raw = list(np.linspace(self.low, self.high, self.num))
        return [self.actual(v) for v in raw]

    def from_unit(self, u: float) -> float:
        """The axis value at u in [0, 1) of the range (Latin hypercube and uniform draws).

        Parameters
        ----------
        u : float
            Position in the range, 0 = min, 1 = max (in the axis' scale).
        """
        if self.scale == "log":
            v = math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            v = self.low + u * (self.high - self.low)
        return self.actual(v)

    def actual(self, v):
        """A drawn or listed number as the design value (times the base value when relative).

        Parameters
        ----------
        v : float or bool
            The number [unit of the key; a factor [-] when ``relative``].
        """
        if isinstance(v, bool):
            return v
        v = float(v)
        return v * float(self.base) if self.relative else v


@dataclass(frozen=True)
class Study:
    """A validated study: the base design (with ``[set]`` applied), its axes and every point.

    Attributes
    ----------
    path : Path or None
    design : Design
        The base design after ``[set]``.
    design_path : Path
    method : str
    axes : tuple of Axis
    fixed : dict
        ``[set]``: ``{dotted key: value}``.
    samples, seed : int
    simulate : bool
    timeout : float or None
        Seconds one point may take [s] (None: no limit).
    points : list of dict
        ``{axis key: value}`` per point, in point order.
    designs : list of Design
        The validated design of every point.
    raw : dict
        The parsed file (for provenance).
    """

    path: Path | None
    design: Design
    design_path: Path | None
    method: str
    axes: tuple
    fixed: dict
    samples: int
    seed: int
    simulate: bool
    timeout: float | None
    points: list = field(repr=False)
    designs: list = field(repr=False)
    raw: dict = field(repr=False)

    @property
    def keys(self) -> list:
        """The axis keys, in file order."""
        return [a.key for a in self.axes]

    def fingerprint(self) -> str:
        """sha256 of what decides the results: the study table, the base design, the points."""
        blob = json.dumps({"study": self.raw, "design": design_to_dict(self.design),
                           "points": [[repr(p[k]) for k in self.keys] for p in self.points]},
                          sort_keys=True, default=repr)
        return hashlib.sha256(blob.encode()).hexdigest()


def _table(data, key, src, required=False) -> dict:
    if key not in data:
        if required:
            raise StudyError(f"{src}: missing section [{key}]")
        return {}
    t = data[key]
    if not isinstance(t, Mapping):
        raise StudyError(f"{src}: '{key}' must be a section [{key}]")
    return dict(t)


def _unknown(table, allowed, where) -> None:
    bad = [k for k in table if k not in allowed]
    if bad:
        raise StudyError(f"{where} key {bad[0]!r} is unknown: allowed keys are {list(allowed)}")


def _design_value(design: Design, values: Mapping, where: str) -> Design:
    try:
        return with_values(design, values)
    except DesignError as exc:
        raise StudyError(f"{where}: {exc}") from None


def _axis(table, i: int, src: str, method: str, base: Design) -> Axis:
    where = f"{src}: [[axis]] {i + 1}"
    if not isinstance(table, Mapping):
        raise StudyError(f"{where} must be a table with key = \"SECTION.KEY\"")
    _unknown(table, _AXIS_KEYS, where)
    if "key" not in table or not isinstance(table["key"], str):
        raise StudyError(f"{where}: give key = \"SECTION.KEY\" (e.g. \"controller.Kp\")")
    key = resolve_key(table["key"], where, StudyError)
    where = f"{src}: axis '{key}'"
    scale = table.get("scale", "linear")
    if scale not in ("linear", "log"):
        raise StudyError(f"{where}: scale must be \"linear\" or \"log\", got {scale!r}")
    relative = table.get("relative", False)
    if not isinstance(relative, bool):
        raise StudyError(f"{where}: relative must be true or false, got {relative!r}")
    try:
        base_value = key_value(base, key)
    except DesignError as exc:
        raise StudyError(f"{where}: {exc}: set it in the base design or in [set]") from None
    if relative and (isinstance(base_value, bool) or not isinstance(base_value, (int, float))):
        raise StudyError(f"{where}: relative = true needs a numeric key")
    kw = dict(key=key, scale=scale, relative=relative, base=base_value)
    if "values" in table:
        if method != "grid":
            raise StudyError(f"{where}: values = [...] is for method = \"grid\"; give min and max for {method}")
        vals = table["values"]
        if not isinstance(vals, list) or not vals:
            raise StudyError(f"{where}: values is empty: give at least one value, e.g. values = [{base_value!r}]")
        for v in vals:
            if not isinstance(v, (bool, int, float)):
                raise StudyError(f"{where}: values must be numbers (or true/false), got {v!r}")
        extra = [k for k in ("min", "max", "num", "median", "spread") if k in table]
        if extra:
            raise StudyError(f"{where}: give either values or min/max, not {extra[0]} as well")
        return Axis(values=tuple(vals), **kw)
    if "median" in table or "spread" in table:
        if method != "monte_carlo":
            raise StudyError(f"{where}: median/spread (log-normal draws) are for method = \"monte_carlo\"")
        med = check_number(table.get("median", 1.0 if relative else base_value), "positive",
                           f"{where}: median", error=StudyError)
        spread = check_number(table.get("spread"), "positive", f"{where}: spread",
                              "standard deviation of log(value)", error=StudyError)
        if "min" in table or "max" in table:
            raise StudyError(f"{where}: give either median/spread or min/max")
        return Axis(median=med, spread=spread, **kw)
    for k in ("min", "max"):
        if k not in table:
            raise StudyError(f"{where}: give values = [...] (grid) or min and max (missing {k})")
    lo = check_number(table["min"], "finite", f"{where}: min", error=StudyError)
    hi = check_number(table["max"], "finite", f"{where}: max", error=StudyError)
    if not lo <= hi:
        raise StudyError(f"{where}: min = {lo:g} must not exceed max = {hi:g}")
    if scale == "log" and lo <= 0:
        raise StudyError(f"{where}: scale = \"log\" needs min > 0, got {lo:g}")
    num = None
    if method == "grid":
        if "num" not in table:
            raise StudyError(f"{where}: a grid over min..max needs num = N points")
        num = check_number(table["num"], "count", f"{where}: num", error=StudyError)
    elif "num" in table:
        raise StudyError(f"{where}: num is for method = \"grid\"; {method} draws [study] samples points")
    return Axis(low=lo, high=hi, num=num, **kw)


def _points(axes: tuple, method: str, samples: int, seed: int) -> list:
    keys = [a.key for a in axes]
    if method == "grid":
        return [dict(zip(keys, combo)) for combo in itertools.product(*(a.grid() for a in axes))]
    if method == "lhs":
        u = qmc.LatinHypercube(d=len(axes), seed=seed).random(samples)
    else:
        u = np.random.default_rng(seed).random((samples, len(axes)))
    rng = np.random.default_rng([seed, 1])
    normal = rng.standard_normal((samples, len(axes)))
    pts = []
    for i in range(samples):
        p = {}
        for j, a in enumerate(axes):
            if a.spread is not None:
                p[a.key] = a.actual(a.median * math.exp(a.spread * normal[i, j]))
            else:
                p[a.key] = a.from_unit(float(u[i, j]))
        pts.append(p)
    return pts


def study_from_dict(data: Mapping, source: str = "<study>", base_dir: Path | None = None) -> Study:
    """Validate a parsed study table (layout in the module docstring).

    Parameters
    ----------
    data : mapping
        Parsed TOML.
    source : str
        The file name, for messages.
    base_dir : Path, optional
        Directory the ``design`` path is relative to.

    Returns
    -------
    Study

    Raises
    ------
    StudyError
        Naming the file, the section or axis, the key and the fix.
    """
    _unknown(data, _TOP, f"{source}: top level")
    st = _table(data, "study", source, required=True)
    _unknown(st, _STUDY_KEYS, f"{source}: [study]")
    if not isinstance(st.get("design"), str):
        raise StudyError(f"{source}: [study] key 'design' is missing: give design = \"DESIGN.toml\" (relative "
                         "to the study file)")
    dpath = Path(st["design"])
    if not dpath.is_absolute() and base_dir is not None:
        dpath = base_dir / dpath
    try:
        design = load_design(dpath)
    except DesignError as exc:
        raise StudyError(f"{source}: [study] key 'design': {exc}") from None
    method = st.get("method", "grid")
    if method not in METHODS:
        raise StudyError(f"{source}: [study] key 'method' = {method!r} is unknown: choose one of {list(METHODS)}")
    if method == "grid":
        if "samples" in st:
            raise StudyError(f"{source}: [study] key 'samples' is for lhs / monte_carlo; a grid has the "
                             "product of its axes")
        samples = 0
    else:
        if "samples" not in st:
            raise StudyError(f"{source}: [study] key 'samples' is missing: method = {method!r} needs the "
                             "number of points")
        samples = check_number(st["samples"], "count", f"{source}: [study] key 'samples'", error=StudyError)
    seed = st.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise StudyError(f"{source}: [study] key 'seed' must be an integer >= 0, got {seed!r}")
    simulate = st.get("simulate", True)
    if not isinstance(simulate, bool):
        raise StudyError(f"{source}: [study] key 'simulate' must be true or false, got {simulate!r}")
    timeout = None
    if "timeout" in st:
        timeout = check_number(st["timeout"], "positive", f"{source}: [study] key 'timeout'",
                               "seconds one point may take", "s", StudyError)

    fixed_raw = _table(data, "set", source)
    fixed = {resolve_key(k, f"{source}: [set]", StudyError): v for k, v in fixed_raw.items()}
    design = _design_value(design, fixed, f"{source}: [set]")

    axes_raw = data.get("axis")
    if not isinstance(axes_raw, list) or not axes_raw:
        raise StudyError(f"{source}: no axes: add at least one [[axis]] table with key = \"SECTION.KEY\"")
    axes = tuple(_axis(t, i, source, method, design) for i, t in enumerate(axes_raw))
    keys = [a.key for a in axes]
    dup = [k for k in keys if keys.count(k) > 1]
    if dup:
        raise StudyError(f"{source}: axis '{dup[0]}' is given twice: keep one [[axis]] per key")
    clash = [k for k in keys if k in fixed]
    if clash:
        raise StudyError(f"{source}: axis '{clash[0]}' is also in [set]: remove it from one of them")

    # every single value first (the message names the axis), then every point (cross-key rules)
    for a in axes:
        vals = a.grid() if method == "grid" else (
            [a.actual(a.median)] if a.spread is not None else [a.from_unit(0.0), a.from_unit(1.0)])
        for v in vals:
            _design_value(design, {a.key: v}, f"{source}: axis '{a.key}' value {v!r}")
    points = _points(axes, method, samples, seed)
    designs = []
    for i, p in enumerate(points):
        where = f"{source}: point {i} (" + ", ".join(f"{k} = {v!r}" for k, v in p.items()) + ")"
        designs.append(_design_value(design, p, where))
    return Study(path=None, design=design, design_path=dpath, method=method, axes=axes, fixed=fixed,
                 samples=samples, seed=seed, simulate=simulate, timeout=timeout, points=points,
                 designs=designs, raw=json.loads(json.dumps(dict(data), default=str)))


def load_study(path: str | Path) -> Study:
    """Load and validate a study TOML file (layout in the module docstring).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    Study

    Raises
    ------
    StudyError
        When the file is missing, not TOML, or any key or value is not acceptable.
    """
    path = Path(path)
    if not path.is_file():
        raise StudyError(f"study file {path} does not exist")
    try:
        data = tomllib.loads(read_text(path, StudyError, "TOML file"))
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    study = study_from_dict(data, str(path), path.parent)
    return Study(**{**study.__dict__, "path": path})
