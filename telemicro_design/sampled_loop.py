"""The sampled closed loop at Ts: the gate's checks on the loop that actually runs.

The paper's conditions (:mod:`telemicro_design.passivity`) are continuous-time statements about
the design; the rig runs the controller once per sample time Ts with the voltages held in
between.  A design can meet every one of them and still not work at Ts: Kp = 1e308 passes all
22, and the sampled loop then chatters between the voltage limits every cycle.  Two checks on
the one-sample map the runtime executes (:func:`telemicro_design.closed_loop.closed_loop_step`:
controller step, then the plant of the scenario with its operator and wall), with the identified
parameters (the plant as fitted):

=======================  ==========  ====================================================
id                       equation    inequality (lhs ? rhs)
=======================  ==========  ====================================================
``sampled_stability``    Ts          every eigenvalue of dX_next/dX off the unit circle inside it,
                                     at the scenario's initial state
``actuator_saturation``  scenario    fraction of samples at a voltage limit
                                     <= [options] saturation_duty_max (default 0.05)
=======================  ==========  ====================================================

``sampled_stability``: the spectral radius of the Jacobian of the sampled loop (plant, controller
state and held measurement) at the scenario's initial state, the controller primed (after its
first sample, so that the velocity estimates are in the loop).  The four flywheel speeds are
neutral there (eigenvalue exactly 1: energy tanks with no power flowing), and so is the LuGre
observer at zero velocity: eigenvalues within 1e-9 of the unit circle count as on it, and the check
is the largest modulus off it (lhs) < 1, its margin how far the slowest mode is inside; the message
gives the spectral radius rho too.
A Jacobian that is not finite (gains that overflow) fails.

``actuator_saturation``: :func:`telemicro_design.closed_loop.simulate` of the nominal scenario
(``[scenario]``, 15 s by default), and the fraction of its samples in which the controller's
saturation clamped a voltage (``cmd["saturated"]``); a simulation that diverges fails.

A new check is one function ``(design) -> Check`` and one row of :data:`CHECKS`; they run after
the paper's 22 in :func:`telemicro_design.passivity.check_design` (``sampled=False`` leaves them
out).
"""
from __future__ import annotations

import math

import casadi as ca
import numpy as np

__all__ = ["CHECKS", "CHECK_IDS", "SATURATION_DUTY_MAX", "UNIT_CIRCLE_TOL", "sampled_jacobian", "spectral_radius",
           "check_sampled_stability", "check_actuator_saturation", "sampled_checks"]

#: Default largest fraction of the nominal scenario's samples at a voltage limit ([options] saturation_duty_max).
SATURATION_DUTY_MAX = 0.05
#: Eigenvalues within this of the unit circle count as on it (the neutral flywheel modes).
UNIT_CIRCLE_TOL = 1e-9

_JACOBIAN: dict = {}


def _check(cid, equation, lhs, relation, rhs, message):
    """A gate ``Check`` (identified parameters) of ``lhs relation rhs``."""
    from telemicro_contract.conditions import compare

    from .passivity.checks import Check

    return Check.of(compare(cid, equation, lhs, relation, rhs, message), "identified")


def sampled_jacobian(design, par=None) -> np.ndarray:
    """dX_next/dX of the sampled loop at the scenario's initial state, controller primed.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design (identified plant, scenario, Ts; its controller parameters).
    par : array_like, optional
        The controller's parameter vector, when the caller has it (default: the design's,
        :func:`telemicro_design.controller.controller_parameters`).

    Returns
    -------
    numpy.ndarray
        Square, of the loop state X = [plant x (5); controller state; held meas (4)].
    """
    from .closed_loop import closed_loop_step, plant_initial_state, plant_measure
    from .closed_loop.simulation import _plant_key
    from .controller import STATE_NAMES, controller_initial_state, controller_parameters

    key = _plant_key(design, "jacobian", False)
    if key not in _JACOBIAN:
        step = closed_loop_step(design, parameter_input=True)
        X, t, p = (ca.SX.sym(n, step.size1_in(i)) for i, n in enumerate(["X", "t", "par"]))
        x0 = plant_initial_state(design)
        meas0 = np.asarray(plant_measure(design)(x0, 0.0)).ravel()
        _JACOBIAN[key] = (ca.Function("loop_jacobian", [X, t, p], [ca.jacobian(step(X, t, p)[0], X)]), x0, meas0)
    jac, x0, meas0 = _JACOBIAN[key]
    cs = np.asarray(controller_initial_state(design, x0[0], x0[2]), float)
    cs[STATE_NAMES.index("primed")] = 1.0
    X0 = np.concatenate([x0, cs, meas0])
    par = np.asarray(controller_parameters(design) if par is None else par, float)
    return np.asarray(jac(X0, 0.0, par))


def spectral_radius(jac: np.ndarray) -> tuple[float, float, int]:
    """(rho, largest modulus off the unit circle, eigenvalues on it) of ``jac``; inf when it is not finite.

    Parameters
    ----------
    jac : numpy.ndarray
        A square matrix (the sampled loop's Jacobian).

    Returns
    -------
    (float, float, int)
    """
    if not np.all(np.isfinite(jac)):
        return math.inf, math.inf, 0
    mod = np.abs(np.linalg.eigvals(jac))
    on = np.abs(mod - 1.0) <= UNIT_CIRCLE_TOL
    off = mod[~on]
    return float(mod.max()), float(off.max()) if off.size else 0.0, int(on.sum())


def check_sampled_stability(design, par=None):
    """Ts: the spectral radius of the linearised sampled loop is at most 1 (neutral flywheels).

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    par : array_like, optional
        Its controller parameters, as :func:`sampled_jacobian`.

    Returns
    -------
    telemicro_design.passivity.Check
    """
    rho, off, n_on = spectral_radius(sampled_jacobian(design, par))
    Ts = float(design.sample_time)
    if not math.isfinite(rho):
        msg = (f"the linearised sampled loop at Ts = {Ts:g} s is not finite: the controller's gains overflow "
               "(e.g. Kp or Kv far too large); the loop would chatter between the voltage limits")
    else:
        msg = (f"spectral radius of the linearised sampled loop at Ts = {Ts:g} s: rho = {rho:.9g} "
               f"({n_on} eigenvalue(s) on the unit circle: modes that are neutral at rest, the flywheel speeds and "
               f"the LuGre observer; largest off it "
               f"{off:.9g}); rho > 1 means the loop the rig runs diverges from rest whatever the paper's "
               "conditions say -- lower the gains or the sample time")
    return _check("sampled_stability", "Ts", off, "<", 1.0, msg)


def check_actuator_saturation(design):
    """scenario: the simulated nominal scenario keeps the voltages off their limits most of the time.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design (its ``[scenario]`` and ``[options] saturation_duty_max``).

    Returns
    -------
    telemicro_design.passivity.Check
    """
    limit = float(design.options.get("saturation_duty_max", SATURATION_DUTY_MAX))
    duty, msg = _saturation(design)
    msg += f"; at most {100 * limit:g} % ([options] saturation_duty_max): a loop on its limits is not the designed one"
    return _check("actuator_saturation", "scenario", duty, "<=", limit, msg)


_SATURATION: dict = {}


def _saturation(design) -> tuple[float, str]:
    """(duty, what was seen) of the nominal scenario; one simulation per plant, scenario and
    controller parameters (the same design checked twice in a process is simulated once)."""
    from .closed_loop import simulate
    from .closed_loop.simulation import _plant_key
    from .controller import controller_parameters

    key = (_plant_key(design, "saturation", False), tuple(np.asarray(controller_parameters(design), float)))
    if key not in _SATURATION:
        try:
            sim = simulate(design)
            duty = float(np.mean(sim.cmd["saturated"] != 0))
            vm, vs = (float(np.max(np.abs(sim.cmd[k]))) for k in ("v_master", "v_slave"))
            msg = (f"in the nominal scenario ({sim.time.size} samples) a voltage is at its limit in {100 * duty:.3g} % "
                   f"of the samples (max |v_master| = {vm:.4g} V, max |v_slave| = {vs:.4g} V)")
        except RuntimeError as exc:  # the simulation diverged
            duty, msg = math.inf, f"the nominal scenario's simulation diverged: {exc}"
        _SATURATION[key] = (duty, msg)
    return _SATURATION[key]


#: The sampled-loop checks: ``(id, equation, function)``, in report order.
CHECKS = (
    ("sampled_stability", "Ts", check_sampled_stability),
    ("actuator_saturation", "scenario", check_actuator_saturation),
)
CHECK_IDS = tuple(row[0] for row in CHECKS)


def sampled_checks(design, ids=CHECK_IDS) -> list:
    """The checks of :data:`CHECKS` (those in ``ids``) on ``design``.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    ids : sequence of str, optional
        Which checks (default all of :data:`CHECK_IDS`).

    Returns
    -------
    list of telemicro_design.passivity.Check
    """
    return [fn(design) for cid, _, fn in CHECKS if cid in ids]
