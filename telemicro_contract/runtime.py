"""The ``[runtime]`` section of a design: the C loop's safety limits and the rig link settings.

Limits (enforced by the loop's safety chain every cycle, docs/runtime.md): a sensor outside its
range, or a batch not updated for ``stale_cycles`` cycles, latches the safe state; commands are
clamped to the voltage ranges.  Ranges are generous physical bounds: a sensor outside them is
broken, not merely far away.  Their keys are ``<signal>_min`` / ``<signal>_max`` of the
measurement and output names of :mod:`telemicro_contract.signals`.

Link settings: the ``udp`` rig (docs/rig_protocol.md), the ``comedi`` rig
(docs/connect_a_rig.md), live telemetry and online tuning; ``telemicro_runtime.rigconfig``
turns them into the backends' options.
"""
from __future__ import annotations

import math
from types import MappingProxyType
from typing import Mapping

from .settings import Setting, defaults, section
from .signals import MASTER_VOLTAGE_RANGE, MEAS_NAMES, MEAS_UNITS, OUT_NAMES, SLAVE_VOLTAGE_RANGE

__all__ = ["LIMITS", "LIMIT_KEYS", "LINK", "RUNTIME", "RUNTIME_DEFAULTS", "COMEDI_KEYS"]

_RANGES = {
    "theta": (-math.pi, math.pi, "master angle"),
    "q2": (-200e-6, 200e-6, "slave position (100 um stroke)"),
    "F1": (-50.0, 50.0, "operator force"),
    "F2": (-50.0, 50.0, "environment force"),
    "master_voltage": (*MASTER_VOLTAGE_RANGE, "DC-motor amplifier"),
    "slave_voltage": (*SLAVE_VOLTAGE_RANGE, "piezo amplifier"),
}
_UNITS = {**MEAS_UNITS, "master_voltage": "V", "slave_voltage": "V"}

#: The safety limits, in the order of the generated ``tm_limits`` table.
LIMITS: Mapping[str, Setting] = section(
    *(Setting(f"{n}_{end}", _RANGES[n][i], _UNITS[n], "finite", f"{_RANGES[n][2]}, {end}imum")
      for n in (*MEAS_NAMES, *OUT_NAMES) for i, end in ((0, "min"), (1, "max"))),
    Setting("stale_cycles", 3, "", "count", "cycles without a fresh sensor batch before the safe state"),
    Setting("missed_periods_max", 10, "", "count", "periods in a row without a completed cycle before the safe state"),
    Setting("tuning_energy_max", 1e-6, "J", "nonnegative",
            "largest energy an online update may add to the controller's stored energy"),
)
LIMIT_KEYS = tuple(LIMITS)

#: Rig link, telemetry and tuning settings.
LINK: Mapping[str, Setting] = section(
    Setting("udp_host", "127.0.0.1", meaning="the remote I/O unit or `telemicro-runtime rig-sim`"),
    Setting("udp_port", 47000, bound="nonnegative", meaning="its UDP port"),
    Setting("udp_bind", "127.0.0.1", meaning="local address of the loop's socket"),
    Setting("udp_silence", 3, meaning="periods without a sensor packet before the safe state"),
    Setting("udp_late", 1, bound="nonnegative",
            meaning="a sample answering a command older than this many commands is late"),
    Setting("udp_stuck", 2000, bound="nonnegative", meaning="packets with bit-identical values before 'stuck' (0: off)"),
    Setting("udp_wait_us", 50, "us", "nonnegative", "answer budget per read"),
    Setting("udp_auth", "auto", meaning="per-packet HMAC: auto (on for a udp_host outside 127.0.0.0/8), on, off"),
    Setting("udp_key_file", "", meaning="hex key shared with the rig (chmod 600); relative to the design file"),
    Setting("comedi_device", "/dev/comedi0", meaning="the DAQ board"),
    Setting("comedi_channels", (), meaning="channel map, e.g. 'ai.q2=SUBDEV/CHAN/RANGE/AREF[/GAIN[/OFFSET]]'"),
    Setting("telemetry_host", "127.0.0.1", meaning="where live telemetry goes (`telemicro-runtime watch`)"),
    Setting("telemetry_port", 0, bound="nonnegative", meaning="telemetry port (0: off)"),
    Setting("telemetry_decimation", 100, meaning="send every N-th cycle"),
    Setting("telemetry_allow_remote", False, meaning="allow a non-loopback telemetry host"),
    Setting("tuning_bind", "127.0.0.1", meaning="address of the tuning port"),
    Setting("tuning_port", 0, bound="nonnegative", meaning="online tuning port (0: off)"),
    Setting("tuning_key_file", "", meaning="hex key shared by the loop and the tuner; relative to the design file"),
    Setting("tuning_allow_remote", False, meaning="accept a non-loopback tuning_bind"),
)

#: Everything ``[runtime]`` may hold.
RUNTIME: Mapping[str, Setting] = section(*LIMITS.values(), *LINK.values())
#: The defaults of :data:`RUNTIME` (read-only; ``defaults(RUNTIME)`` gives a fresh dict).
RUNTIME_DEFAULTS: Mapping = MappingProxyType(defaults(RUNTIME))

#: Keys a ``comedi_channels`` entry may set (tm_rig_comedi.c): analog inputs of the measurements,
#: the master encoder, the analog outputs of the two amplifiers.
COMEDI_KEYS = (*(f"ai.{n}" for n in MEAS_NAMES), "enc.theta", "ao.master", "ao.slave")
