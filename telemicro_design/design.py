"""Controller design files: everything a passive bilateral controller design needs, in one TOML file.

A design file has these sections (names as in docs/model_notes.md; keys, bounds and defaults are
the contract's, :mod:`telemicro_contract.sections` and :mod:`telemicro_contract.runtime`; every
key is checked once, here, and unknown keys are errors that name the file, the section and the
key)::

    sample_time = 1e-4          # optional, top level: controller period Ts [s] (default 1e-4)

    [master]                    # Table I: a k J L_eff (eqs. (2)-(4)) -- or  file = "fit.json"
    [slave]                     # Tables II-III: M2 B2 K2 K_prime sigma0 sigma1 sigma2 Fc Fs v_st
                                #   (eqs. (5)-(6)) -- or  file = "fit.json"
    [scaling]                   # k_p (optional, default 1e-4/(L_eff*pi), section 8), k_f (eq. (7))
    [controller]                # Kp Kv M_L_des B_L_des K_L_des epsilon gamma delta_v
                                #   (eqs. (21), (23)-(25), (29), (43)); sample_time may also be given here
    [flywheels.L1] ... [flywheels.E2]   # M_f x0 f_o each (eqs. (32)-(48))
    [bounds]                    # G_L_bar F_E_hat_max A_max V0 (eqs. (35), (42), (48)), optional F_tilde_max (26)
    [uncertainty]               # the values the controller believes (Table IV's hatted values):
                                #   any of M1 B1 M2 B2 K2 K_prime sigma0 sigma1 sigma2 Fc Fs v_st L_eff
                                #   (and the family member's further slave names, docs/model_family.md);
                                #   omitted keys default to the identified values
    [scenario]                  # simulation scenario (telemicro_contract.sections.SCENARIO)
    [options]                   # controller options (telemicro_contract.sections.OPTIONS)
    [runtime]                   # the loop's limits and rig link settings (telemicro_contract.runtime)
    [unexplained]               # Table IV entries the paper never explains: Gamma K_g Phi

A ``file = "..."`` entry in ``[master]`` or ``[slave]`` loads a parameter file written by
``telemicro-id fit`` (or :func:`telemicro_id.parameters.save_parameters`); a relative path is
relative to the design file.

The decay rate ``gamma`` of (25) is not printed in Table IV; the only rate there is Gamma = 0.1,
which the paper presets take as gamma (it is also kept under ``[unexplained]``).
"""
from __future__ import annotations

import copy
import dataclasses
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

import tomli_w

from telemicro_contract.errors import InputError
from telemicro_contract.io import atomic_write, read_text
from telemicro_contract.runtime import RUNTIME, RUNTIME_DEFAULTS
from telemicro_contract.sections import (BELIEVED_BOUNDS, BELIEVED_KEYS, BOUND_KEYS, CONTROLLER_KEYS,
                                         DEFAULT_SAMPLE_TIME, FLYWHEEL_KEYS, FLYWHEELS, OPTIONAL_BOUND_KEYS,
                                         OPTIONS, REQUIRED_SECTIONS, SAMPLE_TIME_MAX, SCENARIO, TOP_KEYS,
                                         UNEXPLAINED_KEYS)
from telemicro_contract.settings import defaults
from telemicro_contract.values import check_number
from telemicro_contract.parameters import MAX_CREEP, MAX_ELEMENTS, SlaveStructure
from telemicro_contract.signals import family_believed_names
from telemicro_id.parameters import (MASTER_SPEC, SLAVE_SPEC, ParameterError, ParameterSet,
                                     load_parameters, master_physical, position_scale, spec_of)

from .decomposition import Decomposition, decompose

__all__ = [
    "DesignError",
    "Design",
    "load_design",
    "save_design",
    "design_from_dict",
    "design_to_dict",
    "SCENARIO_DEFAULTS",
    "OPTION_DEFAULTS",
    "RUNTIME_DEFAULTS",
    "RUNTIME_COUNT_MAX",
    "CONTROLLER_KEYS",
    "FLYWHEELS",
    "FLYWHEEL_KEYS",
    "BOUND_KEYS",
    "BELIEVED_KEYS",
    "UNEXPLAINED_KEYS",
    "DEFAULT_SAMPLE_TIME",
]


class DesignError(InputError):
    """A design file or design value is not acceptable; the message names the file and the key."""


#: ``[scenario]`` and ``[options]`` defaults (read-only views of the contract's sections).
SCENARIO_DEFAULTS = MappingProxyType(defaults(SCENARIO))
OPTION_DEFAULTS = MappingProxyType(defaults(OPTIONS))


@dataclass(frozen=True)
class Design:
    """A validated controller design (see the module docstring for the file layout).

    Attributes
    ----------
    path : Path or None
        File it was loaded from.
    master : ParameterSet
        Master parameters ``J a k L_eff`` (Table I).
    slave : ParameterSet
        Slave parameters (Tables II-III).
    k_p, k_f : float
        Position scale [1/rad] and force scale [-] (eq. (7); section 8).
    controller : dict
        ``Kp Kv M_L_des B_L_des K_L_des epsilon gamma delta_v``.
    flywheels : dict
        ``{"L1": {"M_f", "x0", "f_o"}, "L2": ..., "E1": ..., "E2": ...}``.
    bounds : dict
        ``G_L_bar F_E_hat_max A_max V0`` (and ``F_tilde_max`` when given).
    believed : dict
        The controller's believed values of :data:`BELIEVED_KEYS` (``[uncertainty]``; keys the
        file omits are the identified values).
    sample_time : float
        Controller period Ts [s] (default 1e-4).
    scenario, options, runtime : dict
        ``[scenario]``, ``[options]``, ``[runtime]`` over their DEFAULTS dicts.
    unexplained : dict
        Table IV entries without explanation in the paper (``Gamma K_g Phi``).
    believed_given : tuple of str
        Which believed keys the file gave explicitly.
    sources : dict
        ``{"master": ..., "slave": ...}``: ``"inline"`` or the parameter file they came from.
    """

    path: Path | None
    master: ParameterSet
    slave: ParameterSet
    k_p: float
    k_f: float
    controller: dict
    flywheels: dict
    bounds: dict
    believed: dict
    sample_time: float = DEFAULT_SAMPLE_TIME
    scenario: dict = field(default_factory=lambda: defaults(SCENARIO))
    options: dict = field(default_factory=lambda: defaults(OPTIONS))
    runtime: dict = field(default_factory=lambda: defaults(RUNTIME))
    unexplained: dict = field(default_factory=dict)
    believed_given: tuple = ()
    sources: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        """File stem, or ``"<design>"`` when built in memory."""
        return self.path.stem if self.path is not None else "<design>"

    def scaled(self) -> dict:
        """Identified scaled master (eq. (8)) via :func:`telemicro_id.parameters.master_physical`.

        Returns
        -------
        dict
            ``{"B", "K", "k_p", "M1", "B1"}`` with B = a*J, K = k*J, M1 = J/(k_p*L_eff^2),
            B1 = B/(k_p*L_eff^2).
        """
        return master_physical(self.master, self.k_p)

    def identified(self) -> dict:
        """Identified values of the same keys as :attr:`believed` (M1, B1 from :meth:`scaled`)."""
        s = self.scaled()
        out = {"M1": s["M1"], "B1": s["B1"]}
        out.update({k: self.slave[k] for k in BELIEVED_KEYS if k in self.slave})
        out["L_eff"] = self.master["L_eff"]
        # a family member's further slave values (docs/model_family.md), believed as identified
        out.update({k: self.slave[k] for k in family_believed_names(self.slave.structure)})
        return out

    def slave_voltage_range(self) -> tuple:
        """The slave voltages the controller can apply [V]: ``[options] slave_voltage_min/max`` when
        its saturation is on, else the amplifier's ``[runtime]`` limits (the range
        ``actuator_invertible`` of the gate is checked on, docs/model_family.md)."""
        src, key = (self.options, "slave_voltage") if self.options["saturation"] else (self.runtime, "slave_voltage")
        return float(src[f"{key}_min"]), float(src[f"{key}_max"])

    def slave_stroke(self) -> tuple:
        """The slave positions the loop runs on [m]: ``[runtime] q2_min/max``, outside which it latches
        its safe state (the stroke ``spring_monotone`` of the gate is checked on, docs/passivity.md)."""
        return float(self.runtime["q2_min"]), float(self.runtime["q2_max"])

    @property
    def structure(self) -> SlaveStructure:
        """The slave's family member (docs/model_family.md; the paper's for a paper-layout file)."""
        return self.slave.structure

    def parameters(self, believed: bool = False) -> dict:
        """The identified (default) or believed values of :data:`BELIEVED_KEYS`.

        Parameters
        ----------
        believed : bool, optional
            Use the believed values (``[uncertainty]``) instead of the identified ones.
        """
        return dict(self.believed) if believed else self.identified()

    def decomposition(self, believed: bool = False) -> Decomposition:
        """Locked/shape decomposition (15)-(19) with the identified or believed M1, B1, M2, B2.

        Parameters
        ----------
        believed : bool, optional
            Use the believed values (``[uncertainty]``) instead of the identified ones.
        """
        p = self.parameters(believed)
        return decompose(p["M1"], p["B1"], p["M2"], p["B2"], self.k_f)

    def mu(self, believed: bool = False) -> float:
        """mu = M_L/M'_L - 1, the inertia ratio of the locked-system target (29).

        Parameters
        ----------
        believed : bool, optional
            Use the believed values (``[uncertainty]``) instead of the identified ones.
        """
        return float(self.decomposition(believed).M_L / self.controller["M_L_des"] - 1.0)

    def replace(self, **changes) -> "Design":
        """Copy with some attributes replaced (``controller=``, ``flywheels=`` ...), re-validated.

        Parameters
        ----------
        **changes
            ``controller=``, ``flywheels=``, ``bounds=``, ``scenario=``, ``options=``, ``runtime=``,
            ``unexplained=`` (merged into the section), ``k_p=``, ``k_f=``, ``sample_time=``,
            ``believed=`` or ``master=``/``slave=`` (whole parameter sets).
        """
        data = design_to_dict(self)
        for key, value in changes.items():
            if key in ("controller", "bounds", "scenario", "options", "runtime", "unexplained"):
                data[key] = {**data.get(key, {}), **value}
            elif key == "flywheels":
                for fw, vals in value.items():
                    data["flywheels"][fw] = {**data["flywheels"][fw], **vals}
            elif key in ("k_p", "k_f"):
                data["scaling"][key] = value
            elif key == "sample_time":
                data["sample_time"] = value
            elif key == "believed":
                data["uncertainty"] = {**data.get("uncertainty", {}), **value}
            elif key == "master" or key == "slave":
                data[key] = dict(value)
            else:
                raise DesignError(f"Design.replace: unknown attribute {key!r}")
        new = design_from_dict(data, source=str(self.path) if self.path else "<design>",
                               path=self.path)
        if not ({"master", "slave"} & set(changes)):
            # same values: keep the parameter sets as loaded (with the fit's status) and their files
            new = dataclasses.replace(new, master=self.master, slave=self.slave, sources=dict(self.sources))
        return new


# ----------------------------------------------------------------------------------------------
# validation helpers

def _where(source: str, section: str, key: str | None = None) -> str:
    sec = f"[{section}]" if section else "top level"
    return f"{source}: {sec}" + (f" key '{key}'" if key else "")


def _number(value, bound: str, source: str, section: str, key: str, meaning: str = "") -> float:
    return check_number(value, bound, _where(source, section, key), meaning, error=DesignError)


def _table(data: Mapping, key: str, source: str, required: bool = True) -> dict:
    if key not in data:
        if required:
            raise DesignError(f"{source}: missing section [{key}]")
        return {}
    t = data[key]
    if not isinstance(t, Mapping):
        raise DesignError(f"{source}: '{key}' must be a section [{key}], got {t!r}")
    return dict(t)


def _unknown(table: Mapping, allowed, source: str, section: str) -> None:
    bad = [k for k in table if k not in allowed]
    if bad:
        raise DesignError(
            f"{_where(source, section, bad[0])} is unknown: allowed keys are {list(allowed)}")


def _keyed(table: Mapping, spec: Mapping[str, tuple[str, str]], source: str, section: str,
           optional: Mapping[str, tuple[str, str]] | None = None) -> dict:
    optional = optional or {}
    _unknown(table, list(spec) + list(optional), source, section)
    missing = [k for k in spec if k not in table]
    if missing:
        raise DesignError(f"{_where(source, section, missing[0])} is missing: "
                          f"[{section}] needs {list(spec)}")
    out = {k: _number(table[k], *spec[k][:1], source, section, k, spec[k][1]) for k in spec}
    for k, (bound, meaning) in optional.items():
        if k in table:
            out[k] = _number(table[k], bound, source, section, k, meaning)
    return out


def _settings(table: Mapping, settings: Mapping, source: str, section: str) -> dict:
    """A section of typed settings over its defaults, every given key checked."""
    _unknown(table, list(settings), source, section)
    out = defaults(settings)
    for k, v in table.items():
        out[k] = settings[k].check(v, _where(source, section, k), DesignError)
    return out


def _check_options(options: dict, sample_time: float, source: str) -> None:
    """Cross-key checks of ``[options]``: the voltage range, the filters below Nyquist."""
    if not options["slave_voltage_min"] < options["slave_voltage_max"]:
        raise DesignError(f"{_where(source, 'options', 'slave_voltage_min')} = {options['slave_voltage_min']} "
                          f"must be below slave_voltage_max = {options['slave_voltage_max']}")
    nyquist = 0.5 / sample_time
    for key in ("lowpass_hz", "velocity_lowpass_hz"):
        if options[key] >= nyquist:
            raise DesignError(f"{_where(source, 'options', key)} = {options[key]} Hz is not below the Nyquist "
                              f"frequency {nyquist:g} Hz of sample_time = {sample_time} s: lower it, or set 0 "
                              "to switch the filter off")


#: Largest count a [runtime] limit may hold (cycles); the C loop enforces the same (tm_options.c).
RUNTIME_COUNT_MAX = 10000
_RANGES = ("theta", "q2", "F1", "F2", "master_voltage", "slave_voltage")
#: [runtime] keys with a range of their own: key -> (lo, hi, what).
_RUNTIME_RANGES = {
    "stale_cycles": (1, RUNTIME_COUNT_MAX, "an integer number of cycles"),
    "missed_periods_max": (1, RUNTIME_COUNT_MAX, "an integer number of periods"),
    "tuning_energy_max": (0.0, 1.0, "joules"),
    "udp_port": (1, 65535, "a port"),
    "telemetry_port": (0, 65535, "a port (0: off)"),
    "tuning_port": (0, 65535, "a port (0: off)"),
    "telemetry_decimation": (1, 1000000, "cycles per datagram"),
}


def _check_limits(options: Mapping, runtime: Mapping, source: str) -> None:
    """The [runtime] limits and their consistency with [options] (issue 12): every range with
    min < max, the counts, ports and energies of :data:`_RUNTIME_RANGES` in range, and the
    controller's saturation ([options] voltages) inside the loop's voltage ranges ([runtime]: what
    the amplifiers take), since the loop clamps to the latter without the controller knowing."""
    for name in _RANGES:
        lo, hi = runtime[f"{name}_min"], runtime[f"{name}_max"]
        if not lo < hi:
            raise DesignError(f"{_where(source, 'runtime', name + '_min')} = {lo!r} must be below "
                              f"{name}_max = {hi!r}")
    for key, (lo, hi, what) in _RUNTIME_RANGES.items():
        v = runtime[key]
        if isinstance(v, bool) or not lo <= v <= hi:
            raise DesignError(f"{_where(source, 'runtime', key)} = {v!r}: expected {what} in [{lo}, {hi}]")
    if runtime["udp_auth"] not in ("auto", "on", "off"):
        raise DesignError(f"{_where(source, 'runtime', 'udp_auth')} = {runtime['udp_auth']!r}: expected \"auto\", "
                          "\"on\" or \"off\"")
    if not 0.0 <= options["saturation_duty_max"] <= 1.0:
        raise DesignError(f"{_where(source, 'options', 'saturation_duty_max')} = {options['saturation_duty_max']!r}: "
                          "expected a fraction in [0, 1]")
    vm = options["master_voltage_max"]
    for opt, val, rt, inside in (("master_voltage_max", -vm, "master_voltage_min", lambda a, b: a >= b),
                                 ("master_voltage_max", vm, "master_voltage_max", lambda a, b: a <= b),
                                 ("slave_voltage_min", options["slave_voltage_min"], "slave_voltage_min",
                                  lambda a, b: a >= b),
                                 ("slave_voltage_max", options["slave_voltage_max"], "slave_voltage_max",
                                  lambda a, b: a <= b)):
        if not inside(val, runtime[rt]):
            raise DesignError(f"{_where(source, 'options', opt)}: the controller saturates at {val:g} V, outside "
                              f"[runtime] {rt} = {runtime[rt]:g} V (the amplifier's range): the loop would clamp what "
                              "the controller believes it applied; narrow the option or, if the amplifier takes "
                              "it, widen the runtime limit")


#: Every slave name a family member may add to the paper's (docs/model_family.md).
_FAMILY_NAMES = family_believed_names(SlaveStructure(MAX_ELEMENTS, "quadratic", MAX_CREEP, "quadratic"))


def _parameter_section(table: dict, model: str, source: str, base: Path | None) -> ParameterSet:
    if model == "master":
        spec = MASTER_SPEC
    else:
        names = [k for k in table if k != "file"]
        if set(names) & set(_FAMILY_NAMES):  # a family member's names (elements 2 ... N, K_quad, creep)
            try:
                spec = spec_of("slave", names)
            except ParameterError as exc:
                raise DesignError(f"{_where(source, model)}: {exc}") from None
        else:
            spec = SLAVE_SPEC
    if "file" in table:
        extra = [k for k in table if k != "file"]
        if extra:
            raise DesignError(f"{_where(source, model, extra[0])}: with 'file' the section [{model}] "
                              "must hold nothing else (edit the parameter file instead)")
        ref = Path(table["file"])
        if not ref.is_absolute() and base is not None:
            ref = base / ref
        try:
            return load_parameters(ref, model)
        except ParameterError as exc:
            raise DesignError(f"{_where(source, model, 'file')}: {exc}") from None
    _unknown(table, list(spec) + ["file"], source, model)
    missing = [k for k in spec if k not in table]
    if missing:
        raise DesignError(f"{_where(source, model, missing[0])} is missing: [{model}] needs "
                          f"{list(spec)} or file = \"PARAMS.json\"")
    try:
        return ParameterSet(model, table)
    except ParameterError as exc:
        raise DesignError(f"{_where(source, model)}: {exc}") from None


# ----------------------------------------------------------------------------------------------

def design_from_dict(data: Mapping, source: str = "<design>", path: Path | None = None) -> Design:
    """Validate a parsed design table (the TOML layout of the module docstring).

    Parameters
    ----------
    data : mapping
        Parsed TOML.
    source : str
        Name used in error messages (the file name).
    path : Path, optional
        The design file (relative ``file =`` references resolve against its directory).

    Raises
    ------
    DesignError
        Naming the file, section and key of any unknown, missing or non-physical value.
    """
    if not isinstance(data, Mapping):
        raise DesignError(f"{source}: expected a TOML table at top level")
    _unknown(data, TOP_KEYS, source, "")
    base = path.parent if path is not None else None
    for sec in REQUIRED_SECTIONS:
        _table(data, sec, source)
    master = _parameter_section(_table(data, "master", source), "master", source, base)
    slave = _parameter_section(_table(data, "slave", source), "slave", source, base)

    scaling = _table(data, "scaling", source)
    _unknown(scaling, ["k_p", "k_f"], source, "scaling")
    if "k_f" not in scaling:
        raise DesignError(f"{_where(source, 'scaling', 'k_f')} is missing: [scaling] needs k_f "
                          "(and optionally k_p, default 1e-4/(L_eff*pi))")
    k_f = _number(scaling["k_f"], "positive", source, "scaling", "k_f", "force scaling, eq. (7)")
    if "k_p" in scaling:
        k_p = _number(scaling["k_p"], "positive", source, "scaling", "k_p", "position scaling, eq. (7)")
    else:
        k_p = position_scale(master["L_eff"])

    ctrl_table = _table(data, "controller", source)
    sample_time = DEFAULT_SAMPLE_TIME
    if "sample_time" in ctrl_table and "sample_time" in data:
        raise DesignError(f"{_where(source, 'controller', 'sample_time')}: sample_time is given "
                          "both at top level and in [controller]; keep one")
    for holder, sec in ((data, ""), (ctrl_table, "controller")):
        if "sample_time" in holder:
            sample_time = _number(holder["sample_time"], "positive", source, sec, "sample_time",
                                  "controller period Ts [s]")
            if not sample_time < SAMPLE_TIME_MAX:
                raise DesignError(f"{_where(source, sec, 'sample_time')} = {sample_time} s is not a controller "
                                  f"period: expected 0 < Ts < {SAMPLE_TIME_MAX:g} s (the paper's is 1e-4 s, 10 kHz)")
    ctrl_table.pop("sample_time", None)
    controller = _keyed(ctrl_table, CONTROLLER_KEYS, source, "controller")

    fw_table = _table(data, "flywheels", source)
    _unknown(fw_table, FLYWHEELS, source, "flywheels")
    flywheels = {}
    for name in FLYWHEELS:
        sec = f"flywheels.{name}"
        if name not in fw_table:
            raise DesignError(f"{source}: missing section [{sec}] (keys {list(FLYWHEEL_KEYS)})")
        if not isinstance(fw_table[name], Mapping):
            raise DesignError(f"{source}: '{sec}' must be a section [{sec}]")
        flywheels[name] = _keyed(fw_table[name], FLYWHEEL_KEYS, source, sec)

    bounds = _keyed(_table(data, "bounds", source), BOUND_KEYS, source, "bounds", OPTIONAL_BOUND_KEYS)

    unc = _table(data, "uncertainty", source, required=False)
    family = family_believed_names(slave.structure)  # a member's further slave values may be believed too
    _unknown(unc, BELIEVED_KEYS + family, source, "uncertainty")
    identified = Design(None, master, slave, k_p, k_f, controller, flywheels, bounds, {}).identified()
    believed = dict(identified)
    for k, v in unc.items():
        bound = BELIEVED_BOUNDS[k] if k in BELIEVED_BOUNDS else slave.spec[k].bound
        believed[k] = _number(v, bound, source, "uncertainty", k, f"believed value of {k}")

    options = _settings(_table(data, "options", source, False), OPTIONS, source, "options")
    _check_options(options, sample_time, source)

    unexplained = _table(data, "unexplained", source, required=False)
    _unknown(unexplained, UNEXPLAINED_KEYS, source, "unexplained")
    unexplained = {k: _number(v, "finite", source, "unexplained", k) for k, v in unexplained.items()}

    runtime = _settings(_table(data, "runtime", source, False), RUNTIME, source, "runtime")
    _check_limits(options, runtime, source)
    return Design(
        path=path,
        master=master,
        slave=slave,
        k_p=k_p,
        k_f=k_f,
        controller=controller,
        flywheels=flywheels,
        bounds=bounds,
        believed=believed,
        sample_time=sample_time,
        scenario=_settings(_table(data, "scenario", source, False), SCENARIO, source, "scenario"),
        options=options,
        runtime=runtime,
        unexplained=unexplained,
        believed_given=tuple(k for k in BELIEVED_KEYS + family if k in unc),
        sources={m: _source(_table(data, m, source), base) for m in ("master", "slave")},
    )


def _source(table: Mapping, base: Path | None) -> str:
    if "file" not in table:
        return "inline"
    ref = Path(table["file"])
    return str(ref if ref.is_absolute() or base is None else base / ref)


def load_design(path: str | Path) -> Design:
    """Load and validate a design TOML file.

    Parameters
    ----------
    path : str or Path
        The design file (layout in the module docstring).

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        When the file is missing, not TOML, or has an unknown, missing or non-physical key; the
        message names the file and the key.
    """
    path = Path(path)
    if not path.is_file():
        raise DesignError(f"design file {path} does not exist")
    try:
        data = tomllib.loads(read_text(path, DesignError, "TOML file"))
    except tomllib.TOMLDecodeError as exc:
        raise DesignError(f"{path}: not valid TOML: {exc}") from None
    return design_from_dict(data, str(path), path)


def design_to_dict(design: Design) -> dict:
    """The TOML layout of ``design`` (self-contained: parameters inlined, k_p explicit).

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.
    """
    data: dict = {"sample_time": design.sample_time}
    data["master"] = dict(design.master)
    data["slave"] = dict(design.slave)
    data["scaling"] = {"k_p": design.k_p, "k_f": design.k_f}
    data["controller"] = dict(design.controller)
    data["flywheels"] = {k: dict(v) for k, v in design.flywheels.items()}
    data["bounds"] = dict(design.bounds)
    ident = design.identified()
    unc = {k: v for k, v in design.believed.items()
           if k in design.believed_given or v != ident[k]}
    if unc:
        data["uncertainty"] = unc
    data["scenario"] = copy.deepcopy(design.scenario)
    data["options"] = copy.deepcopy(design.options)
    if design.runtime:
        data["runtime"] = copy.deepcopy(design.runtime)
    if design.unexplained:
        data["unexplained"] = dict(design.unexplained)
    return data


def save_design(design: Design, path: str | Path, header: str = "") -> Path:
    """Write ``design`` as TOML (temporary file + rename, so a good file is never half-written).

    Parameters
    ----------
    design : Design
    path : str or Path
    header : str, optional
        Comment lines written at the top (each prefixed with ``# ``).
    """
    path = Path(path)
    text = tomli_w.dumps(design_to_dict(design))
    if header:
        text = "".join(f"# {line}\n" for line in header.splitlines()) + text
    # refuse to write something that does not load back
    design_from_dict(tomllib.loads(text), str(path), path)
    return atomic_write(path, text)
