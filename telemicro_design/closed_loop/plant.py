"""The true plant of the closed-loop simulation (section 9): master, slave, operator and wall.

The plant is the master (eqs. (2)-(4)) and the LuGre slave (eqs. (5)-(6)) of :mod:`telemicro_id.models`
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
``plant_step(x[5], volt[2], t) -> (x_next[5], meas[4])``, x = :data:`PLANT_STATE_NAMES` (for a slave
of the model family, docs/model_family.md, x = :func:`plant_state_names` of ``design.structure``:
the member's bristle and creep states follow, and the slave is that member's ``slave_model``),
``meas`` = :data:`~telemicro_contract.signals.MEAS_NAMES` *at the end of the step* (time t + Ts,
the controller's next input); ``plant_measure(x, t) -> meas`` gives the first measurement.
The scenario's values come from ``design.scenario``, validated when the design was loaded
(:data:`telemicro_contract.sections.SCENARIO`).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

from telemicro_contract.signals import PLANT_STATE_NAMES, plant_state_names
from telemicro_id.models import master_model, rosenbrock_step, slave_model

__all__ = ["PLANT_STATE_NAMES", "plant_state_names", "plant_function", "plant_measure", "plant_initial_state"]


def _target(t, rows):
    """theta*(t) [rad]: the angle of the last row with t_start <= t (0 before the first)."""
    out = 0.0
    for t0, _t1, deg in rows:
        out = ca.if_else(t >= float(t0) - 1e-12, math.radians(float(deg)), out)
    return out


def _plant_parts(design):
    sc = design.scenario
    m, s = design.master, design.slave
    L = m["L_eff"]
    pm = ca.DM(m.vector())
    ps = ca.DM(s.vector())
    structure = design.structure  # the slave's family member: N elements, K_quad, creep
    fm, fs = master_model().rhs, slave_model(structure=structure).rhs
    ns = len(structure.states)

    def forces(x, theta_star):
        F1 = sc["human_K"] * L * (theta_star - x[0]) - sc["human_B"] * L * x[1]
        F2 = -sc["wall_stiffness"] * ca.fmax(0.0, x[2] - sc["wall_position"])
        return F1, F2

    # master + operator and slave + wall are decoupled within a sample (voltages held), so each
    # gets its own composite right-hand side and RODAS3 step (2x2 and 3x3 linear systems)
    Ts, n_sub = float(design.sample_time), int(sc["plant_substeps"])
    xm, um = ca.SX.sym("x", 2), ca.SX.sym("u", 2)   # u = [master voltage, theta*]
    xs, us = ca.SX.sym("x", ns), ca.SX.sym("u", 1)  # u = [slave voltage]
    p0 = ca.SX.sym("p", 0)
    F1, _ = forces(ca.vertcat(xm, 0.0, 0.0, 0.0), um[1])
    _, F2 = forces(ca.vertcat(0.0, 0.0, xs[0]), 0.0)
    rhs_m = ca.Function("master_operator_rhs", [xm, um, p0], [fm(xm, ca.vertcat(um[0], F1), pm)])
    rhs_s = ca.Function("slave_wall_rhs", [xs, us, p0], [fs(xs, ca.vertcat(us[0], F2), ps)])
    step_m = rosenbrock_step(rhs_m, Ts, n_sub)
    step_s = rosenbrock_step(rhs_s, Ts, n_sub)

    def step(x, u, _p):
        none = ca.DM.zeros(0, 1)
        return ca.vertcat(step_m(x[0:2], ca.vertcat(u[0], u[2]), none), step_s(x[2:2 + ns], u[1], none))

    return sc, forces, step


def plant_measure(design) -> ca.Function:
    """``plant_measure(x, t) -> meas`` = [theta, q2, F1, F2] of the plant state x at time t.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    """
    sc, forces, _ = _plant_parts(design)
    x = ca.SX.sym("x", len(plant_state_names(design.structure)))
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
        ``x`` = [theta, omega, q2, q2dot, z] (then z_2 ... z_N, w_cr_1 ... for a family member,
        :func:`plant_state_names`), ``volt`` = [master V, slave V] held over the sample,
        ``t`` = time at the start of the sample; ``meas`` is [theta, q2, F1, F2] at t + Ts.
    """
    sc, forces, step = _plant_parts(design)
    Ts = float(design.sample_time)
    x = ca.SX.sym("x", len(plant_state_names(design.structure)))
    volt = ca.SX.sym("volt", 2)
    t = ca.SX.sym("t")
    x_next = step(x, ca.vertcat(volt, _target(t, sc["targets"])), ca.DM.zeros(0, 1))
    F1, F2 = forces(x_next, _target(t + Ts, sc["targets"]))
    meas = ca.vertcat(x_next[0], x_next[2], F1, F2)
    return ca.Function("plant_step", [x, volt, t], [x_next, meas], ["x", "volt", "t"], ["x_next", "meas"])


def plant_initial_state(design) -> np.ndarray:
    """Plant at rest at ``scenario.initial_angle_deg`` with the slave at its matching position.

    Parameters
    ----------
    design : telemicro_design.design.Design

    Returns
    -------
    numpy.ndarray
        x at t = 0, :func:`plant_state_names` of the design's slave (bristles and creep elements
        at rest: z_i = 0, w_j = q2).
    """
    sc = design.scenario
    th = math.radians(float(sc["initial_angle_deg"]))
    q2 = design.k_p * design.master["L_eff"] * th
    s = design.structure
    return np.array([th, 0.0, q2, 0.0, 0.0] + [0.0] * (s.elements - 1) + [q2] * s.creep)
