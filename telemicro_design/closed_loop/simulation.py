"""Closed-loop simulation of section 9: the sampled controller on the true plant, in chunks of a
CasADi ``mapaccum`` (docs/closed_loop.md).

:func:`closed_loop_step` is one sample of controller then plant
(:mod:`telemicro_design.controller`, :mod:`telemicro_design.closed_loop.plant`); :func:`simulate`
runs it for the scenario's duration and returns a :class:`SimulationResult`.
"""
from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from telemicro_contract.errors import InputError

from ..controller import (CMD_NAMES, DIAG_NAMES, MEAS_NAMES, controller_function, controller_initial_state,
                          controller_parameters, parameter_names, state_names)
from .plant import plant_function, plant_initial_state, plant_measure, plant_state_names

__all__ = ["ScenarioError", "closed_loop_step", "SimulationResult", "simulate", "CHUNK"]


class ScenarioError(InputError):
    """A simulation request does not fit the design (duration, a batch of designs); the message
    names the value and the fix."""


def closed_loop_step(design, parameter_input: bool = False) -> ca.Function:
    """``loop_step(X, t) -> (X_next, Y)``: controller then plant for one sample.

    X = [plant x (5, or :func:`plant_state_names` of the design's slave); controller state; meas (4)],
    Y = [plant x; meas; cmd; diag] at time t.
    The controller's believed parameters are constants of the returned function, or, with
    ``parameter_input=True``, a third input ``par`` (:func:`controller_parameters`), so that one
    compiled loop serves every controller design on the same plant and scenario.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    parameter_input : bool, optional
        Take the controller parameters as a third input ``par`` instead of constants.
    """
    ctrl = controller_function(design.structure)
    plant = plant_function(design)
    nc, nx = len(state_names(design.structure)), len(plant_state_names(design.structure))
    X = ca.SX.sym("X", nx + nc + 4)
    t = ca.SX.sym("t")
    par = (ca.SX.sym("par", len(parameter_names(design.structure))) if parameter_input
           else ca.DM(controller_parameters(design)))
    x, cs, meas = X[:nx], X[nx:nx + nc], X[nx + nc:]
    cmd, cs_next, diag = ctrl(meas, cs, par)
    x_next, meas_next = plant(x, cmd[2:4], t)
    ins, names = ([X, t, par], ["X", "t", "par"]) if parameter_input else ([X, t], ["X", "t"])
    return ca.Function("loop_step", ins, [ca.vertcat(x_next, cs_next, meas_next),
                                          ca.vertcat(x, meas, cmd, diag)], names, ["X_next", "Y"])


@dataclass
class SimulationResult:
    """Time series of one closed-loop run (row k = sample k at time ``time[k]``).

    Attributes
    ----------
    time : (N,) s
    plant : dict of (N,) arrays, :func:`plant_state_names` (state at the sample, before the step)
    plant_next : (N, nx) plant state after the step (for exact work of the held forces)
    controller_state : dict of (N,) arrays, :func:`state_names`, the controller state after the sample
    meas, cmd, diag : dict of (N,) arrays, named by MEAS_NAMES, CMD_NAMES, DIAG_NAMES
    design : the design simulated
    wall_seconds : wall-clock time of the run, compilation included
    scenario : dict
        The scenario of the run (``design.scenario``).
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
#: CasADi's shell compiler keeps its jit_tmp*.c/.so until the function is destroyed; a worker that is
#: killed (a task over its timeout, a pool shut down) never destroys it, so they go to the temporary
#: directory, not into the current one.
_JIT_OPTIONS = {"jit": True, "compiler": "shell",
                "jit_options": {"flags": ["-O3", "-march=native"], "verbose": False,
                                "directory": tempfile.gettempdir()}}


def _plant_key(design, kind: str, jit: bool, n: int = 1):
    """Cache key: what the compiled loop bakes in (plant truth, scenario, Ts), not the controller."""
    return (kind, tuple(design.master.vector()), tuple(design.slave.vector()), design.k_p,
            design.k_f, float(design.sample_time), repr(sorted(design.scenario.items())), jit, n)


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


def simulate(design, duration: float | None = None, jit: bool = False) -> SimulationResult:
    """Simulate the closed loop of section 9 for ``duration`` seconds (default: the scenario's).

    The whole run is one CasADi ``mapaccum`` over the sampled loop (:func:`closed_loop_step`),
    evaluated in one call.

    Parameters
    ----------
    design : telemicro_design.design.Design
    duration : float, optional
        Seconds to simulate [s]; default ``scenario.duration`` (15 s).
    jit : bool
        Compile the loop to C first (CasADi JIT with the shell compiler, ~2 s once per plant and
        scenario; the controller parameters are an input, so designs that differ only in the
        controller share it).  About 5x faster per run; see benchmarks/bench_closed_loop.py.

    Returns
    -------
    SimulationResult
    """
    t0 = time.perf_counter()
    sc = design.scenario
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
    nm, nc = len(MEAS_NAMES), len(CMD_NAMES)
    plant_names = plant_state_names(design.structure)
    nx = len(plant_names)
    i = 0
    plant = {n: Ys[i + j] for j, n in enumerate(plant_names)}; i += nx
    meas = {n: Ys[i + j] for j, n in enumerate(MEAS_NAMES)}; i += nm
    cmd = {n: Ys[i + j] for j, n in enumerate(CMD_NAMES)}; i += nc
    diag = {n: Ys[i + j] for j, n in enumerate(DIAG_NAMES)}
    if not np.all(np.isfinite(X)) or n < N:
        bad = int(np.argmax(~np.all(np.isfinite(Xs), axis=0)))
        raise RuntimeError(f"closed-loop simulation of {getattr(design, 'name', '<design>')} "
                           f"produced non-finite values at t = {tk[bad]:.4f} s: the loop is unstable "
                           "for this design (check the gains, the filters and the sample time)")
    return SimulationResult(time=tk, plant=plant, plant_next=Xs[:nx].T,
                            controller_state={n: Xs[nx + j] for j, n in enumerate(state_names(design.structure))},
                            meas=meas, cmd=cmd,
                            diag=diag, design=design, wall_seconds=time.perf_counter() - t0,
                            scenario=sc)
