"""Writing a closed-loop run: the time series, figures like the paper's Figs 6-11 and summary.json.

Every file of a run is staged and committed together (:class:`telemicro_contract.io.Outputs`),
so a run that fails while writing leaves no part of itself and files of an earlier run are never
half-written.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from telemicro_contract.io import Outputs

__all__ = ["SCENARIOS", "FIGURES", "RUN_FILES", "plot_run", "save_run"]

#: Scenarios ``telemicro-design simulate --scenario`` knows (its parameters: the design's ``[scenario]``).
SCENARIOS = ("paper",)


#: The figures of a run (``NAME.png``), in the order :func:`plot_run` draws them.
FIGURES = ("positions", "forces", "tracking_error", "flywheels", "lyapunov", "energy")
#: The files of a run without figures.
RUN_FILES = ("timeseries.npz", "summary.json")


def plot_run(result, out_dir, prefix: str = "", outputs: Outputs | None = None) -> list:
    """Figures like the paper's Figs 6-11 as PNG files in ``out_dir``; returns their paths.

    ``positions`` (Q1 and q2 with the wall, Fig. 7 top), ``forces`` (F1/k_f and -F2, Fig. 7
    bottom), ``tracking_error`` (q_E), ``flywheels`` (the four speeds and thresholds, Figs 6, 8,
    10), ``lyapunov`` (V(t), Figs 6, 8) and ``energy`` (generated energy against c^2).

    Parameters
    ----------
    result : SimulationResult
        The run.
    out_dir : str or Path
        Where the figures go.
    prefix : str, optional
        Prefix of the file names.
    outputs : telemicro_contract.io.Outputs, optional
        Stage the figures in these outputs (committed by the caller) instead of writing them now.

    Returns
    -------
    list of Path
    """
    out_dir = Path(out_dir)
    if outputs is not None:
        return _figures(result, out_dir, prefix, outputs)
    outs = Outputs([out_dir / f"{prefix}{n}.png" for n in FIGURES], force=True)
    with outs:
        return _figures(result, out_dir, prefix, outs)


def _figures(result, out_dir: Path, prefix: str, outs: Outputs) -> list:
    from telemicro_id.figures import legend_outside, new_figure, save_figure

    from ..energy import energy_audit

    d = result.design
    t = result.time
    Q1 = d.k_p * d.master["L_eff"] * result.plant["theta"]
    audit = energy_audit(result)
    paths = []

    def save(fig, name):
        p = out_dir / f"{prefix}{name}.png"
        save_figure(fig, outs.path(p), dpi=100)
        paths.append(p)

    fig, ax = new_figure(figsize=(9, 3.5))
    ax.plot(t, Q1 * 1e6, label="master Q1 = k_p L_eff θ (eq. (7))")
    ax.plot(t, result.plant["q2"] * 1e6, "--", label="slave q2")
    ax.axhline(result.scenario["wall_position"] * 1e6, color="k", lw=0.6, ls=":", label="wall")
    ax.set_xlabel("time [s]"); ax.set_ylabel("position [µm]"); legend_outside(ax); ax.grid(alpha=0.3)
    save(fig, "positions")

    fig, ax = new_figure(figsize=(9, 3.5))
    ax.plot(t, result.meas["F1"] / d.k_f, label="operator F1/k_f")
    ax.plot(t, -result.meas["F2"], "--", label="environment −F2")
    ax.set_ylim(-0.2, 1.5 * max(0.1, float(np.max(-result.meas["F2"]))))
    ax.set_xlabel("time [s]"); ax.set_ylabel("force [N]"); legend_outside(ax); ax.grid(alpha=0.3)
    save(fig, "forces")

    fig, ax = new_figure(figsize=(9, 3))
    ax.plot(t, (Q1 - result.plant["q2"]) * 1e6)
    ax.set_xlabel("time [s]"); ax.set_ylabel("q_E = Q1 − q2 [µm]"); ax.grid(alpha=0.3)
    save(fig, "tracking_error")

    fig, axs = new_figure(2, 2, figsize=(9, 5), sharex=True)
    for ax, n in zip(axs.ravel(), ("E1", "E2", "L1", "L2")):
        ax.plot(t, result.controller_state[f"xf_{n}"], label="speed x_f")
        ax.axhline(d.flywheels[n]["f_o"], color="r", ls="--", lw=0.8, label="threshold f_o")
        ax.set_title(f"flywheel {n}", fontsize=9); ax.grid(alpha=0.3)
        ax.set_ylabel(f"x_f of {n} (energy M_f x_f²/2 [J])", fontsize=8)
    legend_outside(axs[0, 1])
    for ax in axs[1]:
        ax.set_xlabel("time [s]")
    save(fig, "flywheels")

    fig, ax = new_figure(figsize=(9, 3))
    ax.semilogy(t, np.maximum(result.diag["V"], 1e-30))
    ax.set_xlabel("time [s]"); ax.set_ylabel("V(t) (23) [J]"); ax.grid(alpha=0.3)
    save(fig, "lyapunov")

    fig, ax = new_figure(figsize=(9, 3))
    ax.plot(t, audit["controller_energy"], label="generated energy (actuators), eq. (12)")
    ax.plot(t, audit["controller_energy_internal"], "--", label="NSD ports T_L V_L + T_E q_E'")
    ax.set_title(f"bound c² = {audit['energy_bound']:.4g} J (the flywheels' initial energy)", fontsize=9)
    ax.set_xlabel("time [s]"); ax.set_ylabel("energy [J]"); legend_outside(ax); ax.grid(alpha=0.3)
    save(fig, "energy")
    return paths


def save_run(result, out_dir, figures: bool = True, force: bool = True) -> dict:
    """Write ``timeseries.npz``, ``summary.json`` and (optionally) the figures into ``out_dir``.

    The files are staged and renamed into place together when all are written, so files of an
    earlier run are never left half-written and a failure leaves none of this run's.

    Parameters
    ----------
    result : SimulationResult
        The run.
    out_dir : str or Path
        Output directory (created).
    figures : bool, optional
        Also draw the figures (:func:`plot_run`).
    force : bool, optional
        Replace the files of an earlier run in ``out_dir`` (default); False refuses them
        (:class:`~telemicro_contract.errors.OutputError`) before anything is written.

    Returns
    -------
    dict
        The summary (with ``files``).
    """
    from ..energy import energy_audit, summarize

    out_dir = Path(out_dir)
    names = list(RUN_FILES) + ([f"{n}.png" for n in FIGURES] if figures else [])
    out_dir.mkdir(parents=True, exist_ok=True)
    outs = Outputs([out_dir / n for n in names], force=force)
    audit = energy_audit(result)
    summary = summarize(result, audit)
    series = result.series()
    series["controller_energy"] = audit["controller_energy"]
    series["controller_energy_internal"] = audit["controller_energy_internal"]
    with outs:
        np.savez_compressed(outs.path(out_dir / "timeseries.npz"), **series)
        files = ["timeseries.npz"]
        if figures:
            files += [p.name for p in plot_run(result, out_dir, outputs=outs)]
        summary["files"] = files + ["summary.json"]
        outs.path(out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
