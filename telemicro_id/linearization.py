"""Identified models as python-control state spaces: the master (2)-(4) and the LuGre slave (5)-(6)
linearised in one of LuGre's two regimes.

The matrices are the CasADi Jacobians of the very right-hand sides the fits use
(:func:`telemicro_id.models.master_rhs`, :func:`~telemicro_id.models.slave_rhs`); nothing of the
dynamics is written again here.

* master: already linear, ``theta'' = -a*theta' + k*v + L_eff/J*F1`` (states theta, omega).
* slave, ``"presliding"``: at rest the bristles deflect with the stage (z' = q2' at z = 0, eq. (6)),
  so the LuGre force is sigma0*q2 + (sigma1 + sigma2)*q2': the bristle stiffness sigma0 acts in
  parallel with K2 and sigma1 adds to the damping (states q2, q2dot; the mode z - q2 is constant
  and dropped).
* slave, ``"sliding"``: in steady sliding the bristles sit at their steady deflection and F_H is
  the Coulomb/Stribeck level plus sigma2*q2' (eq. (6)); the level is a constant force (removed:
  it shifts the operating point, not the dynamics) and sigma2 stays, so the slave is (5) with
  B2 + sigma2 and K2 (states q2, q2dot).

Inputs are the model's (voltage [V] and the external force [N]), the output its measurement.
"""
from __future__ import annotations

from pathlib import Path

import casadi as ca
import numpy as np

from telemicro_contract.errors import InputError

from .models import master_model, master_rhs, slave_model, slave_rhs
from .parameters import ParameterSet, load_parameters

__all__ = ["REGIMES", "SIGNAL_UNITS", "linearize", "state_space_matrices"]

#: The slave's linearisation regimes.
REGIMES = ("presliding", "sliding")
#: Units of the models' inputs and outputs.
SIGNAL_UNITS = {"voltage": "V", "F1": "N", "F2": "N", "angle": "rad", "position": "m"}


def _jacobians(rhs, params: dict, nx: int, nu: int) -> tuple[np.ndarray, np.ndarray]:
    x, u = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
    f = rhs(x, u, params)
    jac = ca.Function("linearization", [x, u], [ca.jacobian(f, x), ca.jacobian(f, u)])
    A, B = jac(np.zeros(nx), np.zeros(nu))
    return np.array(A, float), np.array(B, float)


def state_space_matrices(params: ParameterSet, regime: str = "presliding") -> dict:
    """``A, B, C, D`` and the state, input and output names of the linearised model.

    Parameters
    ----------
    params : ParameterSet
        Master or slave parameters (SI, docs/model_notes.md).
    regime : {"presliding", "sliding"}, optional
        The slave's LuGre regime (module docstring); the master is linear and ignores it.

    Returns
    -------
    dict
        ``A, B, C, D`` (numpy arrays), ``states`` (names with units), ``inputs``, ``outputs``
        (names) and ``units`` of each.
    """
    if regime not in REGIMES:
        raise InputError(f"regime {regime!r}: expected one of {list(REGIMES)}")
    p = {n: float(params[n]) for n in params.names}
    if params.model == "master":
        model = master_model()
        A, B = _jacobians(master_rhs, p, 2, 2)
        states = ["theta [rad]", "omega [rad/s]"]
    else:
        model = slave_model()
        if regime == "sliding":
            p = {**p, "sigma0": 0.0, "sigma1": 0.0}  # F_H = level + sigma2*q2': the level is a constant
        A3, B3 = _jacobians(slave_rhs, p, 3, 2)
        if regime == "presliding":
            T = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])  # z = q2: the bristles move with the stage
            A, B = A3[:2] @ T, B3[:2]
        else:
            A, B = A3[:2, :2], B3[:2]
        states = ["q2 [m]", "q2dot [m/s]"]
    C = np.zeros((1, A.shape[0]))
    C[0, 0] = 1.0
    return {"A": A, "B": B, "C": C, "D": np.zeros((1, B.shape[1])), "states": states,
            "inputs": list(model.inputs), "outputs": list(model.outputs),
            "units": {"states": [s.split()[1][1:-1] for s in states],
                      "inputs": [SIGNAL_UNITS[n] for n in model.inputs],
                      "outputs": [SIGNAL_UNITS[n] for n in model.outputs]}}


def linearize(params: ParameterSet | str | Path, regime: str = "presliding"):
    """The identified master or slave as a :class:`control.StateSpace` (continuous time).

    Parameters
    ----------
    params : ParameterSet or str or Path
        The parameters, or a parameter file (``telemicro-id fit`` JSON, TOML).
    regime : {"presliding", "sliding"}, optional
        Slave: LuGre's bristle stiffness sigma0 in parallel with K2 and sigma1 + sigma2 as
        damping (presliding, default), or the Coulomb level removed and sigma2 kept (sliding).

    Returns
    -------
    control.StateSpace
        Inputs ``voltage`` [V] and ``F1`` / ``F2`` [N], output ``angle`` [rad] or ``position`` [m];
        :func:`control.bode_plot`, :func:`control.margin`, :func:`control.step_response` apply.

    Examples
    --------
    >>> import control
    >>> from telemicro_id import linearize, paper_parameters
    >>> G = linearize(paper_parameters("slave"), "presliding")
    >>> round(float(control.dcgain(G)[0, 0]) * 1e6, 3)  # um/V: K'/(K2 + sigma0)
    0.627
    """
    import control

    if not isinstance(params, ParameterSet):
        params = load_parameters(params)
    m = state_space_matrices(params, regime)
    name = params.model if params.model == "master" else f"slave_{regime}"
    return control.ss(m["A"], m["B"], m["C"], m["D"], inputs=m["inputs"], outputs=m["outputs"],
                      states=[s.split()[0] for s in m["states"]], name=name)


def model_mat(params: ParameterSet, regime: str = "presliding", report: dict | None = None) -> dict:
    """The variables of a MATLAB model file: ``A, B, C, D``, names and units, and the parameters.

    ``parameters`` becomes a struct with one struct per parameter: ``value``, ``unit``, ``std``
    and ``ci95`` (NaN where the fit did not estimate them: fixed or not identifiable), ``status``.
    In MATLAB: ``m = load('M.mat'); sys = ss(m.A, m.B, m.C, m.D, 'InputName', m.InputName, ...)``.

    Parameters
    ----------
    params : ParameterSet
        The parameters.
    regime : {"presliding", "sliding"}, optional
        The slave's regime (:func:`state_space_matrices`).
    report : dict, optional
        The ``telemicro-id fit`` JSON (for std, intervals and status).

    Returns
    -------
    dict
        Ready for :func:`scipy.io.savemat`.
    """
    from telemicro_contract import __version__

    m = state_space_matrices(params, regime)
    fitted = (report or {}).get("parameters", {})
    nan = float("nan")
    pars = {}
    for n in params.names:
        entry = fitted.get(n, {}) if isinstance(fitted.get(n), dict) else {}
        ci = entry.get("ci95") or [nan, nan]
        pars[n] = {"value": float(params[n]), "unit": params.spec[n].unit,
                   "std": nan if entry.get("std") is None else float(entry["std"]),
                   "ci95": np.array(ci, float), "status": str(entry.get("status", "given"))}
    cell = lambda xs: np.array(list(xs), dtype=object)  # noqa: E731 - a MATLAB cell array of strings
    return {"A": m["A"], "B": m["B"], "C": m["C"], "D": m["D"],
            "StateName": cell(s.split()[0] for s in m["states"]), "StateUnit": cell(m["units"]["states"]),
            "InputName": cell(m["inputs"]), "InputUnit": cell(m["units"]["inputs"]),
            "OutputName": cell(m["outputs"]), "OutputUnit": cell(m["units"]["outputs"]),
            "model": params.model, "regime": regime if params.model == "slave" else "linear",
            "parameters": pars, "telemicro_version": __version__}
