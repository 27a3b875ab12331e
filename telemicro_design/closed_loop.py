"""Closed-loop simulation of section 9: true plant, operator, wall and the sampled controller.

The plant is the master (eqs 2-4) and the LuGre slave (eqs 5-6) of :mod:`telemicro_id.models`
with the design's *identified* parameters (the truth), coupled in continuous time to

* the operator, the paper's spring-damper (section 9, ref. 31) acting at the handle:
  F1 = human_K*L_eff*(theta*(t) - theta) - human_B*L_eff*theta'  [N], with theta*(t) the
  piecewise-constant targets of ``scenario.targets`` (20 deg for 0-3.5 s, 60 deg for 3.5-12 s,
  0 deg for 12-15 s);
* the environment, a linear spring wall (the slave's force sensor, section 8):
  F2 = -wall_stiffness*max(0, q2 - wall_position)  [N].

The operator and the wall are inside the continuous-time right-hand side (the master is light:
the operator's damping alone puts a pole at human_B*L_eff^2/J = 3.2e4 1/s, which a force held over
a 100 us sample would make unstable), and one sample of the composite plant is the L-stable
RODAS3 step of :func:`telemicro_id.models.rosenbrock_step` with the voltages held (ZOH).  The
right-hand side *calls* ``master_model().rhs`` and ``slave_model().rhs``; no dynamics is written
again here.

Wall position (documented choice).  With k_p = 1e-4/(L_eff*pi), 20 deg of master is 11.1 um of
slave and 60 deg is 33.3 um.  The wall must lie beyond 11.1 um (no contact in 0-3.5 s, Fig. 7) and
be met on the way to 60 deg ("ramp-like force feedback").  The experiment (Fig. 13) touches after
8 um with Table V's halved k_p, i.e. at a master angle of 28.8 deg; the default wall_position =
16 um is the same master angle with the simulation's k_p.  Since the operator's spring, seen
through k_p (human_K/k_p = 3.3e5 N/m in the slave's space), is 11 times stiffer than the wall, the
slave ends ~16 um into the wall, a contact force ~0.45 N, close to section 8's "20 um, 0.6 N".

Interface (kept stable for the C runtime):
``plant_step(x[5], volt[2], t) -> (x_next[5], meas[4])``, x = [theta, omega, q2, q2dot, z],
``meas`` = [theta, q2, F1, F2] *at the end of the step* (time t + Ts, the controller's next input);
``plant_measure(x, t) -> meas`` gives the first measurement.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from telemicro_id.models import master_model, rosenbrock_step, slave_model

from .controller import (CMD_NAMES, DIAG_NAMES, MEAS_NAMES, STATE_NAMES, controller_function,
                         controller_initial_state, controller_parameters)

__all__ = [
    "ScenarioError",
    "PLANT_STATE_NAMES",
    "SCENARIO_FALLBACKS",
    "scenario_of",
    "plant_function",
    "plant_measure",
    "plant_initial_state",
    "closed_loop_step",
    "SimulationResult",
    "SCENARIOS",
    "plot_run",
    "save_run",
    "simulate",
]


class ScenarioError(ValueError):
    """A ``[scenario]`` value is not acceptable; the message names the key and the fix."""


PLANT_STATE_NAMES = ("theta", "omega", "q2", "q2dot", "z")

#: Scenario keys read from ``design.scenario`` (values used when the design lacks a key).
SCENARIO_FALLBACKS: dict = {
    "duration": 15.0,
    "human_K": 70.0,
    "human_B": 50.0,
    "targets": [[0.0, 3.5, 20.0], [3.5, 12.0, 60.0], [12.0, 15.0, 0.0]],
    "wall_stiffness": 3.0e4,
    "wall_position": 16.0e-6,
    "initial_angle_deg": 0.0,
    "plant_substeps": 2,
}


def scenario_of(design) -> dict:
    """The scenario of ``design`` over :data:`SCENARIO_FALLBACKS`, validated."""
    sc = dict(SCENARIO_FALLBACKS)
    sc.update({k: v for k, v in dict(getattr(design, "scenario", {}) or {}).items()
               if k in SCENARIO_FALLBACKS})
    where = f"{getattr(design, 'name', '<design>')}: [scenario]"
    for key in ("duration", "wall_stiffness"):
        if not float(sc[key]) > 0:
            raise ScenarioError(f"{where} key '{key}' must be > 0, got {sc[key]!r}")
    for key in ("human_K", "human_B"):
        if not float(sc[key]) >= 0:
            raise ScenarioError(f"{where} key '{key}' must be >= 0, got {sc[key]!r}")
    if int(sc["plant_substeps"]) < 1:
        raise ScenarioError(f"{where} key 'plant_substeps' must be an integer >= 1, got {sc['plant_substeps']!r}")
    rows = sc["targets"]
    ok = isinstance(rows, list) and rows and all(
        isinstance(r, (list, tuple)) and len(r) == 3 and all(isinstance(v, (int, float)) for v in r)
        for r in rows)
    if not ok:
        raise ScenarioError(f"{where} key 'targets' must be a list of [t_start, t_end, angle_deg] "
                            f"rows, got {rows!r}")
    starts = [float(r[0]) for r in rows]
    if starts != sorted(starts):
        raise ScenarioError(f"{where} key 'targets': rows must be sorted by t_start, got {starts}")
    return sc


def _target(t, rows):
    """theta*(t) [rad]: the angle of the last row with t_start <= t (0 before the first)."""
    out = 0.0
    for t0, _t1, deg in rows:
        out = ca.if_else(t >= float(t0) - 1e-12, math.radians(float(deg)), out)
    return out


def _plant_parts(design):
    sc = scenario_of(design)
    m, s = design.master, design.slave
    L = m["L_eff"]
    pm = ca.DM(m.vector())
    ps = ca.DM(s.vector())
    fm, fs = master_model().rhs, slave_model().rhs

    def forces(x, theta_star):
        F1 = sc["human_K"] * L * (theta_star - x[0]) - sc["human_B"] * L * x[1]
        F2 = -sc["wall_stiffness"] * ca.fmax(0.0, x[2] - sc["wall_position"])
        return F1, F2

    x = ca.SX.sym("x", 5)
    u = ca.SX.sym("u", 3)  # master voltage, slave voltage, theta*
    p = ca.SX.sym("p", 0)
    F1, F2 = forces(x, u[2])
    xdot = ca.vertcat(fm(x[0:2], ca.vertcat(u[0], F1), pm), fs(x[2:5], ca.vertcat(u[1], F2), ps))
    rhs = ca.Function("closed_loop_plant_rhs", [x, u, p], [xdot])
    step = rosenbrock_step(rhs, float(design.sample_time), int(sc["plant_substeps"]))
    return sc, forces, step


def plant_measure(design) -> ca.Function:
    """``plant_measure(x, t) -> meas`` = [theta, q2, F1, F2] of the plant state x at time t."""
    sc, forces, _ = _plant_parts(design)
    x = ca.SX.sym("x", 5)
    t = ca.SX.sym("t")
    F1, F2 = forces(x, _target(t, sc["targets"]))
    return ca.Function("plant_measure", [x, t], [ca.vertcat(x[0], x[2], F1, F2)], ["x", "t"], ["meas"])


def plant_function(design) -> ca.Function:
    """One sample of the true plant with operator and wall, ``plant_step(x, volt, t) -> (x_next, meas)``.

    Parameters
    ----------
    design : telemicro_design.design.Design
        Identified ``master``/``slave`` (the truth), ``sample_time`` and ``scenario``.

    Returns
    -------
    casadi.Function
        ``x`` = [theta, omega, q2, q2dot, z], ``volt`` = [master V, slave V] held over the sample,
        ``t`` = time at the start of the sample; ``meas`` is [theta, q2, F1, F2] at t + Ts.
    """
    sc, forces, step = _plant_parts(design)
    Ts = float(design.sample_time)
    x = ca.SX.sym("x", 5)
    volt = ca.SX.sym("volt", 2)
    t = ca.SX.sym("t")
    x_next = step(x, ca.vertcat(volt, _target(t, sc["targets"])), ca.DM.zeros(0, 1))
    F1, F2 = forces(x_next, _target(t + Ts, sc["targets"]))
    meas = ca.vertcat(x_next[0], x_next[2], F1, F2)
    return ca.Function("plant_step", [x, volt, t], [x_next, meas], ["x", "volt", "t"], ["x_next", "meas"])


def plant_initial_state(design) -> np.ndarray:
    """Plant at rest at ``scenario.initial_angle_deg`` with the slave at its matching position."""
    sc = scenario_of(design)
    th = math.radians(float(sc["initial_angle_deg"]))
    return np.array([th, 0.0, design.k_p * design.master["L_eff"] * th, 0.0, 0.0])


def closed_loop_step(design) -> ca.Function:
    """``loop_step(X, t) -> (X_next, Y)``: controller then plant for one sample.

    X = [plant x (5); controller state; meas (4)], Y = [plant x; meas; cmd; diag] at time t.
    The controller's believed parameters are constants of the returned function.
    """
    ctrl = controller_function(design)
    plant = plant_function(design)
    par = ca.DM(controller_parameters(design))
    nc = len(STATE_NAMES)
    X = ca.SX.sym("X", 5 + nc + 4)
    t = ca.SX.sym("t")
    x, cs, meas = X[:5], X[5:5 + nc], X[5 + nc:]
    cmd, cs_next, diag = ctrl(meas, cs, par)
    x_next, meas_next = plant(x, cmd[2:4], t)
    return ca.Function("loop_step", [X, t], [ca.vertcat(x_next, cs_next, meas_next),
                                             ca.vertcat(x, meas, cmd, diag)], ["X", "t"], ["X_next", "Y"])


@dataclass
class SimulationResult:
    """Time series of one closed-loop run (row k = sample k at time ``time[k]``).

    Attributes
    ----------
    time : (N,) s
    plant : dict of (N,) arrays, :data:`PLANT_STATE_NAMES` (state at the sample, before the step)
    plant_next : (N, 5) plant state after the step (for exact work of the held forces)
    controller_state : dict of (N,) arrays, STATE_NAMES, the controller state after the sample
    meas, cmd, diag : dict of (N,) arrays, named by MEAS_NAMES, CMD_NAMES, DIAG_NAMES
    design : the design simulated
    wall_seconds : wall-clock time of the run, compilation included
    """

    time: np.ndarray
    plant: dict
    plant_next: np.ndarray
    controller_state: dict
    meas: dict
    cmd: dict
    diag: dict
    design: object
    wall_seconds: float
    scenario: dict = field(default_factory=dict)

    def series(self) -> dict:
        """All signals as one flat ``{name: array}`` (plant, meas, cmd and diagnostics)."""
        out = {"time": self.time}
        out.update({f"plant_{k}": v for k, v in self.plant.items()})
        out.update({f"meas_{k}": v for k, v in self.meas.items()})
        out.update({f"cmd_{k}": v for k, v in self.cmd.items()})
        out.update({f"state_{k}": v for k, v in self.controller_state.items()})
        out.update(self.diag)
        return out


_SIM_CACHE: dict = {}
#: Samples per ``mapaccum`` call.  CasADi builds a mapaccum over 150 000 steps in ~10 s but one
#: over 5 000 in ~0.2 s, so a run is a short Python loop over chunks of one compiled accumulator.
CHUNK = 5000


def _design_key(design):
    from .design import design_to_dict  # local import: only for the cache key

    try:
        return repr(design_to_dict(design))
    except Exception:  # pragma: no cover - non-Design objects
        return str(id(design))


def _compiled_loop(design, jit: bool):
    key = (_design_key(design), jit)
    if key not in _SIM_CACHE:
        step = closed_loop_step(design)
        if jit:
            opts = {"jit": True, "compiler": "shell",
                    "jit_options": {"flags": ["-O2"], "verbose": False}}
            step = ca.Function("loop_step_c", [step.sx_in(0), step.sx_in(1)],
                               step.call([step.sx_in(0), step.sx_in(1)]), opts)
        _SIM_CACHE.clear()
        _SIM_CACHE[key] = step.mapaccum("loop", CHUNK)
    return _SIM_CACHE[key]


def simulate(design, duration: float | None = None, jit: bool = False) -> SimulationResult:
    """Simulate the closed loop of section 9 for ``duration`` seconds (default: the scenario's).

    The whole run is one CasADi ``mapaccum`` over the sampled loop (:func:`closed_loop_step`),
    evaluated in one call.

    Parameters
    ----------
    design : telemicro_design.design.Design
    duration : float, optional
        Seconds to simulate; default ``scenario.duration`` (15 s).
    jit : bool
        Compile the loop step to C first (needs a C compiler; see benchmarks/bench_closed_loop.py).

    Returns
    -------
    SimulationResult
    """
    t0 = time.perf_counter()
    sc = scenario_of(design)
    Ts = float(design.sample_time)
    T = float(sc["duration"] if duration is None else duration)
    if not T > 0:
        raise ScenarioError(f"duration must be > 0 s, got {duration!r}")
    N = int(round(T / Ts))
    loop = _compiled_loop(design, jit)
    x0 = plant_initial_state(design)
    cs0 = controller_initial_state(design, x0[0], x0[2])
    meas0 = np.asarray(plant_measure(design)(x0, 0.0)).ravel()
    X = np.concatenate([x0, cs0, meas0])
    n_chunks = -(-N // CHUNK)
    tk = np.arange(n_chunks * CHUNK) * Ts
    Xs, Ys = [], []
    for c in range(n_chunks):
        Xc, Yc = loop(X, tk[c * CHUNK:(c + 1) * CHUNK].reshape(1, -1))
        Xc, Yc = np.asarray(Xc), np.asarray(Yc)
        Xs.append(Xc); Ys.append(Yc)
        X = Xc[:, -1]
        if not np.all(np.isfinite(X)):
            break
    Xs, Ys = np.hstack(Xs)[:, :N], np.hstack(Ys)[:, :N]
    tk = tk[:Xs.shape[1]]
    nm, nc, nd = len(MEAS_NAMES), len(CMD_NAMES), len(DIAG_NAMES)
    i = 0
    plant = {n: Ys[i + j] for j, n in enumerate(PLANT_STATE_NAMES)}; i += 5
    meas = {n: Ys[i + j] for j, n in enumerate(MEAS_NAMES)}; i += nm
    cmd = {n: Ys[i + j] for j, n in enumerate(CMD_NAMES)}; i += nc
    diag = {n: Ys[i + j] for j, n in enumerate(DIAG_NAMES)}
    if not np.all(np.isfinite(Ys)):
        bad = int(np.argmax(~np.all(np.isfinite(Ys), axis=0)))
        raise RuntimeError(f"closed-loop simulation of {getattr(design, 'name', '<design>')} "
                           f"produced non-finite values at t = {tk[bad]:.4f} s: the loop is unstable "
                           "for this design (check the gains, the filters and the sample time)")
    return SimulationResult(time=tk, plant=plant, plant_next=Xs[:5].T,
                            controller_state={n: Xs[5 + j] for j, n in enumerate(STATE_NAMES)}, meas=meas, cmd=cmd,
                            diag=diag, design=design, wall_seconds=time.perf_counter() - t0,
                            scenario=sc)


# ----------------------------------------------------------------------------------------------
# writing a run: time series, figures like Figs 6-11, summary.json

SCENARIOS = ("paper",)


def _atomic_write(path, write) -> None:
    """Write via ``write(tmp_path)`` to a temporary name, then rename over ``path``."""
    from pathlib import Path

    path = Path(path)
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    write(tmp)
    tmp.replace(path)


def plot_run(result, out_dir, prefix: str = "") -> list:
    """Figures like the paper's Figs 6-11 as PNG files in ``out_dir``; returns their paths.

    ``positions`` (Q1 and q2 with the wall, Fig. 7 top), ``forces`` (F1/k_f and -F2, Fig. 7
    bottom), ``tracking_error`` (q_E), ``flywheels`` (the four speeds and thresholds, Figs 6, 8,
    10), ``lyapunov`` (V(t), Figs 6, 8) and ``energy`` (generated energy against c^2).
    """
    from pathlib import Path

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .energy import energy_audit

    out_dir = Path(out_dir)
    d = result.design
    t = result.time
    Q1 = d.k_p * d.master["L_eff"] * result.plant["theta"]
    audit = energy_audit(result)
    paths = []

    def save(fig, name):
        p = out_dir / f"{prefix}{name}.png"
        fig.tight_layout()
        _atomic_write(p, lambda tmp: fig.savefig(tmp, dpi=100, format="png"))
        plt.close(fig)
        paths.append(p)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, Q1 * 1e6, label="master Q1 = k_p L_eff theta")
    ax.plot(t, result.plant["q2"] * 1e6, "--", label="slave q2")
    ax.axhline(result.scenario["wall_position"] * 1e6, color="k", lw=0.6, ls=":", label="wall")
    ax.set_xlabel("time [s]"); ax.set_ylabel("position [um]"); ax.legend(); ax.grid(alpha=0.3)
    save(fig, "positions")

    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(t, result.meas["F1"] / d.k_f, label="operator F1/k_f")
    ax.plot(t, -result.meas["F2"], "--", label="environment -F2")
    ax.set_ylim(-0.2, 1.5 * max(0.1, float(np.max(-result.meas["F2"]))))
    ax.set_xlabel("time [s]"); ax.set_ylabel("force [N]"); ax.legend(); ax.grid(alpha=0.3)
    save(fig, "forces")

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, (Q1 - result.plant["q2"]) * 1e6)
    ax.set_xlabel("time [s]"); ax.set_ylabel("q_E = Q1 - q2 [um]"); ax.grid(alpha=0.3)
    save(fig, "tracking_error")

    fig, axs = plt.subplots(2, 2, figsize=(8, 5), sharex=True)
    for ax, n in zip(axs.ravel(), ("E1", "E2", "L1", "L2")):
        ax.plot(t, result.controller_state[f"xf_{n}"], label="speed")
        ax.axhline(d.flywheels[n]["f_o"], color="r", ls="--", lw=0.8, label="threshold f_o")
        ax.set_title(f"flywheel {n}"); ax.grid(alpha=0.3)
    axs[0, 0].legend(fontsize=8)
    for ax in axs[1]:
        ax.set_xlabel("time [s]")
    save(fig, "flywheels")

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.semilogy(t, np.maximum(result.diag["V"], 1e-30))
    ax.set_xlabel("time [s]"); ax.set_ylabel("V(t) (23) [J]"); ax.grid(alpha=0.3)
    save(fig, "lyapunov")

    fig, ax = plt.subplots(figsize=(8, 3))
    ax.plot(t, audit["controller_energy"], label="generated energy (actuators), eq. (12)")
    ax.plot(t, audit["controller_energy_internal"], "--", label="NSD ports T_L V_L + T_E qE'")
    ax.set_title(f"bound c^2 = {audit['energy_bound']:.4g} J (flywheels' initial energy)")
    ax.set_xlabel("time [s]"); ax.set_ylabel("energy [J]"); ax.legend(); ax.grid(alpha=0.3)
    save(fig, "energy")
    return paths


def save_run(result, out_dir, figures: bool = True) -> dict:
    """Write ``timeseries.npz``, ``summary.json`` and (optionally) the figures into ``out_dir``.

    Every file is written to a temporary name and renamed, so files of an earlier run are never
    left half-written.  Returns the summary (with ``files``).
    """
    import json
    from pathlib import Path

    from .energy import energy_audit, summarize

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    audit = energy_audit(result)
    summary = summarize(result, audit)
    series = result.series()
    series["controller_energy"] = audit["controller_energy"]
    series["controller_energy_internal"] = audit["controller_energy_internal"]
    _atomic_write(out_dir / "timeseries.npz", lambda tmp: np.savez_compressed(tmp, **series))
    files = ["timeseries.npz"]
    if figures:
        files += [p.name for p in plot_run(result, out_dir)]
    summary["files"] = files + ["summary.json"]
    text = json.dumps(summary, indent=2) + "\n"
    _atomic_write(out_dir / "summary.json", lambda tmp: tmp.write_text(text))
    return summary
