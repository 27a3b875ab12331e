"""Signal names and orders that cross from the controller to the generated C and the logs.

The controller step of ``telemicro_design.controller`` is
``controller_step(meas, state, par) -> (cmd, state_next, diag)``; the closed-loop plant of
``telemicro_design.closed_loop`` has the state :data:`PLANT_STATE_NAMES`; the C runtime reads the
rig into ``meas`` and writes the voltages :data:`OUT_NAMES`.  These tuples are the only place
their orders are written; the C header ``tm_contract.h`` is generated from them.
"""
from __future__ import annotations

from types import MappingProxyType

from .parameters import SLAVE_SPEC, SlaveStructure

__all__ = [
    "MEAS_NAMES",
    "MEAS_UNITS",
    "CMD_NAMES",
    "N_CMD_RIG",
    "OUT_NAMES",
    "OUT_CMD",
    "PLANT_STATE_NAMES",
    "FLYWHEEL_NAMES",
    "STATE_NAMES",
    "BELIEVED_NAMES",
    "believed_parameter",
    "PARAMETER_NAMES",
    "DIAG_NAMES",
    "MASTER_VOLTAGE_RANGE",
    "SLAVE_VOLTAGE_RANGE",
    "family_believed_names",
    "plant_state_names",
    "state_names",
    "parameter_names",
]

#: The controller's measurement input, in order: master angle, slave position, operator and
#: environment forces (the rig reads them in one batch).
MEAS_NAMES = ("theta", "q2", "F1", "F2")
MEAS_UNITS = MappingProxyType({"theta": "rad", "q2": "m", "F1": "N", "F2": "N"})

#: The controller's command output: torques after (49) and saturation [N], the voltages [V] and
#: a saturation flag (0/1).  The first :data:`N_CMD_RIG` are what every runtime needs.
CMD_NAMES = ("T1", "T2", "v_master", "v_slave", "saturated")
N_CMD_RIG = 4

#: The rig's outputs (amplifier voltages), and the ``cmd`` entry each is taken from.
OUT_NAMES = ("master_voltage", "slave_voltage")
OUT_CMD = MappingProxyType({"master_voltage": "v_master", "slave_voltage": "v_slave"})

#: Amplifier ranges [V]: the DC motor's 24 V (section 3.2) and the piezo amplifier (assumed).
#: The controller's saturation ([options]) and the runtime's clamp ([runtime]) default to them.
MASTER_VOLTAGE_RANGE = (-24.0, 24.0)
SLAVE_VOLTAGE_RANGE = (-150.0, 150.0)

#: The closed-loop plant's state: master angle and speed, slave position, speed, LuGre z.
PLANT_STATE_NAMES = ("theta", "omega", "q2", "q2dot", "z")

FLYWHEEL_NAMES = ("L1", "L2", "E1", "E2")

#: Controller state: previous positions (differentiation), filtered velocities and forces, the
#: LuGre observer state, the four flywheel speeds and a flag set after the first sample.
STATE_NAMES = ("Q1_prev", "q2_prev", "Q1dot_f", "q2dot_f", "F1_f", "F2_f", "z_hat",
               *(f"xf_{n}" for n in FLYWHEEL_NAMES), "primed")

#: Model values the controller believes (a design's ``[uncertainty]``, Table IV's hats).
BELIEVED_NAMES = ("M1", "B1", "M2", "B2", "K2", "K_prime", "sigma0", "sigma1", "sigma2", "Fc",
                  "Fs", "v_st", "L_eff")


def believed_parameter(name: str) -> str:
    """Name of the controller parameter that holds the believed value of ``name`` (``name_hat``).

    Parameters
    ----------
    name : str
        One of :data:`BELIEVED_NAMES`.

    Returns
    -------
    str
    """
    if name not in BELIEVED_NAMES:
        raise KeyError(f"{name!r} is not a believed value; expected one of {BELIEVED_NAMES}")
    return f"{name}_hat"


#: The controller's numeric parameters ``par``, in order.  ``*_hat`` are believed values;
#: ``position_scale`` = k_p*L_eff [m/rad] maps the master angle into the slave's space (eq. (7));
#: ``K_torque`` = k*J [N*m/V].
PARAMETER_NAMES = (
    "Ts", "k_f", "position_scale", believed_parameter("L_eff"), "K_torque", believed_parameter("K_prime"),
    *(believed_parameter(k) for k in ("M1", "B1", "M2", "B2", "K2", "sigma0", "sigma1", "sigma2", "Fc",
                                       "Fs", "v_st")),
    "Kp", "Kv", "M_L_des", "B_L_des", "K_L_des", "epsilon", "gamma", "delta_v",
    "F_E_hat_max", "A_max",
    *(f"{key}_{n}" for n in FLYWHEEL_NAMES for key in ("M_f", "f_o")),
    "velocity_alpha", "force_alpha",
    "use_modification_49", "use_saturation", "use_lugre_compensation",
    "v_master_max", "v_slave_min", "v_slave_max",
)

#: Diagnostic signals (all at the current sample).  ``h_*`` = g(x)*x of each flywheel (1 = ON),
#: ``P1``, ``P2`` the switches of (41), (47), ``draw_*`` the power each flywheel gives the
#: controller [W], ``lam_*`` the granted fraction, ``s_c_internal`` = T_L*V_L + T_E*qE' with the
#: controller's velocity estimates, ``E_flywheels`` the flywheels' energy after the update.
DIAG_NAMES = (
    "Q1", "Q1dot", "q2dot", "F1_f", "F2_f", "q_E", "qdot_E", "q_L", "V_L", "V", "G_L",
    "F_L", "F_E_hat", "F_H_hat", "K_L_hat", "K_E_hat", "A",
    *(f"h_{n}" for n in FLYWHEEL_NAMES), "P1", "P2",
    *(f"draw_{n}" for n in FLYWHEEL_NAMES),
    *(f"lam_{n}" for n in FLYWHEEL_NAMES),
    "T_L", "T_E", "T1_nsd", "T2_nsd", "T1_unsat", "T2_unsat",
    "s_c_internal", "E_flywheels",
)


def family_believed_names(structure: SlaveStructure | None = None) -> tuple:
    """The slave names a family member adds to :data:`BELIEVED_NAMES` (docs/model_family.md).

    Elements 2 ... N, ``K_quad``, the creep elements, in the order of the member's
    specification; none for the paper's slave.  The controller believes their identified values
    (``[uncertainty]`` takes only :data:`BELIEVED_NAMES`).

    Parameters
    ----------
    structure : SlaveStructure, optional
        The family member (default the paper's).
    """
    s = structure or SlaveStructure()
    return tuple(n for n in s.spec if n not in SLAVE_SPEC)


def plant_state_names(structure: SlaveStructure | None = None) -> tuple:
    """The closed-loop plant's state for a family member: theta, omega, then the slave's states.

    :data:`PLANT_STATE_NAMES` for the paper's slave; z_2 ... z_N, w_cr_1 ... w_cr_m follow
    (``SlaveStructure.states``).

    Parameters
    ----------
    structure : SlaveStructure, optional
        The family member (default the paper's).
    """
    return ("theta", "omega") + (structure or SlaveStructure()).states


def state_names(structure: SlaveStructure | None = None) -> tuple:
    """The controller's state for a family member: :data:`STATE_NAMES`, then one observer state per
    further slave state (``z_2_hat`` ... ``z_N_hat``, ``w_cr_1_hat`` ...), appended so that every
    entry of the paper's layout keeps its index.

    Parameters
    ----------
    structure : SlaveStructure, optional
        The family member (default the paper's).
    """
    s = structure or SlaveStructure()
    return STATE_NAMES + tuple(f"{n}_hat" for n in s.states[3:])


def parameter_names(structure: SlaveStructure | None = None) -> tuple:
    """The controller's ``par`` for a family member: :data:`PARAMETER_NAMES`, then the believed values
    of :func:`family_believed_names` (``sigma0_2_hat`` ..., ``K_quad_hat``, ``k_cr_1_hat``, ...).

    Parameters
    ----------
    structure : SlaveStructure, optional
        The family member (default the paper's).
    """
    return PARAMETER_NAMES + tuple(f"{n}_hat" for n in family_believed_names(structure))


def _validate() -> None:
    for names in (MEAS_NAMES, CMD_NAMES, OUT_NAMES, PLANT_STATE_NAMES, STATE_NAMES, PARAMETER_NAMES,
                  DIAG_NAMES, BELIEVED_NAMES):
        assert len(set(names)) == len(names) and all(n.isidentifier() for n in names), names
    assert set(OUT_CMD) == set(OUT_NAMES) and all(CMD_NAMES.index(c) < N_CMD_RIG for c in OUT_CMD.values())
    assert set(MEAS_UNITS) == set(MEAS_NAMES)
    for lo, hi in (MASTER_VOLTAGE_RANGE, SLAVE_VOLTAGE_RANGE):
        assert lo < 0 < hi
    assert (state_names(), parameter_names(), plant_state_names()) == (STATE_NAMES, PARAMETER_NAMES,
                                                                      PLANT_STATE_NAMES)


_validate()
