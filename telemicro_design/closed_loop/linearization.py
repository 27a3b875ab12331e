"""The sampled closed loop linearised at rest, as a discrete python-control state space, for
frequency-domain study (Bode, Nyquist, margins) of a design.

One sample is the controller step of :mod:`telemicro_design.controller` (the very function the
runtime compiles) followed by the master (2)-(4) and the LuGre slave (5)-(6) stepped over Ts with
the voltages and the external forces held (:meth:`telemicro_id.models.Model.step`).  The state is
the plant's [theta, omega, q2, q2dot, z] and the controller's (:data:`STATE_NAMES`), each followed
by a family member's further states (docs/model_family.md); the inputs
are the operator's force F1 [N] at the handle and the environment's force F2 [N] on the slave
(the operator and the wall of the simulation are left out: they are the ports the loop is
studied from); the outputs are the master position in the slave's space Q1 = k_p*L_eff*theta [m]
(eq. (7)), the slave position q2 [m] and the master command T1 [N] (the force the operator feels).

The Jacobians are taken by CasADi at rest with the flywheels at their initial speeds: the LuGre
terms are then in their presliding regime (z' = q2'), the flywheel terms (34), quadratic in the
velocities, drop out (the four flywheel speeds are constant modes at z = 1) and the direct PD
terms of (21), (29) with the decomposition (15)-(19) remain.  The flywheel speeds and the
controller's first-sample flag do not act on the rest there and are dropped.  Three modes stay at
z = 1: the locked position when K_L_des = 0 (the pair goes where the operator pushes it), and the
plant's and the observer's bristle deflection relative to the position (presliding, z - q2 is
constant).  With ``cut="slave_voltage"`` the
slave's voltage is an input and the controller's slave voltage an output: the loop broken at the
slave's actuator, whose negative is the loop gain for a Nyquist plot.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from telemicro_contract.errors import InputError
from telemicro_contract.signals import STATE_NAMES, plant_state_names, state_names
from telemicro_id.models import master_model, slave_model

from ..controller import controller_function, controller_initial_state, controller_parameters

__all__ = ["CUTS", "linearize_loop", "loop_gain", "loop_margins"]

#: Where the loop may be broken.
CUTS = (None, "slave_voltage")


def _loop_sample(design, cut):
    """``(X, F, u) -> (X_next, y)`` of one sample of the loop (``u``: the cut's input)."""
    Ts = float(design.sample_time)
    step_m, step_s = master_model().step(Ts), slave_model(structure=design.structure).step(Ts)
    pm, ps = ca.DM(design.master.vector()), ca.DM(design.slave.vector())
    ctrl = controller_function(design.structure)
    par = ca.DM(controller_parameters(design))
    nc, nx = len(state_names(design.structure)), len(plant_state_names(design.structure))
    X, F, u = ca.SX.sym("X", nx + nc), ca.SX.sym("F", 2), ca.SX.sym("u", 1 if cut else 0)
    xm, xs, c = X[0:2], X[2:nx], X[nx:]
    meas = ca.vertcat(xm[0], xs[0], F[0], F[1])
    cmd, c_next, _ = ctrl(meas, c, par)
    v_slave = u[0] if cut else cmd[3]
    X_next = ca.vertcat(step_m(xm, ca.vertcat(cmd[2], F[0]), pm), step_s(xs, ca.vertcat(v_slave, F[1]), ps), c_next)
    Q1 = design.k_p * design.master["L_eff"] * xm[0]
    y = ca.vertcat(Q1, xs[0], cmd[0], *([cmd[3]] if cut else []))
    return X, ca.vertcat(F, u), X_next, y


def linearize_loop(design, cut: str | None = None):
    """The design's sampled closed loop, linearised at rest, as a discrete :class:`control.StateSpace`.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design (its identified plant is the truth, its believed parameters the controller's).
    cut : {None, "slave_voltage"}, optional
        Break the loop at the slave's voltage (an extra input ``v_slave`` [V] and output
        ``v_slave_cmd`` [V]).

    Returns
    -------
    control.StateSpace
        ``dt = design.sample_time``; inputs ``F1``, ``F2`` [N] (+ ``v_slave``); outputs ``Q1``,
        ``q2`` [m] and ``T1`` [N] (+ ``v_slave_cmd``).
    """
    import control

    if cut not in CUTS:
        raise InputError(f"cut={cut!r}: expected one of {list(CUTS)}")
    X, U, X_next, y = _loop_sample(design, cut)
    jac = ca.Function("loop_linearization", [X, U],
                      [ca.jacobian(X_next, X), ca.jacobian(X_next, U), ca.jacobian(y, X), ca.jacobian(y, U)])
    nx = len(plant_state_names(design.structure))
    x0 = np.concatenate([np.zeros(nx), controller_initial_state(design)])
    x0[nx + STATE_NAMES.index("primed")] = 1.0  # past the first sample
    A, B, C, D = (np.array(m, float) for m in jac(x0, np.zeros(U.shape[0])))
    names = [*plant_state_names(design.structure), *state_names(design.structure)]
    keep = [i for i, n in enumerate(names) if not (n.startswith("xf_") or n == "primed")]
    drop = [i for i in range(len(names)) if i not in keep]
    # at rest the flywheel speeds and the 'primed' flag do not act on the rest (checked): drop them
    assert not (A[np.ix_(keep, drop)].any() or A[np.ix_(drop, keep)].any() or C[:, drop].any() or B[drop].any())
    A, B, C = A[np.ix_(keep, keep)], B[keep], C[:, keep]
    inputs = ["F1", "F2"] + (["v_slave"] if cut else [])
    outputs = ["Q1", "q2", "T1"] + (["v_slave_cmd"] if cut else [])
    return control.ss(A, B, C, D, float(design.sample_time), inputs=inputs, outputs=outputs,
                      states=[names[i] for i in keep], name=f"{design.name}_loop" + (f"_cut_{cut}" if cut else ""))


def loop_gain(design):
    """The loop gain at the slave's actuator, L = -v_slave_cmd/v_slave with F1 = F2 = 0 (discrete).

    Its Nyquist curve and :func:`control.stability_margins` give the design's gain and phase
    margins at the slave's voltage.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.

    Returns
    -------
    control.StateSpace
        SISO, ``dt = design.sample_time``.
    """
    G = linearize_loop(design, cut="slave_voltage")
    return -G[3, 2]


def loop_margins(design, points: int = 4000) -> dict:
    """Gain and phase margins of :func:`loop_gain` from its frequency response.

    Taken on a log grid from 0.1 rad/s to just below the Nyquist frequency pi/Ts with
    :func:`control.stability_margins` on the frequency response (the polynomial method is
    unreliable with the loop's poles at z = 1).

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    points : int, optional
        Frequencies on the grid.

    Returns
    -------
    dict
        ``gain_margin`` (factor), ``gain_margin_db``, ``phase_margin_deg``, ``stability_margin``
        (smallest distance of the Nyquist curve to -1), ``gain_crossover_hz``,
        ``phase_crossover_hz``.
    """
    import control

    L = loop_gain(design)
    w = np.logspace(-1.0, np.log10(np.pi / float(design.sample_time)) - 1e-3, int(points))
    gm, pm, sm, w_pc, w_gc, _ = control.stability_margins(control.frd(L, w))
    return {"gain_margin": float(gm), "gain_margin_db": float(20 * np.log10(gm)), "phase_margin_deg": float(pm),
            "stability_margin": float(sm), "gain_crossover_hz": float(w_gc / (2 * np.pi)),
            "phase_crossover_hz": float(w_pc / (2 * np.pi))}
