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

from .controller import (CMD_NAMES, DIAG_NAMES, MEAS_NAMES, PARAMETER_NAMES, STATE_NAMES,
                         controller_function, controller_initial_state, controller_parameters)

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
    "METRIC_NAMES",
    "metrics_step",
    "believed_samples",
    "robustness_study",
    "batch_metrics",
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

    # master + operator and slave + wall are decoupled within a sample (voltages held), so each
    # gets its own composite right-hand side and RODAS3 step (2x2 and 3x3 linear systems)
    Ts, n_sub = float(design.sample_time), int(sc["plant_substeps"])
    xm, um = ca.SX.sym("x", 2), ca.SX.sym("u", 2)   # u = [master voltage, theta*]
    xs, us = ca.SX.sym("x", 3), ca.SX.sym("u", 1)   # u = [slave voltage]
    p0 = ca.SX.sym("p", 0)
    F1, _ = forces(ca.vertcat(xm, 0.0, 0.0, 0.0), um[1])
    _, F2 = forces(ca.vertcat(0.0, 0.0, xs), 0.0)
    rhs_m = ca.Function("master_operator_rhs", [xm, um, p0], [fm(xm, ca.vertcat(um[0], F1), pm)])
    rhs_s = ca.Function("slave_wall_rhs", [xs, us, p0], [fs(xs, ca.vertcat(us[0], F2), ps)])
    step_m = rosenbrock_step(rhs_m, Ts, n_sub)
    step_s = rosenbrock_step(rhs_s, Ts, n_sub)

    def step(x, u, _p):
        none = ca.DM.zeros(0, 1)
        return ca.vertcat(step_m(x[0:2], ca.vertcat(u[0], u[2]), none), step_s(x[2:5], u[1], none))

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


def closed_loop_step(design, parameter_input: bool = False) -> ca.Function:
    """``loop_step(X, t) -> (X_next, Y)``: controller then plant for one sample.

    X = [plant x (5); controller state; meas (4)], Y = [plant x; meas; cmd; diag] at time t.
    The controller's believed parameters are constants of the returned function, or, with
    ``parameter_input=True``, a third input ``par`` (:func:`controller_parameters`), so that one
    compiled loop serves every controller design on the same plant and scenario.
    """
    ctrl = controller_function(design)
    plant = plant_function(design)
    nc = len(STATE_NAMES)
    X = ca.SX.sym("X", 5 + nc + 4)
    t = ca.SX.sym("t")
    par = ca.SX.sym("par", len(PARAMETER_NAMES)) if parameter_input else ca.DM(controller_parameters(design))
    x, cs, meas = X[:5], X[5:5 + nc], X[5 + nc:]
    cmd, cs_next, diag = ctrl(meas, cs, par)
    x_next, meas_next = plant(x, cmd[2:4], t)
    ins, names = ([X, t, par], ["X", "t", "par"]) if parameter_input else ([X, t], ["X", "t"])
    return ca.Function("loop_step", ins, [ca.vertcat(x_next, cs_next, meas_next),
                                          ca.vertcat(x, meas, cmd, diag)], names, ["X_next", "Y"])


#: Per-run metrics accumulated inside the loop by :func:`robustness_study` (no time series kept).
METRIC_NAMES = ("sum_qE2", "max_abs_qE", "sum_force_error2_contact", "contact_samples",
                "work", "work_max", "min_xf_L1", "min_xf_L2", "min_xf_E1", "min_xf_E2",
                "saturated_samples")


def metrics_step(design) -> ca.Function:
    """``metrics_step(Xm, t, par) -> Xm_next``: one sample that only updates :data:`METRIC_NAMES`.

    Xm = [X of :func:`closed_loop_step`; metrics].  The generated energy uses the true actuators
    and the exact work of the held forces, as :func:`telemicro_design.energy.energy_audit`.
    """
    step = closed_loop_step(design, parameter_input=True)
    nX = step.size1_in(0)
    Xm = ca.SX.sym("Xm", nX + len(METRIC_NAMES))
    t = ca.SX.sym("t")
    par = ca.SX.sym("par", len(PARAMETER_NAMES))
    X, M = Xm[:nX], {n: Xm[nX + i] for i, n in enumerate(METRIC_NAMES)}
    X_next, Y = step(X, t, par)
    m, sl = design.master, design.slave
    scale = design.k_p * m["L_eff"]
    i_cmd = 5 + len(MEAS_NAMES)
    v1, v2, sat = Y[i_cmd + 2], Y[i_cmd + 3], Y[i_cmd + 4]
    qE = scale * X[0] - X[2]
    F1, F2 = X[nX - 2], X[nX - 1]
    contact = ca.if_else(F2 < 0, 1.0, 0.0)
    T1 = m["k"] * m["J"] * v1 / m["L_eff"]
    T2 = sl["K_prime"] * v2
    work = M["work"] + T1 * scale * (X_next[0] - X[0]) / design.k_f + T2 * (X_next[2] - X[2])
    nc0 = 5 + STATE_NAMES.index("xf_L1")
    new = {
        "sum_qE2": M["sum_qE2"] + qE ** 2,
        "max_abs_qE": ca.fmax(M["max_abs_qE"], ca.fabs(qE)),
        "sum_force_error2_contact": M["sum_force_error2_contact"] + contact * (F1 / design.k_f + F2) ** 2,
        "contact_samples": M["contact_samples"] + contact,
        "work": work,
        "work_max": ca.fmax(M["work_max"], work),
        **{f"min_xf_{n}": ca.fmin(M[f"min_xf_{n}"], ca.fabs(X_next[nc0 + j]))
           for j, n in enumerate(("L1", "L2", "E1", "E2"))},
        "saturated_samples": M["saturated_samples"] + sat,
    }
    return ca.Function("metrics_step", [Xm, t, par],
                       [ca.vertcat(X_next, *[new[n] for n in METRIC_NAMES])], ["Xm", "t", "par"], ["Xm_next"])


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
#: Samples per chunk.  CasADi builds a mapaccum over 150 000 steps in ~10 s but one over 5 000 in
#: ~0.2 s, so a run is a short Python loop over chunks of one compiled accumulator.
CHUNK = 5000
_JIT_OPTIONS = {"jit": True, "compiler": "shell",
                "jit_options": {"flags": ["-O3", "-march=native"], "verbose": False}}


def _plant_key(design, kind: str, jit: bool, n: int = 1):
    """Cache key: what the compiled loop bakes in (plant truth, scenario, Ts), not the controller."""
    return (kind, tuple(design.master.vector()), tuple(design.slave.vector()), design.k_p,
            design.k_f, float(design.sample_time), repr(sorted(scenario_of(design).items())), jit, n)


def _chunk_function(design, jit: bool) -> ca.Function:
    """``chunk(X0, t[1 x CHUNK], par) -> (X[nX x CHUNK], Y[nY x CHUNK])``, optionally compiled to C."""
    key = _plant_key(design, "chunk", jit)
    if key not in _SIM_CACHE:
        step = closed_loop_step(design, parameter_input=True)
        acc = step.mapaccum("loop", CHUNK)
        X0 = ca.MX.sym("X0", step.size1_in(0))
        t = ca.MX.sym("t", 1, CHUNK)
        par = ca.MX.sym("par", step.size1_in(2))
        _SIM_CACHE[key] = ca.Function("closed_loop_chunk", [X0, t, par],
                                      acc(X0, t, ca.repmat(par, 1, CHUNK)), ["X0", "t", "par"],
                                      ["X", "Y"], _JIT_OPTIONS if jit else {})
    return _SIM_CACHE[key]


class _BufferedCall:
    """Evaluate a CasADi function on preallocated NumPy arrays (no DM conversion per call)."""

    def __init__(self, f: ca.Function):
        self.args = [np.zeros(f.size_in(i)[::-1]) for i in range(f.n_in())]
        self.res = [np.zeros(f.size_out(i)[::-1]) for i in range(f.n_out())]
        self.buf, self.eval = f.buffer()
        for i, a in enumerate(self.args):
            self.buf.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self.buf.set_res(i, memoryview(r))

    def __call__(self, *inputs):
        for a, v in zip(self.args, inputs):
            a[...] = np.reshape(v, a.shape)
        self.eval()
        return self.res  # transposed views: column-major CasADi storage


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
        Compile the loop to C first (CasADi JIT with the shell compiler, ~2 s once per plant and
        scenario; the controller parameters are an input, so designs that differ only in the
        controller share it).  About 5x faster per run; see benchmarks/bench_closed_loop.py.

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
    f = _chunk_function(design, jit)
    buf, evaluate = f.buffer()
    par = controller_parameters(design)
    x0 = plant_initial_state(design)
    cs0 = controller_initial_state(design, x0[0], x0[2])
    meas0 = np.asarray(plant_measure(design)(x0, 0.0)).ravel()
    X = np.concatenate([x0, cs0, meas0])
    n_chunks = -(-N // CHUNK)
    tk = np.arange(n_chunks * CHUNK) * Ts
    # the chunk writes straight into the result arrays (column-major CasADi = row-major (N, n))
    Xs = np.empty((n_chunks * CHUNK, f.size1_out(0)))
    Ys = np.empty((n_chunks * CHUNK, f.size1_out(1)))
    buf.set_arg(2, memoryview(par))
    done = 0
    for c in range(n_chunks):
        lo, hi = c * CHUNK, (c + 1) * CHUNK
        buf.set_arg(0, memoryview(X))
        buf.set_arg(1, memoryview(tk[lo:hi]))
        buf.set_res(0, memoryview(Xs[lo:hi]))
        buf.set_res(1, memoryview(Ys[lo:hi]))
        evaluate()
        done = hi
        X = Xs[hi - 1].copy()
        if not np.all(np.isfinite(X)):
            break
    n = min(N, done)
    Xs, Ys, tk = Xs[:n].T, Ys[:n].T, tk[:n]
    nm, nc, nd = len(MEAS_NAMES), len(CMD_NAMES), len(DIAG_NAMES)
    i = 0
    plant = {n: Ys[i + j] for j, n in enumerate(PLANT_STATE_NAMES)}; i += 5
    meas = {n: Ys[i + j] for j, n in enumerate(MEAS_NAMES)}; i += nm
    cmd = {n: Ys[i + j] for j, n in enumerate(CMD_NAMES)}; i += nc
    diag = {n: Ys[i + j] for j, n in enumerate(DIAG_NAMES)}
    if not np.all(np.isfinite(X)) or n < N:
        bad = int(np.argmax(~np.all(np.isfinite(Xs), axis=0)))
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


# ----------------------------------------------------------------------------------------------
# robustness: many runs with different believed parameters, in parallel with CasADi map

def believed_samples(design, n: int, spread: float = 0.3, seed: int = 0,
                     names: tuple = ("M1", "B1", "M2", "B2", "K2", "K_prime", "sigma0", "sigma1",
                                     "sigma2", "Fc", "Fs", "v_st", "L_eff")) -> list:
    """``n`` believed-parameter dicts drawn log-normally around the identified values.

    Each believed value is identified * exp(spread * N(0, 1)) (``spread`` = 0.3: about +-30 %),
    independently per parameter; Fs is kept >= Fc.
    """
    rng = np.random.default_rng(seed)
    truth = design.identified()
    out = []
    for _ in range(int(n)):
        b = {k: truth[k] * float(np.exp(spread * rng.standard_normal())) for k in names}
        b["Fs"] = max(b.get("Fs", truth["Fs"]), b.get("Fc", truth["Fc"]))
        out.append(b)
    return out


def batch_metrics(designs: list, duration: float | None = None, jit: bool = True,
                  threads: int = 2) -> list:
    """Simulate several controller designs on one plant, all runs in one CasADi ``map``.

    The designs must share the plant (identified ``master``/``slave``), the scaling, the sample
    time and the scenario; they may differ in everything the controller holds (gains, flywheels,
    bounds, believed parameters, options).  Only per-run metrics are accumulated (no time
    series), so hundreds of runs fit in memory.

    Parameters
    ----------
    designs : list of Design
    duration : float, optional
        Seconds per run (default: the scenario's).
    jit : bool
        Compile the loop to C (recommended).
    threads : int
        Parallel evaluation of the map (``"thread"`` mode with this many threads).

    Returns
    -------
    list of dict
        Per run: ``position_error_rms``, ``position_error_max``, ``force_error_rms`` (contact),
        ``contact_seconds``, ``controller_energy_max``, ``energy_bound``, ``flywheel_min_speed``,
        ``saturated_fraction``, ``finite`` (False when the run diverged).
    """
    from .controller import flywheel_energy_bound

    if not designs:
        raise ScenarioError("batch_metrics: give at least one design")
    design = designs[0]
    keys = {_plant_key(d, "metrics", jit) for d in designs}
    if len(keys) != 1:
        raise ScenarioError("batch_metrics: the designs differ in the plant, scaling, sample time "
                            "or [scenario]; run those separately (only controller settings may differ)")
    sc = scenario_of(design)
    Ts = float(design.sample_time)
    T = float(sc["duration"] if duration is None else duration)
    N = int(round(T / Ts))
    n_chunks = -(-N // CHUNK)
    runs = len(designs)
    key1, key = _plant_key(design, "metrics", jit), _plant_key(design, "metrics", jit, runs)
    if key1 not in _SIM_CACHE:
        ms = metrics_step(design)
        acc = ms.mapaccum("metrics", CHUNK)
        Xm0 = ca.MX.sym("Xm0", ms.size1_in(0))
        t = ca.MX.sym("t", 1, CHUNK)
        par = ca.MX.sym("par", len(PARAMETER_NAMES))
        Xall = acc(Xm0, t, ca.repmat(par, 1, CHUNK))
        _SIM_CACHE[key1] = ca.Function("metrics_chunk", [Xm0, t, par], [Xall[:, CHUNK - 1]],
                                       _JIT_OPTIONS if jit else {})
    if key not in _SIM_CACHE:
        _SIM_CACHE[key] = _SIM_CACHE[key1].map(runs, "thread", int(threads))
    F = _SIM_CACHE[key]
    pars = np.column_stack([controller_parameters(d) for d in designs])
    x0 = plant_initial_state(design)
    meas0 = np.asarray(plant_measure(design)(x0, 0.0)).ravel()
    nX = 5 + len(STATE_NAMES) + 4
    Xm = np.zeros((nX + len(METRIC_NAMES), runs))
    for j, d in enumerate(designs):
        M0 = {n: 0.0 for n in METRIC_NAMES}
        M0.update({f"min_xf_{n}": abs(d.flywheels[n]["x0"]) for n in ("L1", "L2", "E1", "E2")})
        Xm[:, j] = np.concatenate([x0, controller_initial_state(d, x0[0], x0[2]), meas0,
                                   [M0[n] for n in METRIC_NAMES]])
    tk = np.arange(n_chunks * CHUNK) * Ts
    for c in range(n_chunks):
        Xm = np.asarray(F(Xm, tk[c * CHUNK:(c + 1) * CHUNK].reshape(1, -1), pars))
    out = []
    Ntot = n_chunks * CHUNK
    for j, d in enumerate(designs):
        M = {n: float(Xm[nX + i, j]) for i, n in enumerate(METRIC_NAMES)}
        nc = M["contact_samples"]
        out.append({
            "position_error_rms": float(np.sqrt(M["sum_qE2"] / Ntot)),
            "position_error_max": M["max_abs_qE"],
            "force_error_rms": float(np.sqrt(M["sum_force_error2_contact"] / nc)) if nc > 0 else None,
            "contact_seconds": nc * Ts,
            "controller_energy_max": M["work_max"],
            "energy_bound": flywheel_energy_bound(d),
            "flywheel_min_speed": {n: M[f"min_xf_{n}"] for n in ("L1", "L2", "E1", "E2")},
            "saturated_fraction": M["saturated_samples"] / Ntot,
            "finite": bool(np.all(np.isfinite(Xm[:, j]))),
        })
    return out


def robustness_study(design, believed: list, duration: float | None = None, jit: bool = True,
                     threads: int = 2) -> list:
    """:func:`batch_metrics` of ``design`` with each believed-parameter dict of ``believed``.

    The runs share the plant (the design's identified parameters, the truth) and the scenario;
    only the controller's believed values (``[uncertainty]``) change, e.g. drawn by
    :func:`believed_samples`.
    """
    return batch_metrics([design.replace(believed=b) for b in believed], duration, jit, threads)
