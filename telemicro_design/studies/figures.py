"""Figures of a sweep: the gate's tightest margin over each axis, and the tracking trade-off front.

``margins.png``    per axis: the tightest check's relative margin (margin / max(|lhs|, |rhs|)) of
                   every point, coloured by which check it is; below 0 the gate refuses the point
``tracking.png``   per axis: position error rms of every simulated point, passing / failing
``tradeoff.png``   force error rms in contact against position error rms, the points that pass
                   the gate, and their Pareto front (no other passing point is better in both)
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from telemicro_contract.io import Outputs

__all__ = ["FIGURES", "pareto_front", "plot_sweep"]

FIGURES = ("margins", "tracking", "tradeoff")


def pareto_front(x, y) -> np.ndarray:
    """Indices of the points no other point beats in both x and y (both minimised), by x.

    Parameters
    ----------
    x, y : array_like
        The two objectives (finite values only are considered).

    Returns
    -------
    numpy.ndarray
        Indices into ``x``/``y``, sorted by x.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    front, best = [], math.inf
    for i in ok[np.lexsort((y[ok], x[ok]))]:
        if y[i] < best:
            front.append(i)
            best = y[i]
    return np.asarray(front, dtype=int)


def _column(rows, key, scale: float = 1.0) -> np.ndarray:
    """A numeric column; missing and None (no contact, not simulated) as NaN."""
    return np.array([math.nan if r.get(key) is None else float(r[key]) * scale for r in rows])


def plot_sweep(rows: list, study, out_dir) -> list:
    """Draw :data:`FIGURES` of a sweep's rows into ``out_dir`` (written together); return the paths.

    Parameters
    ----------
    rows : list of dict
        The table's rows (:class:`telemicro_design.studies.sweep.SweepResult`).
    study : telemicro_design.studies.study.Study
        The study (its axes).
    out_dir : str or Path
        Where the PNG files go.

    Returns
    -------
    list of Path
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    simulated = any(r.get("status") == "ok" for r in rows)
    names = [n for n in FIGURES if simulated or n == "margins"]
    outs = Outputs([out_dir / f"{n}.png" for n in names], force=True)
    passed = np.array([bool(r["gate_passed"]) for r in rows])
    paths = []
    n_ax = len(study.axes)
    with outs:
        fig, axs = plt.subplots(1, n_ax, figsize=(4.2 * n_ax, 3.6), squeeze=False)
        rel = np.array([max(-1.0, float(r["tightest_relative_margin"])) for r in rows])
        which = [r["tightest_check"] for r in rows]
        kinds = sorted(set(which))
        for ax, a in zip(axs[0], study.axes):
            x = _column(rows, a.key)
            for k in kinds:
                m = np.array([w == k for w in which])
                ax.scatter(x[m], rel[m], s=14, label=k)
            ax.axhline(0.0, color="k", lw=0.8)
            if a.scale == "log":
                ax.set_xscale("log")
            ax.set_xlabel(a.key)
            ax.grid(alpha=0.3)
        axs[0, 0].set_ylabel("tightest relative margin (< 0: refused)")
        axs[0, 0].legend(fontsize=7, title="tightest check", title_fontsize=7)
        fig.tight_layout()
        p = out_dir / "margins.png"
        fig.savefig(outs.path(p), dpi=90, format="png")
        plt.close(fig)
        paths.append(p)
        if not simulated:
            return paths

        pos = _column(rows, "position_error_rms", 1e6)
        fig, axs = plt.subplots(1, n_ax, figsize=(4.2 * n_ax, 3.6), squeeze=False)
        for ax, a in zip(axs[0], study.axes):
            x = _column(rows, a.key)
            ax.scatter(x[passed], pos[passed], s=14, label="passes the gate")
            ax.scatter(x[~passed], pos[~passed], s=14, marker="x", color="0.5", label="refused")
            if a.scale == "log":
                ax.set_xscale("log")
            ax.set_xlabel(a.key)
            ax.grid(alpha=0.3)
        axs[0, 0].set_ylabel("position error rms [um]")
        axs[0, 0].legend(fontsize=7)
        fig.tight_layout()
        p = out_dir / "tracking.png"
        fig.savefig(outs.path(p), dpi=90, format="png")
        plt.close(fig)
        paths.append(p)

        force = _column(rows, "force_error_rms")
        fig, ax = plt.subplots(figsize=(5.5, 4.2))
        ax.scatter(pos[~passed], force[~passed], s=14, marker="x", color="0.6", label="refused by the gate")
        ax.scatter(pos[passed], force[passed], s=16, label="passes the gate")
        idx = np.flatnonzero(passed)
        front = idx[pareto_front(pos[idx], force[idx])] if idx.size else idx
        if front.size:
            ax.plot(pos[front], force[front], "r.-", label="Pareto front (passing)")
        ax.set_xlabel("position error rms [um]")
        ax.set_ylabel("force error rms in contact [N]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = out_dir / "tradeoff.png"
        fig.savefig(outs.path(p), dpi=90, format="png")
        plt.close(fig)
        paths.append(p)
    return paths
