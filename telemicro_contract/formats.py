"""File formats that cross stages: logged experiments and the C loop's cycle log.

Experiments (``telemicro_id.experiments``, docs/identification.md): ``NAME.csv`` with a header row
-- :data:`TIME` [s], :data:`VOLTAGE` [V] (the actuator voltage actually applied) and the
measurement, :data:`ANGLE` [rad] (master) or :data:`POSITION` [m] (slave); optional
:data:`REFERENCE` and :data:`FORCE` and any further named columns -- plus ``NAME.json`` with
``kind`` (:data:`KINDS`) and ``sample_time``.

The C loop's log (``telemicro_runtime/c/tm_main.c``, docs/runtime.md) is such an experiment, of
kind :data:`LOG_KIND`: its first columns are :data:`LOG_COLUMNS` (the slave's voltage, position
and force under the experiment names, so ``telemicro-id`` reads it as a slave record), then
``cmd_<name>`` for each extra command, ``state_<name>`` and ``diag_<name>`` of the controller.
"""
from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType
from typing import Mapping

__all__ = [
    "TIME", "VOLTAGE", "ANGLE", "POSITION", "REFERENCE", "FORCE",
    "KindSpec", "KINDS", "TIME_TOLERANCE",
    "LogColumn", "LOG_COLUMNS", "LOG_KIND", "LOG_PREFIXES", "log_units",
]

TIME, VOLTAGE, ANGLE, POSITION, REFERENCE, FORCE = "time", "voltage", "angle", "position", "reference", "force"


@dataclass(frozen=True)
class KindSpec:
    """What an experiment kind contains.

    Parameters
    ----------
    model : {"master", "slave"}
        The model it identifies.
    measurement : str
        Its measured column (:data:`ANGLE` or :data:`POSITION`).
    needs_excitation : bool
        Whether the voltage must vary (an identification experiment needs excitation).
    description : str
        What it is, with the paper's section.
    """

    model: str
    measurement: str
    needs_excitation: bool
    description: str


#: The experiment kinds telemicro knows (paper section 3 plus free-form responses and rig logs).
KINDS: Mapping[str, KindSpec] = MappingProxyType({
    "master_step": KindSpec("master", ANGLE, True, "master voltage step (paper section 3.2: 24 V)"),
    "master_response": KindSpec("master", ANGLE, True, "master response to any voltage"),
    "slave_step": KindSpec("slave", POSITION, True,
                           "slave step, possibly in a P loop (paper section 3.4.1: P = 1.031, 52 V)"),
    "slave_sine": KindSpec("slave", POSITION, True, "slave sine, hysteresis loop (paper section 3.4.2)"),
    "slave_response": KindSpec("slave", POSITION, True, "slave response to any voltage"),
    "slave_rest": KindSpec("slave", POSITION, False, "slave at rest (noise record)"),
})

#: Relative tolerance on the spacing of the time column against ``sample_time``.
TIME_TOLERANCE = 1e-3


@dataclass(frozen=True)
class LogColumn:
    """One fixed column of the C loop's log.

    Parameters
    ----------
    name : str
        CSV header.
    c_id : str
        Its index constant in the generated ``tm_contract.h``.
    unit : str
        Unit (empty for a flag).
    meaning : str
        What is logged.
    """

    name: str
    c_id: str
    unit: str
    meaning: str


#: The log's fixed columns, in order (the generated C enum follows it).
LOG_COLUMNS = (
    LogColumn(TIME, "COL_TIME", "s", "controller time of the cycle"),
    LogColumn("period", "COL_PERIOD", "", "deadline (period) index; skips the periods a late cycle missed"),
    LogColumn("theta", "COL_THETA", "rad", "master angle as read"),
    LogColumn(POSITION, "COL_POSITION", "m", "slave position q2 as read"),
    LogColumn("F1", "COL_F1", "N", "operator force as read"),
    LogColumn(FORCE, "COL_FORCE", "N", "environment force F2 as read"),
    LogColumn("T1", "COL_T1", "N", "master command after (49) and saturation"),
    LogColumn("T2", "COL_T2", "N", "slave command after saturation"),
    LogColumn("cmd_master_voltage", "COL_CMD_VM", "V", "master voltage the controller asked for"),
    LogColumn("cmd_slave_voltage", "COL_CMD_VS", "V", "slave voltage the controller asked for"),
    LogColumn("master_voltage", "COL_VM", "V", "master voltage written to the rig"),
    LogColumn(VOLTAGE, "COL_VOLTAGE", "V", "slave voltage written to the rig"),
    LogColumn("saturated", "COL_SATURATED", "", "1 when the runtime clamped a voltage"),
    LogColumn("latency_us", "COL_LATENCY", "us", "wake-up latency of the cycle"),
    LogColumn("compute_us", "COL_COMPUTE", "us", "compute time of the cycle"),
)
#: The experiment kind of a log (a closed-loop slave record).
LOG_KIND = "slave_response"
#: Prefixes of the columns after the fixed ones: extra commands, controller state, diagnostics.
LOG_PREFIXES = ("cmd_", "state_", "diag_")


def log_units() -> dict:
    """``{column: unit}`` of the log's fixed columns that have a unit (the sidecar's ``units``).

    Returns
    -------
    dict
    """
    return {c.name: c.unit for c in LOG_COLUMNS if c.unit and c.name != "period"}


def _validate() -> None:
    names = [c.name for c in LOG_COLUMNS]
    assert len(set(names)) == len(names) and len({c.c_id for c in LOG_COLUMNS}) == len(names)
    spec = KINDS[LOG_KIND]
    assert spec.model == "slave" and {TIME, VOLTAGE, spec.measurement, FORCE} <= set(names)


_validate()
