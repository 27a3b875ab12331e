"""Figures of a fit: measured vs simulated output over time, the hysteresis loop (position vs
voltage) measured vs fitted, and the residuals."""
from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["plot_fit"]


def plot_fit(result, path: str | Path, dpi: int = 110) -> Path:
    """One row per experiment: output vs time, loop (slave sine) or input, residuals.

    The simulated output is the fitted model's open-loop simulation on the logged voltage
    from the estimated initial state, plus the estimated offset.

    Parameters
    ----------
    result : FitResult
        The fit.
    path : str or Path
        Figure file (format from the suffix, e.g. ``.png``).
    dpi : int, optional
        Resolution [dots per inch].
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .simulate import nrmse, simulate_experiment

    n = len(result.experiments)
    fig, axes = plt.subplots(n, 3, figsize=(13, 2.8 * n), squeeze=False)
    for i, exp in enumerate(result.experiments):
        y_hat = simulate_experiment(result.params, exp, x0=result.x0(i), offset=result.offsets[i])
        scale, unit = (1e6, "µm") if exp.model == "slave" else (1.0, "rad")
        ax = axes[i, 0]
        ax.plot(exp.time, exp.measurement * scale, lw=0.8, label="measured")
        ax.plot(exp.time, y_hat * scale, "--", lw=0.8, label="fitted model")
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{exp.measurement_name} [{unit}]")
        ax.set_title(f"{exp.name}: NRMSE {100 * nrmse(exp.measurement, y_hat):.3f} %", fontsize=9)
        ax.legend(fontsize=7)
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
        ax.plot(exp.time, (exp.measurement - y_hat) * scale, lw=0.5)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"residual [{unit}]")
        ax.set_title(f"residual (rms {np.std(exp.measurement - y_hat) * scale:.3g} {unit})", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
