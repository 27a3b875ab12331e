"""Virtual flywheels of the NSD structure (32)-(34) with an energy-exact discrete update.

Each flywheel ``i`` stores the kinetic energy E_i = M_f*xdot_f^2/2.  Over one sample of length Ts
the controller draws the power d_i (the flywheel's force term times the velocity it multiplies in
(32)), so that continuous time gives dE_i/dt = -d_i.  Updating the *speed* with an explicit rule
(xdot+ = xdot + Ts*T_f/M_f) would create or destroy energy of order Ts^2 every sample; instead the
*energy* is updated, E_i+ = E_i - Ts*lambda_i*d_i, and the speed is its signed root, so the ledger

    E_i(k+1) - E_i(k) = -Ts * lambda_i * d_i(k)

holds to rounding at every sample.  ``lambda_i`` in [0, 1] scales the flywheel's term down in the
single sample in which it would otherwise draw more than the flywheel holds (E_i+ >= 0 always), and
the controller applies exactly ``lambda_i`` times the term, so the energy it delivers is the energy
the flywheel gave.

Every function works on floats and on CasADi SX symbols.
"""
from __future__ import annotations

import casadi as ca

__all__ = ["switch_factor", "flywheel_energy", "flywheel_update", "in_region"]


def switch_factor(xdot, f_o):
    """g(xdot)*xdot of (34): 1 when |xdot| > f_o, |xdot|/f_o below (0 at xdot = 0).

    g(x) = 1/x for |x| > f_o, sgn(x)/f_o for 0 < |x| <= f_o and 1/f_o at 0, so the product that
    multiplies every flywheel term is min(1, |x|/f_o): the flywheel is fully ON above its
    threshold and fades out linearly as it empties.

    Parameters
    ----------
    xdot : float or casadi.SX
        Flywheel speed [m/s].
    f_o : float or casadi.SX
        Threshold of g(.) [m/s].
    """
    return ca.fmin(1.0, ca.fabs(xdot) / f_o)


def flywheel_energy(xdot, M_f):
    """Kinetic energy M_f*xdot^2/2 of a flywheel.

    Parameters
    ----------
    xdot : float or casadi.SX
        Flywheel speed [m/s].
    M_f : float or casadi.SX
        Flywheel inertia [kg].
    """
    return 0.5 * M_f * xdot * xdot


def flywheel_update(xdot, M_f, demand, Ts):
    """Energy-exact update of one flywheel for one sample.

    Parameters
    ----------
    xdot : flywheel speed at the start of the sample [m/s]
    M_f : flywheel inertia [kg]
    demand : power the controller wants to draw from it this sample [W] (negative: it charges)
    Ts : sample time [s]

    Returns
    -------
    xdot_next, lam, drawn
        Next speed (same sign as ``xdot``; positive when it was 0), the fraction ``lam`` of the
        demand granted, and the energy drawn Ts*lam*demand [J]; E(xdot_next) = E(xdot) - drawn.
    """
    E = flywheel_energy(xdot, M_f)
    want = Ts * demand
    lam = ca.if_else(want > E, E / ca.fmax(want, 1e-300), 1.0)
    drawn = lam * want
    E_next = ca.fmax(E - drawn, 0.0)
    sign = ca.if_else(xdot < 0, -1.0, 1.0)
    return sign * ca.sqrt(2.0 * E_next / M_f), lam, drawn


def in_region(xdot, M_f, f_o, bound, V, gamma, delta_v):
    """Switching regions C1 (41) and C2 (47): 1 when M_f*xdot^2/2 > M_f*f_o^2/2 + 2*bound*sqrt(V)/(gamma*delta_v).

    ``bound`` is F_E_hat_max for C1 and A_max for C2; ``V`` is the Lyapunov function (23).

    Parameters
    ----------
    xdot : float or casadi.SX
        Flywheel speed [m/s].
    M_f : float or casadi.SX
        Flywheel inertia [kg].
    f_o : float or casadi.SX
        Threshold [m/s].
    bound : float or casadi.SX
        F_E_hat_max [N] (41) or A_max [N] (47).
    V : float or casadi.SX
        Lyapunov function (23) [J].
    gamma : float or casadi.SX
        Decay rate [1/s].
    delta_v : float or casadi.SX
        Factor of (43) [sqrt(kg)].
    """
    lhs = flywheel_energy(xdot, M_f)
    rhs = flywheel_energy(f_o, M_f) + 2.0 * bound * ca.sqrt(ca.fmax(V, 0.0)) / (gamma * delta_v)
    return ca.if_else(lhs > rhs, 1.0, 0.0)
