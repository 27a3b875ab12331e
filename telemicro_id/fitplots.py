"""Figures of a fit: measured vs simulated output over time, the hysteresis loop (position vs
voltage) measured vs fitted, and the residuals."""
from __future__ import annotations

import numpy as np

from .figures import legend_outside, new_figure, save_figure, si_scale

__all__ = ["plot_fit", "save_figure"]


def plot_fit(result):
    """One row per experiment: output vs time, loop (slave sine) or input, residuals.

    The simulated output is the fitted model's open-loop simulation on the logged voltage
    from the estimated initial state, plus the estimated offset.  The figure is made without
    pyplot (no backend is selected): show it in a notebook, or write it with
    :func:`~telemicro_id.figures.save_figure`.

    Parameters
    ----------
    result : FitResult
        The fit.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from .simulate import nrmse, simulate_experiment

    n = len(result.experiments)
    fig, axes = new_figure(n, 3, figsize=(14, 2.9 * n), squeeze=False)
    for i, exp in enumerate(result.experiments):
        y_hat = simulate_experiment(result.params, exp, x0=result.x0(i), offset=result.offsets[i],
                                    bias=result.bias(i))
        si = "m" if exp.model == "slave" else "rad"
        scale, unit = si_scale(exp.measurement, si) if si == "m" else (1.0, "rad")
        ax = axes[i, 0]
        ax.plot(exp.time, exp.measurement * scale, lw=0.8, label="measured")
        ax.plot(exp.time, y_hat * scale, "--", lw=0.8, label="fitted model")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{exp.measurement_name} [{unit}]")
        ax.set_title(f"{exp.name}: NRMSE {100 * nrmse(exp.measurement, y_hat):.3f} %", fontsize=9)
        if i == 0:
            legend_outside(ax)
        ax = axes[i, 1]
        if exp.kind in ("slave_sine", "slave_response"):
            ax.plot(exp.voltage, exp.measurement * scale, lw=0.6, label="measured")
            ax.plot(exp.voltage, y_hat * scale, "--", lw=0.8, label="fitted model")
            ax.set_xlabel("voltage [V]")
            ax.set_ylabel(f"position [{unit}]")
            ax.set_title("hysteresis loop", fontsize=9)
        else:
            ax.plot(exp.time, exp.voltage, lw=0.8)
            ax.set_xlabel("time [s]")
            ax.set_ylabel("voltage [V]")
            ax.set_title("input", fontsize=9)
        ax = axes[i, 2]
        r = exp.measurement - y_hat
        rs, ru = si_scale(r, si) if si == "m" else (1.0, "rad")
        ax.plot(exp.time, r * rs, lw=0.5)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"residual [{ru}]")
        ax.set_title(f"residual (rms {np.std(r) * rs:.3g} {ru})", fontsize=9)
    return fig
