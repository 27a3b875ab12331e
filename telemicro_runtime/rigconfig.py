"""Rig options from a design file: ``[runtime]`` -> the ``--rig-opt KEY=VALUE`` list of a backend.

The C backends take their configuration as ``--rig-opt`` strings (``telemicro_rt --help``);
this module writes them from the design's ``[runtime]`` section (keys of
``telemicro_contract.runtime.LINK``) so that the channel map and the link settings
live in the design file next to the gains they were tuned with::

    [runtime]
    udp_port = 47000
    comedi_device = "/dev/comedi0"
    comedi_channels = ["enc.theta=2/0/2000", "ai.q2=0/0/0/diff/1e-5", "ai.F1=0/1/0/diff/2.0",
                       "ai.F2=0/2/0/diff/0.5", "ao.master=1/0/0/ground/2.4", "ao.slave=1/1/0/ground/15"]

The detailed grammar of each entry is checked where it is used, by ``tm_rig_comedi.c`` (which
names the entry and the fix); here only the key of each entry is checked, so that a typo is
reported with the design file's name before anything starts.
"""
from __future__ import annotations

from pathlib import Path
from typing import Mapping

from telemicro_contract.errors import InputError
from telemicro_contract.runtime import COMEDI_KEYS, RUNTIME_DEFAULTS

__all__ = ["RigConfigError", "rig_options", "COMEDI_KEYS", "port_number", "any_port_number"]



class RigConfigError(InputError):
    """A ``[runtime]`` rig setting is not usable; the message names the key and the fix."""


def port_number(text: str, lo: int = 1) -> int:
    """An ``argparse`` type: a UDP port in [lo, 65535] (``--port 70000`` is refused, exit 2,
    instead of wrapping to 4464 or failing deep inside a socket call).

    Parameters
    ----------
    text : str
        The command-line value.
    lo : int
        Smallest port accepted (1; 0 = "any free port" where a program can bind one).
    """
    import argparse

    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not lo <= value <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a port number in {lo}..65535")
    return value


def any_port_number(text: str) -> int:
    """:func:`port_number` with 0 allowed (bind any free port).

    Parameters
    ----------
    text : str
        The command-line value.
    """
    return port_number(text, lo=0)


def _int(runtime: Mapping, key: str, lo: int, hi: int, where: str) -> int:
    v = runtime[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v or not lo <= v <= hi:
        raise RigConfigError(f"{where}: [runtime] {key} = {v!r}: expected an integer in [{lo}, {hi}]")
    return int(v)


def rig_options(design, rig: str) -> list[str]:
    """The ``--rig-opt`` strings of ``rig`` for ``design``.

    Parameters
    ----------
    design : telemicro_design.design.Design
    rig : {"sim", "udp", "comedi"}

    Returns
    -------
    list of str
        ``KEY=VALUE`` options (empty for ``sim``).

    Raises
    ------
    RigConfigError
        For an unknown rig, a value out of range, or a ``comedi_channels`` entry with an unknown
        key or without ``=``.
    """
    rt = {**RUNTIME_DEFAULTS, **design.runtime}
    where = str(design.path) if design.path is not None else design.name
    if rig == "sim":
        return []
    if rig == "udp":
        opts = [f"auth={rt['udp_auth']}"]
        if rt["udp_key_file"]:
            key = Path(rt["udp_key_file"])
            if not key.is_absolute() and design.path is not None:
                key = Path(design.path).parent / key
            opts.append(f"key_file={key}")
        if rt["udp_auth"] not in ("auto", "on", "off"):
            raise RigConfigError(f"{where}: [runtime] udp_auth = {rt['udp_auth']!r}: expected \"auto\", \"on\" or \"off\"")
        return opts + [f"host={rt['udp_host']}", f"port={_int(rt, 'udp_port', 1, 65535, where)}", f"bind={rt['udp_bind']}",
                f"silence={_int(rt, 'udp_silence', 1, 1000000, where)}",
                f"late={_int(rt, 'udp_late', 0, 1000000, where)}",
                f"stuck={_int(rt, 'udp_stuck', 0, 10**9, where)}",
                f"wait_us={_int(rt, 'udp_wait_us', 0, 10**7, where)}"]
    if rig == "comedi":
        opts = [f"device={rt['comedi_device']}"]
        for entry in rt["comedi_channels"]:
            key, sep, _ = str(entry).partition("=")
            if not sep or key not in COMEDI_KEYS:
                raise RigConfigError(f"{where}: [runtime] comedi_channels entry {entry!r}: expected KEY=VALUE with "
                                     f"KEY one of {', '.join(COMEDI_KEYS)}")
            opts.append(str(entry))
        return opts
    raise RigConfigError(f"unknown rig {rig!r}: use sim, udp or comedi")
