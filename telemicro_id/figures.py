"""What every telemicro figure shares: SI-prefixed axis units (µm, not um), legends outside the
data, and figures made without pyplot.

Plot functions build a :class:`matplotlib.figure.Figure` directly and return it: they never
select a backend or touch pyplot's global figure list, so a notebook keeps showing figures inline
and a script decides where they go (:func:`save_figure`).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["new_figure", "si_scale", "legend_outside", "save_figure"]

_PREFIX = {-9: "n", -6: "µ", -3: "m", 0: ""}


def new_figure(nrows: int = 1, ncols: int = 1, figsize=(8, 3.5), **kw):
    """A pyplot-free figure and its axes (``Figure.subplots``; ``squeeze`` as in matplotlib).

    Parameters
    ----------
    nrows, ncols : int
        Grid of axes.
    figsize : tuple
        Size [inch].
    **kw
        Passed to :meth:`matplotlib.figure.Figure.subplots`.

    Returns
    -------
    tuple of (Figure, Axes or array of Axes)
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    return fig, fig.subplots(nrows, ncols, **kw)


def si_scale(values, unit: str) -> tuple[float, str]:
    """``(factor, unit)`` that shows ``values`` [SI ``unit``] with an SI prefix: 2e-5 m -> (1e6, "µm").

    Parameters
    ----------
    values : array_like
        The data [``unit``].
    unit : str
        SI unit (``"m"``, ``"s"``, ``"N"``, ``"V"`` ...).

    Returns
    -------
    tuple of (float, str)
        Multiply the data by the factor and label the axis with the prefixed unit.
    """
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    peak = float(np.max(np.abs(v))) if v.size else 0.0
    if peak == 0.0:
        return 1.0, unit
    e = max(-9, min(0, int(math.floor(math.log10(peak) / 3.0)) * 3))
    return 10.0 ** -e, f"{_PREFIX[e]}{unit}"


def legend_outside(ax, **kw) -> None:
    """The legend to the right of the axes, never over the data.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
        The axes.
    **kw
        Passed to :meth:`matplotlib.axes.Axes.legend`.
    """
    kw.setdefault("fontsize", 8)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, frameon=False, **kw)


def save_figure(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` (format from the suffix) and return the path.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path
        File, e.g. ``fit.png`` (a staged temporary name of :class:`telemicro_contract.io.Outputs`
        keeps the suffix).
    dpi : int, optional
        Resolution [dots per inch].

    Returns
    -------
    Path
    """
    path = Path(path)
    fig.savefig(path, dpi=dpi)
    return path
