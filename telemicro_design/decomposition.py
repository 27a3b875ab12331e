"""Locked/shape decomposition of the scaled teleoperator, eqs. (15)-(19).

The master in scaled coordinates (eq. (8)) is (1/k_f)(M1*Q1'' + B1*Q1') = (T1 + F1)/k_f and the slave
(5) is M2*q2'' + B2*q2' + K2*q2 + F_H = T2 + F2.  The transformation (17)-(18)

    [V_L; qE'] = S [Q1'; q2'],   S = [[x, y], [1, -1]],
    x = (M1/k_f)/(M1/k_f + M2),  y = M2/(M1/k_f + M2)

diagonalises the inertia: S^-T diag(M1/k_f, M2) S^-1 = diag(M_L, M_E).  Forces transform with
S^-T: T_L = T1/k_f + T2 and T_E = (T1*M2 - M1*T2)/(M1 + k_f*M2), and back with S^T:
T1/k_f = x*T_L + T_E, T2 = y*T_L - T_E.

Every function works on floats and on CasADi symbols alike, so the controller and the checks
share these formulas.

Paper inconsistency (reported by :func:`shape_damping_as_printed`): eq. (19) prints
B_E = B1*B2/(B1 + k_f*B2), but S^-T diag(B1/k_f, B2) S^-1 gives
B_E = (k_f*B1*M2^2 + B2*M1^2)/(M1 + k_f*M2)^2; the two agree only when B1/M1 = B2/M2.  With
Table IV's values they are 337.4 and 667.8 N s/m.  The toolkit uses the derived value.
"""
from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Decomposition", "decompose", "shape_damping_as_printed", "to_locked_shape", "to_master_slave"]


@dataclass(frozen=True)
class Decomposition:
    """Coefficients of the decomposed dynamics (19) for given M1, B1, M2, B2, k_f.

    Attributes
    ----------
    M_L, B_L : locked-system inertia and damping, eq. (16)
    M_E, B_E : shape-system inertia [kg] and damping [N*s/m], eq. (19)
    B_LE : coupling damping (= B_EL), eq. (19)
    x, y : entries of S, eq. (18)
    k_f : force scaling
    K_E_factor : K_E = -K_E_factor * K_L, K_E_factor = M1/(M1 + k_f*M2), eq. (19)
    """

    M_L: object
    B_L: object
    M_E: object
    B_E: object
    B_LE: object
    x: object
    y: object
    k_f: object
    K_E_factor: object

    @property
    def S(self):
        """The transformation S of eq. (17) as a nested list [[x, y], [1, -1]]."""
        return [[self.x, self.y], [1.0, -1.0]]


def decompose(M1, B1, M2, B2, k_f=1.0) -> Decomposition:
    """Decomposition (15)-(19) of the scaled master (M1, B1) and slave (M2, B2) linear parts.

    Parameters
    ----------
    M1 : float
        Scaled master inertia [kg].
    B1 : float
        Scaled master damping [N*s/m].
    M2 : float
        Slave inertia [kg].
    B2 : float
        Slave damping [N*s/m].
    k_f : float
        Force scale of eq. (7).
    """
    m1 = M1 / k_f
    M_L = m1 + M2
    den = M1 + k_f * M2
    return Decomposition(
        M_L=M_L,
        B_L=B1 / k_f + B2,
        M_E=M1 * M2 / den,
        B_E=(k_f * B1 * M2 ** 2 + B2 * M1 ** 2) / den ** 2,
        B_LE=(B1 * M2 - M1 * B2) / den,
        x=m1 / M_L,
        y=M2 / M_L,
        k_f=k_f,
        K_E_factor=M1 / den,
    )


def shape_damping_as_printed(M1, B1, M2, B2, k_f=1.0):
    """B_E as eq. (19) prints it, B1*B2/(B1 + k_f*B2), for the consistency report.

    Parameters
    ----------
    M1 : float
        Scaled master inertia [kg].
    B1 : float
        Scaled master damping [N*s/m].
    M2 : float
        Slave inertia [kg].
    B2 : float
        Slave damping [N*s/m].
    k_f : float
        Force scale of eq. (7).
    """
    return B1 * B2 / (B1 + k_f * B2)


def to_locked_shape(d: Decomposition, Q1dot, q2dot):
    """(V_L, qE') = S (Q1', q2'), eq. (17).

    Parameters
    ----------
    d : Decomposition
        From :func:`decompose`.
    Q1dot : float or casadi.SX
        Scaled master velocity [m/s].
    q2dot : float or casadi.SX
        Slave velocity [m/s].
    """
    return d.x * Q1dot + d.y * q2dot, Q1dot - q2dot


def to_master_slave(d: Decomposition, T_L, T_E):
    """(T1, T2) from (T_L, T_E) through S^T (the inverse of S^-T): T1 = k_f*(x*T_L + T_E), T2 = y*T_L - T_E.

    Parameters
    ----------
    d : Decomposition
        From :func:`decompose`.
    T_L : float or casadi.SX
        Locked-system force [N].
    T_E : float or casadi.SX
        Shape-system force [N].
    """
    return d.k_f * (d.x * T_L + T_E), d.y * T_L - T_E
