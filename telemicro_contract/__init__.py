"""The contract between the stages: every name, order, unit, bound and default that crosses from
identification (``telemicro_id``) to design (``telemicro_design``) to the runtime
(``telemicro_runtime``), in one place below all three.  It depends on nothing of ours.

=========================  =====================================================================
module                     owns
=========================  =====================================================================
``errors``                 the error bases (input vs solver) every package derives from
``values``                 the one number validator (positive, nonnegative, finite, count)
``parameters``             model parameter specs (units, bounds) and identifiable combinations
``conditions``             the slave's conditions (6), (10), (14) and the gate's comparison
``settings``               typed settings with defaults (the design file's optional sections)
``sections``               the design file's sections, keys, bounds and defaults
``signals``                controller/plant signal names and orders, amplifier ranges
``runtime``                ``[runtime]``: the loop's safety limits and rig link settings
``formats``                experiment files and the C loop's log: kinds, columns, units
``packets``                the online-tuning packet layout and status codes
``io``                     atomic writes and the outputs of one command
``cli``                    the exit-status contract of the command lines
``logs``                   progress and warnings through logging; the command lines' stderr
``executors``              one interface to run many tasks: this process, a local pool or Dask
=========================  =====================================================================

Everything here is frozen (tuples, read-only mappings, frozen dataclasses) and checked once when
the module is imported.  The generated C header ``tm_contract.h``
(``telemicro_runtime.contract_c``) is written from these tables.
"""
from importlib.metadata import PackageNotFoundError as _NotInstalled, version as _version

try:
    #: The version of the installed ``telemicro`` distribution (pyproject.toml), one for all packages.
    __version__ = _version("telemicro")
except _NotInstalled:  # pragma: no cover - run from a source tree without installing
    __version__ = "0+unknown"


def lazy_api(package: str, api: dict):
    """``(__getattr__, __dir__)`` for a package whose names are imported from its modules on first use.

    Parameters
    ----------
    package : str
        The package (``__name__``).
    api : dict
        ``{name: module}``: ``name`` is ``package.module.name``.

    Returns
    -------
    tuple of callables
    """
    import importlib
    import sys

    def __getattr__(name):
        if name in api:
            value = getattr(importlib.import_module(f"{package}.{api[name]}"), name)
            setattr(sys.modules[package], name, value)
            return value
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(set(vars(sys.modules[package])) | set(api))

    return __getattr__, __dir__
