"""The layout of a controller design file: sections, keys, bounds, defaults (docs/passivity.md).

``telemicro_design.design`` loads and validates design files against these tables; the
controller, the closed-loop simulation and the runtime read the validated values and hold no
defaults of their own.
"""
from __future__ import annotations

import math
from types import MappingProxyType
from typing import Mapping

from .parameters import MASTER_SPEC, SLAVE_SPEC
from .settings import Setting, section
from .signals import BELIEVED_NAMES, FLYWHEEL_NAMES, MASTER_VOLTAGE_RANGE, SLAVE_VOLTAGE_RANGE

__all__ = [
    "DEFAULT_SAMPLE_TIME",
    "SAMPLE_TIME_MAX",
    "CONTROLLER_KEYS",
    "FLYWHEELS",
    "FLYWHEEL_KEYS",
    "BOUND_KEYS",
    "OPTIONAL_BOUND_KEYS",
    "BELIEVED_KEYS",
    "BELIEVED_BOUNDS",
    "UNEXPLAINED_KEYS",
    "SCENARIO",
    "OPTIONS",
    "TOP_KEYS",
    "REQUIRED_SECTIONS",
    "check_targets",
]

#: Controller period Ts [s] when a design gives none (10 kHz, section 10).
DEFAULT_SAMPLE_TIME = 1e-4
#: A controller period must lie in (0, SAMPLE_TIME_MAX) seconds.
SAMPLE_TIME_MAX = 1.0

#: Keys of ``[controller]``: name -> (bound, meaning).
CONTROLLER_KEYS: Mapping[str, tuple] = MappingProxyType({
    "Kp": ("positive", "shape-system position gain, eq. (21)"),
    "Kv": ("positive", "shape-system velocity gain, eq. (21)"),
    "M_L_des": ("positive", "desired locked inertia M'_L, eq. (29)"),
    "B_L_des": ("nonnegative", "desired locked damping B'_L, eq. (29)"),
    "K_L_des": ("nonnegative", "desired locked stiffness K'_L, eq. (29)"),
    "epsilon": ("positive", "cross term of the Lyapunov function, eq. (23)"),
    "gamma": ("positive", "decay rate of V, eq. (25)"),
    "delta_v": ("positive", "lower-bound factor V >= delta_v^2 qE'^2, eq. (43)"),
})
FLYWHEELS = FLYWHEEL_NAMES
#: Keys of each ``[flywheels.NAME]``.
FLYWHEEL_KEYS: Mapping[str, tuple] = MappingProxyType({
    "M_f": ("positive", "flywheel inertia, eq. (32)"),
    "x0": ("finite", "flywheel initial speed, eqs. (35), (42), (48)"),
    "f_o": ("positive", "flywheel speed threshold of g(.), eq. (33)"),
})
#: Keys of ``[bounds]``.
BOUND_KEYS: Mapping[str, tuple] = MappingProxyType({
    "G_L_bar": ("nonnegative", "bound on the locked-system troublesome terms, eq. (35)"),
    "F_E_hat_max": ("nonnegative", "bound on the estimated shape force, eq. (42)"),
    "A_max": ("nonnegative", "bound on the shape-system term of (48)"),
    "V0": ("nonnegative", "initial value V(0) of the Lyapunov function (23)"),
})
OPTIONAL_BOUND_KEYS: Mapping[str, tuple] = MappingProxyType({
    "F_tilde_max": ("nonnegative", "bound on the disturbance F~ of (26)-(27)"),
})
#: Keys of ``[uncertainty]``: the values the controller believes.
BELIEVED_KEYS = BELIEVED_NAMES
#: Bound of each believed value: the model parameter's own bound (M1 = J/(k_p L_eff^2) > 0 and
#: B1 = a J/(k_p L_eff^2) >= 0 for the scaled master, eq. (8)).
BELIEVED_BOUNDS: Mapping[str, str] = MappingProxyType({
    "M1": "positive", "B1": "nonnegative",
    **{k: s.bound for k, s in SLAVE_SPEC.items() if k in BELIEVED_NAMES},
    "L_eff": MASTER_SPEC["L_eff"].bound,
})
#: Table IV entries the paper never explains (kept, not used).
UNEXPLAINED_KEYS = ("Gamma", "K_g", "Phi")


def check_targets(rows, where: str, error: type) -> None:
    """The master position targets: rows ``[t_start, t_end, angle_deg]`` sorted by t_start.

    Parameters
    ----------
    rows : list
        The ``targets`` array of ``[scenario]``.
    where : str
        File, section and key, for the message.
    error : type
        The error class to raise.
    """
    ok = bool(rows) and all(
        isinstance(r, list) and len(r) == 3
        and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in r)
        for r in rows)
    if not ok:
        raise error(f"{where} must be a list of [t_start, t_end, angle_deg] rows, got {rows!r}")
    starts = [float(r[0]) for r in rows]
    if starts != sorted(starts):
        raise error(f"{where}: rows must be sorted by t_start, got {starts}")


#: ``[scenario]``: the closed-loop simulation of section 9 (telemicro_design.closed_loop).
SCENARIO = section(
    Setting("duration", 15.0, "s", "positive", "length of the run"),
    Setting("human_K", 70.0, "N/m", "nonnegative", "operator stiffness (section 9)"),
    Setting("human_B", 50.0, "N*s/m", "nonnegative", "operator damping (section 9)"),
    Setting("targets", ((0.0, 3.5, 20.0), (3.5, 12.0, 60.0), (12.0, 15.0, 0.0)), "s, s, deg", "",
            "master position targets [t_start, t_end, angle_deg]", rows=check_targets),
    Setting("wall_stiffness", 3.0e4, "N/m", "positive", "the wall, the slave's force sensor (section 8)"),
    Setting("wall_position", 16.0e-6, "m", "finite", "wall position (docs/closed_loop.md)"),
    Setting("initial_angle_deg", 0.0, "deg", "finite", "master angle at rest at t = 0"),
    Setting("plant_substeps", 2, "", "count", "RODAS3 sub-steps per sample of the plant"),
)

#: ``[options]``: controller options (telemicro_design.controller).
OPTIONS = section(
    Setting("modification_49", True, meaning="the modification of (49)"),
    Setting("saturation", True, meaning="actuator saturation on"),
    Setting("lowpass_hz", 20.0, "Hz", "nonnegative", "force-sensor low-pass cut-off, 0 = off (section 10)"),
    Setting("velocity_lowpass_hz", 20.0, "Hz", "nonnegative",
            "low-pass on the differentiated positions, 0 = off (section 10)"),
    Setting("lugre_compensation", True, meaning="F_H^ of the LuGre observer in K_L^, eqs. (16), (19)"),
    Setting("master_voltage_max", MASTER_VOLTAGE_RANGE[1], "V", "positive", "|v1| limit of the saturation"),
    Setting("slave_voltage_min", SLAVE_VOLTAGE_RANGE[0], "V", "finite", "piezo amplifier range of the saturation"),
    Setting("slave_voltage_max", SLAVE_VOLTAGE_RANGE[1], "V", "finite", "piezo amplifier range of the saturation"),
    Setting("saturation_duty_max", 0.05, "", "nonnegative",
            "deployment gate: largest fraction of the nominal scenario's samples with a voltage at its limit"),
)

TOP_KEYS = ("sample_time", "master", "slave", "scaling", "controller", "flywheels", "bounds",
            "uncertainty", "scenario", "options", "runtime", "unexplained")
REQUIRED_SECTIONS = ("master", "slave", "scaling", "controller", "flywheels", "bounds")
