"""Which parameters a fit moves, and how: the free columns in log scale.

``theta = log(p) = theta_ref + T s``: each decision variable ``s_j`` (a *column*) multiplies
one or several parameters by ``exp(s_j)``.  Three kinds of column:

* a single parameter (``M2``);
* an identifiable sum (``B2+sigma2``: B2 and sigma2 multiply the same q2dot in eqs. (5)-(6),
  only their sum acts), which moves both by one factor and keeps their split;
* the Stribeck ratio ``Fc/Fs`` of eq. (6): with Fc and Fs both free, the column ``Fs`` moves
  Fs *and* Fc (the shape of the Stribeck curve kept) and the column ``Fc/Fs`` moves Fc alone,
  so that the physical condition ``Fc <= Fs`` of eq. (6) is the bound ``Fc/Fs <= 1`` on one
  variable.

Log scale keeps every parameter positive (eq. (6): sigma0, Fc, Fs, v_st > 0; masses and
stiffnesses > 0); bounds are boxes on ``s``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

import numpy as np

from telemicro_contract.parameters import SLAVE_FORCE_SCALE  # only ratios identifiable unless one is held

from .parameters import SPECS, ParameterError, ParameterSet

__all__ = ["SLAVE_FORCE_SCALE", "DEFAULT_SPAN", "RATIO_MIN", "STRIBECK_GROUP", "Column", "ParameterLayout", "make_layout"]

#: Default log-bounds of a free parameter around its starting value: a factor of 1e6 either way.
DEFAULT_SPAN = 1e6

#: Smallest Stribeck ratio Fc/Fs a fit may reach (eq. (6) needs Fc > 0).
RATIO_MIN = 1e-3
#: The name of the Stribeck curve's columns (Fc/Fs, v_st) as one group in the structure decisions.
STRIBECK_GROUP = "Stribeck curve (Fc/Fs, v_st)"


@dataclass(frozen=True)
class Column:
    """One decision variable of a fit.

    Parameters
    ----------
    name : str
        ``"M2"``, a sum ``"B2+sigma2"`` or the ratio ``"Fc/Fs"``.
    moves : tuple of str
        The parameters multiplied by ``exp(s_j)``.
    """

    name: str
    moves: tuple[str, ...]

    @property
    def parameters(self) -> tuple[str, ...]:
        """The parameters whose values define the column (``("Fc", "Fs")`` for the ratio)."""
        return tuple(self.name.replace("/", "+").split("+"))

    @property
    def is_sum(self) -> bool:
        return "+" in self.name

    @property
    def is_ratio(self) -> bool:
        return "/" in self.name

    def value(self, p: Mapping[str, float]) -> float:
        """The column's quantity at ``p``: the parameter, the sum, or the ratio.

        Parameters
        ----------
        p : mapping
            Parameter values [SI units].
        """
        if self.is_ratio:
            a, b = self.name.split("/")
            return float(p[a]) / float(p[b])
        return float(sum(p[n] for n in self.parameters))


@dataclass(frozen=True)
class ParameterLayout:
    """Which parameters the fit moves, and how: ``theta = log(p) = theta_ref + T s``.

    Parameters
    ----------
    model : {"master", "slave"}
    reference : ParameterSet
        The starting values (free parameters) and the fixed values.
    columns : tuple of Column
        One entry per decision variable ``s_j``.
    lower, upper : numpy.ndarray
        Bounds on ``s`` (log of the factor relative to ``reference``).
    """

    model: str
    reference: ParameterSet
    columns: tuple[Column, ...]
    lower: np.ndarray
    upper: np.ndarray

    @property
    def names(self) -> list[str]:
        return self.reference.names

    @property
    def nf(self) -> int:
        return len(self.columns)

    @property
    def free(self) -> list[str]:
        """Parameters moved by some column, in the model's order."""
        moved = {n for c in self.columns for n in c.moves}
        return [n for n in self.names if n in moved]

    @property
    def fixed(self) -> list[str]:
        free = set(self.free)
        return [n for n in self.names if n not in free]

    @property
    def column_names(self) -> list[str]:
        return [c.name for c in self.columns]

    def column(self, name: str) -> Column | None:
        """The column called ``name`` (None when there is none).

        Parameters
        ----------
        name : str
            E.g. ``"Fc/Fs"``.
        """
        return next((c for c in self.columns if c.name == name), None)

    @property
    def T(self) -> np.ndarray:
        """0/1 matrix (n_theta x n_free): column j marks the parameters moved by ``s_j``."""
        T = np.zeros((len(self.names), self.nf))
        for j, col in enumerate(self.columns):
            for n in col.moves:
                T[self.names.index(n), j] = 1.0
        return T

    @property
    def theta_ref(self) -> np.ndarray:
        # a parameter may be 0 (B2, sigma1, sigma2 >= 0): keep the log finite; a signed coefficient
        # (K_quad) moves in log |p| with its sign kept (ParameterSet.signs)
        return np.log(np.maximum(np.abs(np.asarray(self.reference.vector())), 1e-300))

    def theta(self, s) -> np.ndarray:
        """Log-parameters at the log-factors ``s``.

        Parameters
        ----------
        s : array_like
            One log-factor per column.
        """
        return self.theta_ref + self.T @ np.asarray(s, float)

    def values(self, s) -> ParameterSet:
        """The parameter set at the log-factors ``s`` (fixed parameters exact).

        Parameters
        ----------
        s : array_like
            One log-factor per column.
        """
        v = np.asarray(self.reference.signs()) * np.exp(self.theta(s))
        ref = self.reference
        fixed = set(self.fixed)
        # fixed parameters keep their exact value (0 stays 0)
        vals = {n: (ref[n] if n in fixed else float(v[i])) for i, n in enumerate(self.names)}
        return ParameterSet(self.model, vals, "fit")

    def column_value(self, params: Mapping[str, float], j: int) -> float:
        """The quantity of column ``j`` at ``params`` (parameter, sum or ratio).

        Parameters
        ----------
        params : mapping
            Parameter values [SI units].
        j : int
            Column index.
        """
        return self.columns[j].value(params)

    def s_of(self, params: Mapping[str, float]) -> np.ndarray:
        """Log-factors ``s`` that reproduce ``params`` (for a sum column: its sum).

        Parameters
        ----------
        params : mapping
            Parameter values [SI units] (the fixed ones as in the reference).
        """
        return np.array([math.log(self.column_value(params, j) / self.column_value(self.reference, j))
                         for j in range(self.nf)])

    def restrict(self, hold: Iterable[str]) -> "ParameterLayout":
        """The same start with the parameters ``hold`` fixed at their reference value.

        A held parameter drops every column that moves it; holding ``Fc`` keeps ``Fs``
        moving alone (its bound then keeps Fs >= Fc), holding ``Fs`` keeps the ratio.

        Parameters
        ----------
        hold : iterable of str
            Parameter names.
        """
        hold = set(hold)
        return self._remade({n: self.reference[n] for n in hold}, [n for n in self.free if n not in hold],
                            self._bounds_in_units())

    def release(self, name: str, bound: tuple | None = None) -> "ParameterLayout":
        """The same start with the held parameter ``name`` free again (from its reference value), the
        other columns and their bounds as they are: the inverse of :meth:`restrict`.

        Parameters
        ----------
        name : str
            A held parameter.
        bound : (float, float), optional
            Its bounds [its unit] (default: the layout's default span around the reference).
        """
        box = self._bounds_in_units()
        if bound is not None:
            box[name] = bound
        free = set(self.free) | {name}
        return self._remade({n: self.reference[n] for n in self.fixed if n != name},
                            [n for n in self.names if n in free], box)

    def _remade(self, fix: dict, free: list, bounds: dict) -> "ParameterLayout":
        """A layout on the same reference with the same sums, ``free`` fitted and ``fix`` held; a ratio
        held before (Fs moving Fc, no Fc/Fs column) stays held."""
        fs = self.column("Fs")
        held_ratio = fs is not None and "Fc" in fs.moves and self.column("Fc/Fs") is None
        return make_layout(self.reference, fix, tie=[c.parameters for c in self.columns if c.is_sum],
                           bounds=bounds, free=free, hold_ratio=held_ratio)

    def rebase(self, params: ParameterSet) -> "ParameterLayout":
        """The same free set with ``params`` as the new reference (bounds move along).

        Parameters
        ----------
        params : ParameterSet
            The new reference.
        """
        s = self.s_of(params)
        return ParameterLayout(self.model, params, self.columns, self.lower - s, self.upper - s)

    def _bounds_in_units(self) -> dict:
        """The bounds of the single-parameter columns in the parameters' units (for restrict)."""
        out = {}
        for j, c in enumerate(self.columns):
            if not c.is_sum and not c.is_ratio:
                v = self.column_value(self.reference, j)
                out[c.name] = (v * math.exp(self.lower[j]), v * math.exp(self.upper[j]))
        return out


def make_layout(init: ParameterSet, fix: Mapping[str, float] | None = None,
                tie: Sequence[Sequence[str]] = (), bounds: Mapping[str, tuple] | None = None,
                free: Sequence[str] | None = None, span: float = DEFAULT_SPAN,
                hold_ratio: bool = False) -> ParameterLayout:
    """Build the :class:`ParameterLayout` of a fit.

    Parameters
    ----------
    init : ParameterSet
        Starting values.
    fix : mapping, optional
        ``name -> value`` held fixed [unit of the parameter].
    tie : sequence of sequences of str
        Groups of parameters moved by one common factor (a sum column).
    bounds : mapping, optional
        ``name -> (lower, upper)`` in the parameter's unit (None for no bound).
    free : sequence of str, optional
        Parameters to fit (default: every parameter that is not fixed).
    span : float
        Default bounds: ``init / span`` ... ``init * span``.
    hold_ratio : bool
        Slave: hold the Stribeck ratio Fc/Fs at its start value (Fs moves Fc along).

    Notes
    -----
    With ``Fc`` and ``Fs`` both free the columns are ``Fs`` (moving Fs and Fc) and ``Fc/Fs``
    bounded by ``RATIO_MIN <= Fc/Fs <= 1`` (eq. (6)).  With one of them held, the free one is
    bounded so that ``Fc <= Fs`` still holds.
    """
    fix = dict(fix or {})
    spec = init.spec
    for n in list(fix) + [m for g in tie for m in g] + list(bounds or {}) + list(free or []):
        if n not in spec:
            raise ParameterError(f"unknown {init.model} parameter {n!r}: expected one of {list(spec)}")
    ref = init.replace(**fix) if fix else init
    free = [n for n in (free if free is not None else ref.names) if n not in fix]
    columns, used = [], set()
    for group in tie:
        g = tuple(n for n in group if n in free)
        if len(g) == len(group) and not (set(g) & used):
            columns.append(Column("+".join(g), g))
            used |= set(g)
    # eq. (6) per bristle element: with Fc_i and Fs_i free, Fs_i moves both and Fc_i/Fs_i <= 1 alone
    fc_of = {e[3]: e[2] for e in init.structure.element_names} if init.model == "slave" else {}
    fs_of = {fc: fs for fs, fc in fc_of.items()}
    for n in ref.names:
        if n not in free or n in used:
            continue
        if n in fc_of and fc_of[n] in free:
            columns.append(Column(n, (n, fc_of[n])))
        elif n in fs_of and fs_of[n] in free:
            if not hold_ratio:
                columns.append(Column(f"{n}/{fs_of[n]}", (n,)))
        else:
            columns.append(Column(n, (n,)))
    order = {n: i for i, n in enumerate(ref.names)}
    columns.sort(key=lambda c: order[c.parameters[0]])
    for c in columns:
        signed = len(c.moves) == 1 and ref.spec[c.moves[0]].bound == "finite"
        if c.value(ref) == 0.0 or (c.value(ref) < 0.0 and not signed):
            raise ParameterError(
                f"parameter {c.name} starts at 0: a log-scale fit cannot move it; "
                f"give a positive starting value (--init) or fix it (--fix {c.parameters[0]}=0)")
    lo = np.full(len(columns), -math.log(span))
    hi = np.full(len(columns), math.log(span))
    for j, c in enumerate(columns):
        v = c.value(ref)
        for n in c.parameters if not c.is_ratio else ():
            if bounds and n in bounds:
                b_lo, b_hi = bounds[n]
                if ref[n] < 0:  # a signed coefficient: its bounds are not log-scale
                    continue
                if b_lo is not None:
                    lo[j] = max(lo[j], math.log(max(b_lo, 1e-300) / ref[n]))
                if b_hi is not None:
                    hi[j] = min(hi[j], math.log(b_hi / ref[n]))
        if c.is_ratio:  # RATIO_MIN <= Fc/Fs <= 1, eq. (6)
            lo[j], hi[j] = math.log(RATIO_MIN / v), min(math.log(1.0 / v), hi[j])
        elif c.name in fc_of and fc_of[c.name] not in c.moves:  # Fc held: Fs >= Fc
            lo[j] = max(lo[j], math.log(ref[fc_of[c.name]] / v))
        elif c.name in fs_of:  # Fs held: Fc <= Fs
            hi[j] = min(hi[j], math.log(ref[fs_of[c.name]] / v))
        if lo[j] > 1e-12 or hi[j] < -1e-12:
            what = ("Fc > Fs breaks eq. (6): start with Fc <= Fs" if c.is_ratio or c.name in fc_of or c.name in fs_of
                    else "move the start (--init) or widen the bounds")
            raise ParameterError(f"starting value of {c.name} = {v:.6g} lies outside its bounds: {what}")
    return ParameterLayout(init.model, ref, tuple(columns), lo, hi)
