"""C code generation for the real-time loop: the controller step (and the simulated rig's plant).

``generate(DESIGN.toml, DIR)`` runs the deployment gate (``telemicro_design.passivity``: every
check of the paper's conditions (10), Proposition 1, (23), (25), (35), (42), (43), (48)), refuses
a failing design unless ``force=True`` (the run then records ``"forced": true``), and writes into
DIR:

``controller_step.c/.h``
    ``casadi.CodeGenerator`` output of the controller's one-sample step
    ``(meas[4], state, par) -> (cmd[4], state_next, diag)``, the same function that
    ``telemicro_design.closed_loop.simulate`` runs.
``plant_step.c/.h``
    the simulated rig: ``plant_step(x, volt[2], t) -> (x_next, meas[4])`` and
    ``plant_output(x, t) -> meas`` (the master, slave and LuGre equations of
    ``telemicro_id.models`` with the human operator and the wall of the design's scenario).
``tm_design.h``, ``tm_design.c``
    the design's numbers: controller parameters and initial state, plant initial state,
    sample time, the safety limits (``[runtime]``), names of the state and diagnostic signals.
``runtime/``
    the hand-written C11/POSIX runtime (loop, rig interface, sim backend, logger, safety).
``Makefile``
    ``make`` builds ``telemicro_rt`` (the loop), ``tm_bench`` and ``libtelemicro_gen.so``
    standalone: nothing but gcc and make needed.
``manifest.json``
    what was generated from what (design path and sha256, gate verdict, forced, CasADi
    version, sizes).

The generated functions allocate nothing and keep no mutable static state
(:func:`check_object_symbols` proves it on the compiled objects); the runtime sizes their
work vectors once at start-up from the generated ``*_work`` functions.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import casadi as ca
import numpy as np

from telemicro_contract.errors import InputError, SolverError
from telemicro_contract.runtime import LIMIT_KEYS, RUNTIME_DEFAULTS as _RUNTIME_DEFAULTS
from telemicro_contract.signals import CMD_NAMES, MEAS_NAMES, N_CMD_RIG, OUT_NAMES
from telemicro_design.design import RUNTIME_COUNT_MAX as COUNT_MAX

from .contract_c import write_contract_header

from . import seal

__all__ = [
    "CodegenError",
    "DesignRejected",
    "GeneratedSources",
    "RUNTIME_LIMIT_DEFAULTS",
    "C_SOURCES",
    "generate",
    "generate_sources",
    "run_gate",
    "runtime_limits",
]

#: Hand-written runtime sources shipped with the package (copied into DIR/runtime).
C_SOURCES = Path(__file__).resolve().parent / "c"

_COUNT_KEYS = ("stale_cycles", "missed_periods_max")

#: Safety limits of the loop, from ``telemicro_contract.runtime.LIMITS`` (the design's
#: ``[runtime]`` section overrides them).  Ranges are generous physical bounds: a sensor outside
#: them is broken, not merely far away.
RUNTIME_LIMIT_DEFAULTS: dict[str, float] = {k: _RUNTIME_DEFAULTS[k] for k in LIMIT_KEYS}

#: Compiler flags of our own C (the generated Makefile's CFLAGS and the rig simulator's build).
CFLAGS = ("-O2", "-std=c11", "-D_GNU_SOURCE", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off", "-fPIC")


class CodegenError(InputError):
    """The functions or numbers handed to the code generator do not fit the runtime's API."""


class DesignRejected(SolverError):
    """The design fails the deployment gate (``telemicro-design check``); ``--force`` overrides."""


@dataclass(frozen=True)
class GeneratedSources:
    """What :func:`generate_sources` wrote.

    Attributes
    ----------
    out : Path
        The output directory.
    files : list of Path
        Every file written.
    manifest : dict
        The content of ``manifest.json``.
    """

    out: Path
    files: list = field(default_factory=list)
    manifest: dict = field(default_factory=dict)


def runtime_limits(runtime: Mapping | None = None) -> dict:
    """The loop's safety limits: :data:`RUNTIME_LIMIT_DEFAULTS` overridden by ``runtime``.

    Only the limit keys are taken from ``runtime`` (a design's ``[runtime]`` section may hold
    other settings too).

    Parameters
    ----------
    runtime : mapping, optional
        A design's ``[runtime]`` section.

    Raises
    ------
    CodegenError
        If a limit is not a finite number, a minimum is not below its maximum, or
        ``stale_cycles`` / ``missed_periods_max`` is not an integer in [1, :data:`COUNT_MAX`].
    """
    lim = dict(RUNTIME_LIMIT_DEFAULTS)
    for key, val in (runtime or {}).items():
        if key in lim:
            lim[key] = val
    for key, val in lim.items():
        if not isinstance(val, (int, float)) or isinstance(val, bool) or not math.isfinite(val):
            raise CodegenError(f"[runtime] {key} = {val!r}: expected a finite number")
    for name in MEAS_NAMES + OUT_NAMES:
        lo, hi = lim[f"{name}_min"], lim[f"{name}_max"]
        if not lo < hi:
            raise CodegenError(f"[runtime] {name}_min = {lo} must be below {name}_max = {hi}")
    if not lim["tuning_energy_max"] >= 0:
        raise CodegenError(f"[runtime] tuning_energy_max = {lim['tuning_energy_max']!r}: expected joules >= 0")
    for key in _COUNT_KEYS:
        if int(lim[key]) != lim[key] or not 1 <= lim[key] <= COUNT_MAX:
            raise CodegenError(f"[runtime] {key} = {lim[key]!r}: expected an integer in [1, {COUNT_MAX}] (cycles)")
        lim[key] = int(lim[key])
    return lim


def _check_io(f: ca.Function, what: str, names_in: Sequence[str], names_out: Sequence[str],
              sizes: Mapping[str, int]) -> None:
    if f.name_in() != list(names_in) or f.name_out() != list(names_out):
        raise CodegenError(f"{what}: expected inputs {list(names_in)} and outputs {list(names_out)}, "
                           f"got {f.name_in()} -> {f.name_out()}")
    for name, n in sizes.items():
        shape = f.size_in(name) if name in names_in else f.size_out(name)
        if shape != (n, 1):
            raise CodegenError(f"{what}: '{name}' must be a column of {n}, got shape {shape}")
    for i in range(f.n_in()):
        if f.size2_in(i) > 1:
            raise CodegenError(f"{what}: input '{f.name_in(i)}' must be a column vector, got {f.size_in(i)}")
    for i in range(f.n_out()):
        if f.size2_out(i) > 1:
            raise CodegenError(f"{what}: output '{f.name_out(i)}' must be a column vector, got {f.size_out(i)}")


def _as_sx(f: ca.Function) -> ca.Function:
    return f.expand() if f.is_a("MXFunction") else f


def _vector(values, n: int, what: str) -> np.ndarray:
    v = np.asarray(values, dtype=float).ravel()
    if v.shape != (n,):
        raise CodegenError(f"{what}: expected {n} values, got {v.size}")
    bad = np.flatnonzero(~np.isfinite(v))
    if bad.size:
        raise CodegenError(f"{what}: entry {bad[0]} is {v[bad[0]]} (not finite)")
    return v


def _c_value(v: float) -> str:
    v = float(v)
    if np.isfinite(v):
        return repr(v)
    if np.isinf(v):
        return "INFINITY" if v > 0 else "-INFINITY"
    raise CodegenError(f"a table value is {v}: not a number")


def _c_array(values: Sequence[float]) -> str:
    if len(values) == 0:
        return "{0.0}"
    return "{" + ", ".join(_c_value(v) for v in values) + "}"


def _c_str(s: str) -> str:
    return json.dumps(s, ensure_ascii=True)  # a JSON string literal is a valid C string literal


def _c_names(names: Sequence[str]) -> str:
    if len(names) == 0:
        return "{\"\"}"
    return "{" + ", ".join(_c_str(n) for n in names) + "}"


def _codegen(funcs: Sequence[ca.Function], name: str, out: Path) -> None:
    cg = ca.CodeGenerator(name, {
        "with_header": True,
        "casadi_real": "double",
        "casadi_int": "long long int",
        "with_mem": False,
        "main": False,
        "mex": False,
        "verbose": False,
    })
    for f in funcs:
        cg.add(f)
    cg.generate(str(out) + os.sep)


def _names(names, n: int, prefix: str, what: str) -> list[str]:
    if names is None:
        return [f"{prefix}{i}" for i in range(n)]
    names = [str(s) for s in names]
    if len(names) != n:
        raise CodegenError(f"{what}: {len(names)} names for {n} entries")
    for s in names:
        if not s or not all(c.isalnum() or c == "_" for c in s):
            raise CodegenError(f"{what}: name {s!r} must be letters, digits and '_' (it becomes a CSV column)")
    return names


@dataclass(frozen=True)
class _Table:
    """One constant table of tm_design.c: its seal tag and kind, its values, and the C
    expression ``tm_design_seal`` feeds to the seal (``ref`` with ``n`` values)."""

    tag: str
    kind: str
    values: tuple
    ref: str
    n: str


def _design_tables(*, sample_time, duration, par, s0, x0, xnames, snames, dnames, pnames, design_name,
                   design_sha256, forced, gate_failed, lim, box_lo, box_hi) -> list[_Table]:
    """Every constant table of tm_design.c, in the order both seals (seal.py, tm_seal.c) read them."""
    T = _Table
    return [
        T("sample_time", "f64", (sample_time,), "&tm_sample_time", "1"),
        T("duration_default", "f64", (duration,), "&tm_duration_default", "1"),
        T("controller_par", "f64", tuple(par), "tm_controller_par", "TM_N_PAR"),
        T("controller_state0", "f64", tuple(s0), "tm_controller_state0", "TM_N_STATE"),
        T("plant_x0", "f64", tuple(x0), "tm_plant_x0", "TM_N_PLANT_X"),
        T("cmd_extra_names", "str", tuple(xnames), "tm_cmd_extra_names", "TM_N_CMD_OUT - 4"),
        T("state_names", "str", tuple(snames), "tm_state_names", "TM_N_STATE"),
        T("diag_names", "str", tuple(dnames), "tm_diag_names", "TM_N_DIAG"),
        T("par_names", "str", tuple(pnames), "tm_par_names", "TM_N_PAR"),
        T("design_name", "str", (design_name,), "(const char *const[]){tm_design_name}", "1"),
        T("design_sha256", "str", (design_sha256,), "(const char *const[]){tm_design_sha256}", "1"),
        T("forced", "i64", (int(forced),), "(const long long[]){tm_forced}", "1"),
        T("gate_failed", "str", (gate_failed,), "(const char *const[]){tm_gate_failed}", "1"),
        T("limits.meas_min", "f64", tuple(lim[f"{n}_min"] for n in MEAS_NAMES), "tm_limits_default.meas_min", "TM_N_MEAS"),
        T("limits.meas_max", "f64", tuple(lim[f"{n}_max"] for n in MEAS_NAMES), "tm_limits_default.meas_max", "TM_N_MEAS"),
        T("limits.volt_min", "f64", tuple(lim[f"{n}_min"] for n in OUT_NAMES), "tm_limits_default.volt_min", "TM_N_OUT"),
        T("limits.volt_max", "f64", tuple(lim[f"{n}_max"] for n in OUT_NAMES), "tm_limits_default.volt_max", "TM_N_OUT"),
        T("limits.counts", "i64", (lim["stale_cycles"], lim["missed_periods_max"]),
          "(const long long[]){tm_limits_default.stale_cycles, tm_limits_default.missed_periods_max}", "2"),
        T("limits.tune_energy_max", "f64", (lim["tuning_energy_max"],), "&tm_limits_default.tune_energy_max", "1"),
        T("tune_box_min", "f64", tuple(box_lo), "tm_tune_box_min", "TM_N_PAR"),
        T("tune_box_max", "f64", tuple(box_hi), "tm_tune_box_max", "TM_N_PAR"),
    ]


def _design_c(tables: Sequence[_Table], design_name: str, tables_sha256: str) -> str:
    v = {t.tag: t.values for t in tables}
    lim = [_c_array(v[f"limits.{k}"]) for k in ("meas_min", "meas_max", "volt_min", "volt_max")]
    counts = v["limits.counts"]
    seal_calls = "\n".join(f"    tm_seal_{t.kind}(s, {_c_str(t.tag)}, {t.ref}, {t.n});" for t in tables)
    return f"""/* Generated by telemicro-runtime generate: the numbers of the design {design_name}.
 * Do not edit: the loop recomputes the sha256 of these tables at start-up and refuses to run
 * when it differs from tm_tables_sha256 (sealed by the gate); change the design and regenerate. */
#include <math.h>

#include "tm_runtime.h"
#include "tm_seal.h"

const double tm_sample_time = {v["sample_time"][0]!r};
const double tm_duration_default = {v["duration_default"][0]!r};
const double tm_controller_par[TM_ALLOC(TM_N_PAR)] = {_c_array(v["controller_par"])};
const double tm_controller_state0[TM_ALLOC(TM_N_STATE)] = {_c_array(v["controller_state0"])};
const double tm_plant_x0[TM_ALLOC(TM_N_PLANT_X)] = {_c_array(v["plant_x0"])};
const char *const tm_cmd_extra_names[TM_ALLOC(TM_N_CMD_OUT - 4)] = {_c_names(v["cmd_extra_names"])};
const char *const tm_state_names[TM_ALLOC(TM_N_STATE)] = {_c_names(v["state_names"])};
const char *const tm_diag_names[TM_ALLOC(TM_N_DIAG)] = {_c_names(v["diag_names"])};
const char *const tm_par_names[TM_ALLOC(TM_N_PAR)] = {_c_names(v["par_names"])};
const char tm_design_name[] = {_c_str(v["design_name"][0])};
const char tm_design_sha256[] = {_c_str(v["design_sha256"][0])};
const int tm_forced = {v["forced"][0]};
const char tm_gate_failed[] = {_c_str(v["gate_failed"][0])};
const tm_limits tm_limits_default = {{
    {lim[0]}, {lim[1]}, {lim[2]}, {lim[3]}, {counts[0]}, {counts[1]}, {_c_value(v["limits.tune_energy_max"][0])}
}};
/* The admissible box of each parameter for online tuning (equal bounds: not tunable). */
const double tm_tune_box_min[TM_ALLOC(TM_N_PAR)] = {_c_array(v["tune_box_min"])};
const double tm_tune_box_max[TM_ALLOC(TM_N_PAR)] = {_c_array(v["tune_box_max"])};

const char tm_tables_sha256[] = {_c_str(tables_sha256)};

void tm_design_seal(tm_seal *s)
{{
{seal_calls}
}}
"""


def _makefile(have_plant: bool) -> str:
    gen = "controller_step.c" + (" plant_step.c" if have_plant else "")
    return f"""# Generated by telemicro-runtime generate.  Build with `make` (gcc, make and sha256sum).
#   telemicro_rt          the real-time loop (run ./telemicro_rt --help)
#   tm_bench              the controller step alone, for benchmarks
#   libtelemicro_gen.so   the generated functions, for tests (ctypes)
# Our own C is built with -Wall -Wextra -Werror; CasADi's generated files get
# -Wno-unused-parameter on top (the generated signatures carry iw, w, mem it may not use).
# build/tm_sources.c holds the names of the generated files whose sha256 differs from
# SHA256SUMS: telemicro_rt refuses to start when it is not empty (seal.py, tm_seal.h).
CC       = gcc
OPT      = {CFLAGS[0]}
CFLAGS   = $(OPT) {" ".join(CFLAGS[1:])} -I. -Iruntime
GENFLAGS = $(CFLAGS) -Wno-unused-parameter
LDLIBS   = -lpthread -lm -lcrypto

GEN_SRC  = {gen}
OWN_SRC  = tm_design.c runtime/tm_controller.c runtime/tm_seal.c
RT_SRC   = runtime/tm_main.c runtime/tm_options.c runtime/tm_summary.c runtime/tm_log.c runtime/tm_safety.c \\
           runtime/tm_hist.c runtime/tm_rt.c runtime/tm_json.c runtime/tm_rig_registry.c runtime/tm_rig_sim.c \\
           runtime/tm_watchdog.c
HDRS     = $(wildcard *.h runtime/*.h runtime/*.mk)
SUMMED   = $(shell sed 's/^[0-9a-f]*  //' SHA256SUMS 2>/dev/null)

# A rig backend plugs in here: runtime/rigs.mk (copied from telemicro_runtime/c/rigs.mk when it
# exists) may add to RT_SRC, CFLAGS and LDLIBS; tm_rig_registry.c lists the backends.
-include runtime/rigs.mk

GEN_OBJ  = $(GEN_SRC:%.c=build/%.o)
OWN_OBJ  = $(OWN_SRC:%.c=build/%.o)
RT_OBJ   = $(RT_SRC:%.c=build/%.o)

.PHONY: all clean
all: telemicro_rt tm_bench libtelemicro_gen.so

build/%.o: %.c $(HDRS)
\t@mkdir -p $(dir $@)
\t$(CC) $(if $(filter $<,$(GEN_SRC)),$(GENFLAGS),$(CFLAGS)) -c $< -o $@

build/tm_sources.c: SHA256SUMS $(filter-out SHA256SUMS,$(SUMMED))
\t@mkdir -p build
\t@command -v sha256sum >/dev/null || {{ echo "make: sha256sum (coreutils) is needed to check the generated files" >&2; exit 1; }}
\t@bad=$$(sha256sum -c SHA256SUMS 2>/dev/null | sed -n 's/: FAILED.*$$//p' | tr '\\n' ' '); \\
\t printf '/* Written by make: generated files whose sha256 differs from SHA256SUMS. */\\nconst char tm_sources_modified[] = "%s";\\n' "$$bad" > $@; \\
\t test -z "$$bad" || echo "make: WARNING: generated file(s) changed since generate: $$bad- telemicro_rt will refuse to run" >&2

build/tm_sources.o: build/tm_sources.c
\t$(CC) $(CFLAGS) -c $< -o $@

telemicro_rt: $(GEN_OBJ) $(OWN_OBJ) $(RT_OBJ) build/tm_sources.o
\t$(CC) $(OPT) -o $@ $^ $(LDLIBS)

tm_bench: $(GEN_OBJ) $(OWN_OBJ) build/runtime/tm_bench.o
\t$(CC) $(OPT) -o $@ $^ $(LDLIBS)

libtelemicro_gen.so: $(GEN_OBJ) $(OWN_OBJ)
\t$(CC) -shared -o $@ $^ -lm -lcrypto

clean:
\trm -rf build telemicro_rt tm_bench libtelemicro_gen.so
"""


def generate_sources(
    out: str | Path,
    controller: ca.Function,
    *,
    parameters: Sequence[float],
    initial_state: Sequence[float],
    sample_time: float,
    plant: ca.Function | None = None,
    plant_initial_state: Sequence[float] | None = None,
    plant_output: ca.Function | None = None,
    cmd_names: Sequence[str] | None = None,
    state_names: Sequence[str] | None = None,
    diag_names: Sequence[str] | None = None,
    par_names: Sequence[str] | None = None,
    storage: ca.Function | None = None,
    tune_box: tuple[Sequence[float], Sequence[float]] | None = None,
    runtime: Mapping | None = None,
    duration: float = 15.0,
    design_name: str = "",
    design_sha256: str = "",
    forced: bool = False,
    gate: Mapping | None = None,
    inputs: Mapping | None = None,
) -> GeneratedSources:
    """Write the C sources, the design's numbers and the Makefile into ``out``.

    Parameters
    ----------
    out : str or Path
        Output directory (created; files already there are replaced one by one, each only
        after everything was generated).
    controller : casadi.Function
        ``(meas[4], state, par) -> (cmd[4], state_next, diag)``: meas = theta [rad],
        q2 [m], F1 [N], F2 [N]; cmd = T1, T2, master voltage, slave voltage.
    parameters, initial_state : sequence of float
        The controller's ``par`` vector and its state at t = 0.
    sample_time : float
        The loop's period Ts [s].
    plant : casadi.Function, optional
        The simulated rig ``(x, volt[2], t) -> (x_next, meas[4])``.
    plant_output : casadi.Function, optional
        ``(x, t) -> meas``, what the rig reads at the start of a cycle (the state x at time
        t).  Without it, ``plant``'s ``meas`` is used, which then must not depend on ``volt``.
    plant_initial_state : sequence of float, optional
        x at t = 0 (required with ``plant``).
    cmd_names : sequence of str, optional
        Names of the controller's ``cmd`` entries beyond the first four (log ``cmd_<name>``).
    state_names, diag_names : sequence of str, optional
        Log column names (``state_<name>``, ``diag_<name>``).
    par_names : sequence of str, optional
        Names of the ``par`` entries (``tm_par_names``: tuning records and the loop's check that
        its voltage limits contain the controller's ``v_master_max``, ``v_slave_min/max``).
    storage : casadi.Function, optional
        ``(state, par) -> storage`` [J], the controller's stored energy
        (:func:`telemicro_design.controller.controller_storage_function`): online tuning refuses
        a change that would raise its sum at the loop's current state.
    tune_box : (sequence of float, sequence of float), optional
        The admissible box of every ``par`` entry for online tuning (lo, hi; equal = not tunable),
        compiled in and enforced by the loop.  Default: unbounded (a test double).
    runtime : mapping, optional
        Safety limits overriding :data:`RUNTIME_LIMIT_DEFAULTS`.
    duration : float
        Default run length [s] (the scenario's).
    design_name, design_sha256 : str
        Recorded in the binary and in every run summary (``design_sha256``: the resolved design
        of :func:`telemicro_runtime.seal.design_digest`; a tuning update must carry it).
    forced : bool
        Whether the gate was overridden (sealed into the binary; every run says so).
    gate : mapping, optional
        The gate's verdict, copied into ``manifest.json``; its ``failed`` checks are compiled in.
    inputs : mapping, optional
        The design files (``{role: {"path", "sha256"}}``) that ``run`` checks again.

    Returns
    -------
    GeneratedSources

    Raises
    ------
    CodegenError
        When a function's inputs/outputs or a number do not fit; nothing is written then.
    """
    out = Path(out)
    _check_io(controller, "controller", ["meas", "state", "par"], ["cmd", "state_next", "diag"], {"meas": len(MEAS_NAMES)})
    n_cmd = controller.size1_out("cmd")
    if n_cmd < N_CMD_RIG:
        raise CodegenError(f"controller: 'cmd' must hold at least {', '.join(CMD_NAMES[:N_CMD_RIG])} "
                           f"({N_CMD_RIG} entries), got {n_cmd}")
    n_state = controller.size1_in("state")
    if controller.size1_out("state_next") != n_state:
        raise CodegenError(f"controller: state_next has {controller.size1_out('state_next')} entries, "
                           f"state has {n_state}")
    n_par, n_diag = controller.size1_in("par"), controller.size1_out("diag")
    par = _vector(parameters, n_par, "controller parameters")
    s0 = _vector(initial_state, n_state, "controller initial state")
    if not (isinstance(sample_time, (int, float)) and math.isfinite(sample_time) and 0 < sample_time < 1):
        raise CodegenError(f"sample_time = {sample_time!r}: expected seconds in (0, 1), e.g. 1e-4")
    if not (math.isfinite(duration) and duration > 0):
        raise CodegenError(f"duration = {duration!r}: expected a positive number of seconds")
    xnames = _names(cmd_names, n_cmd - 4, "c", "cmd_names")
    snames = _names(state_names, n_state, "s", "state_names")
    dnames = _names(diag_names, n_diag, "d", "diag_names")
    pnames = _names(par_names, n_par, "p", "par_names")
    lim = runtime_limits(runtime)
    gate_failed = ", ".join((gate or {}).get("failed") or [])

    ctl = _as_sx(controller)
    m, s, p = (ca.SX.sym(n, ctl.size1_in(i)) for i, n in enumerate(["meas", "state", "par"]))
    ctl = ca.Function("controller_step", [m, s, p], ctl(m, s, p), ["meas", "state", "par"],
                      ["cmd", "state_next", "diag"])
    funcs_ctl = [ctl]
    n_storage = 0
    if storage is not None:
        _check_io(storage, "storage", ["state", "par"], ["storage"], {"state": n_state, "par": n_par})
        st = _as_sx(storage)
        n_storage = st.size1_out(0)
        funcs_ctl.append(ca.Function("controller_storage", [s, p], [st(s, p)], ["state", "par"], ["storage"]))
    if tune_box is None:
        box_lo, box_hi = np.full(n_par, -np.inf), np.full(n_par, np.inf)
    else:
        box_lo, box_hi = (np.asarray(b, float).ravel() for b in tune_box)
        if box_lo.shape != (n_par,) or box_hi.shape != (n_par,) or np.isnan(box_lo).any() or np.isnan(box_hi).any() \
                or not (np.all(box_lo <= par) and np.all(par <= box_hi)):
            raise CodegenError(f"tune_box: expected {n_par} bounds each, lo <= parameters <= hi")
    funcs_plant = None
    nx = 0
    x0 = np.zeros(0)
    if plant is not None:
        _check_io(plant, "plant", ["x", "volt", "t"], ["x_next", "meas"], {"volt": 2, "t": 1, "meas": 4})
        nx = plant.size1_in("x")
        if plant.size1_out("x_next") != nx:
            raise CodegenError(f"plant: x_next has {plant.size1_out('x_next')} entries, x has {nx}")
        if plant_initial_state is None:
            raise CodegenError("plant given without plant_initial_state: pass the plant's x at t = 0")
        x0 = _vector(plant_initial_state, nx, "plant initial state")
        pl = _as_sx(plant)
        x, v, t = ca.SX.sym("x", nx), ca.SX.sym("volt", 2), ca.SX.sym("t")
        xn, meas = pl(x, v, t)
        if plant_output is not None:
            _check_io(plant_output, "plant_output", list(plant_output.name_in()), ["meas"], {"meas": 4})
            if plant_output.n_in() != 2 or plant_output.size_in(0) != (nx, 1) or plant_output.size_in(1) != (1, 1):
                raise CodegenError(f"plant_output: expected inputs (x[{nx}], t), got "
                                   f"{plant_output.name_in()} of sizes {[plant_output.size_in(i) for i in range(plant_output.n_in())]}")
            meas = _as_sx(plant_output)(x, t)
        elif ca.depends_on(meas, v):
            raise CodegenError("plant: 'meas' depends on 'volt'; the rig is read before the command is "
                               "computed, so pass plant_output(x, t) -> meas (the reading at the start of a cycle)")
        funcs_plant = [
            ca.Function("plant_step", [x, v, t], [xn], ["x", "volt", "t"], ["x_next"]),
            ca.Function("plant_output", [x, t], [meas], ["x", "t"], ["meas"]),
        ]

    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".generate-", dir=out))
    try:
        _codegen(funcs_ctl, "controller_step", tmp)
        if funcs_plant:
            _codegen(funcs_plant, "plant_step", tmp)
        have_plant = int(funcs_plant is not None)
        (tmp / "tm_design.h").write_text(f"""/* Generated by telemicro-runtime generate: sizes of the design {design_name}. */
#ifndef TM_DESIGN_H
#define TM_DESIGN_H

#define TM_N_CMD_OUT {n_cmd}
#define TM_N_STATE {n_state}
#define TM_N_DIAG {n_diag}
#define TM_N_PAR {n_par}
#define TM_HAVE_PLANT {have_plant}
#define TM_N_PLANT_X {nx}
#define TM_HAVE_STORAGE {int(n_storage > 0)}
#define TM_N_STORAGE {n_storage}

extern const double tm_sample_time;
extern const double tm_duration_default;
extern const double tm_controller_par[];
extern const double tm_controller_state0[];
extern const double tm_plant_x0[];
extern const char *const tm_cmd_extra_names[];
extern const char *const tm_state_names[];
extern const char *const tm_diag_names[];
extern const char *const tm_par_names[];
extern const char tm_design_name[];
extern const char tm_design_sha256[];
extern const int tm_forced;
extern const char tm_gate_failed[];
extern const double tm_tune_box_min[];
extern const double tm_tune_box_max[];

#endif
""")
        tables = _design_tables(sample_time=float(sample_time), duration=float(duration), par=par, s0=s0, x0=x0,
                                xnames=xnames, snames=snames, dnames=dnames, pnames=pnames, design_name=design_name,
                                design_sha256=design_sha256, forced=bool(forced), gate_failed=gate_failed, lim=lim,
                                box_lo=box_lo, box_hi=box_hi)
        tables_sha256 = seal.tables_digest((t.tag, t.kind, t.values) for t in tables)
        (tmp / "tm_design.c").write_text(_design_c(tables, design_name, tables_sha256))
        write_contract_header(tmp)
        (tmp / "Makefile").write_text(_makefile(bool(have_plant)))
        rt = tmp / "runtime"
        rt.mkdir()
        for src in sorted([*C_SOURCES.glob("*.[ch]"), *C_SOURCES.glob("*.mk")]):
            shutil.copy2(src, rt / src.name)
        manifest = {
            "design": design_name,
            "design_sha256": design_sha256,
            "inputs": dict(inputs or {}),
            "forced": bool(forced),
            "gate": dict(gate) if gate is not None else None,
            "tables_sha256": tables_sha256,
            "casadi": ca.__version__,
            "sample_time": float(sample_time),
            "duration": float(duration),
            "sizes": {"meas": len(MEAS_NAMES), "cmd": n_cmd, "state": n_state, "par": n_par, "diag": n_diag, "plant_x": nx},
            "cmd_names": ["T1", "T2", *OUT_NAMES] + xnames,
            "state_names": snames,
            "diag_names": dnames,
            "par_names": pnames,
            "tune_box": {n: [float(lo) if np.isfinite(lo) else None, float(hi) if np.isfinite(hi) else None]
                         for n, lo, hi in zip(pnames, box_lo, box_hi) if lo < hi},
            "storage": n_storage > 0,
            "limits": lim,
            "controller_instructions": int(ctl.n_instructions()),
            "plant": bool(have_plant),
        }
        generated = sorted(str(p.relative_to(tmp)) for p in tmp.rglob("*") if p.is_file())
        manifest["files"] = seal.write_sums(tmp, generated)
        (tmp / seal.MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
        files = []
        for src in sorted(tmp.rglob("*")):
            if src.is_dir():
                continue
            rel = src.relative_to(tmp)
            dst = out / rel
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.replace(src, dst)
            files.append(dst)
        if not have_plant:
            for stale in ("plant_step.c", "plant_step.h"):
                (out / stale).unlink(missing_ok=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return GeneratedSources(out, files, manifest)


def _refuse_uninvertible(design, design_path) -> None:
    """A slave whose actuator force K' v + K_quad v^2 turns over inside the voltage range: no
    controller can apply the forces it computes there (v = phi^-1(u) does not exist), so not even
    ``--force`` generates one (docs/model_family.md); :class:`DesignRejected`'s sibling, bad input."""
    from telemicro_contract.conditions import actuator_invertible

    for label, bel in (("identified", False), ("believed", True)):
        p = design.parameters(bel)
        if "K_quad" not in p:
            return
        c = actuator_invertible(p, design.slave_voltage_range())
        if not c.passed:
            raise CodegenError(f"{design_path}: the slave's asymmetric actuator term cannot be inverted by the "
                               f"controller ({label} parameters), not even --force generates it: {c.message}")


def run_gate(design) -> dict:
    """The deployment gate: every check of :func:`telemicro_design.passivity.check_design`

    (identified and believed parameters), as ``telemicro-design check`` runs it.

    Parameters
    ----------
    design : telemicro_design.design.Design
        The design.

    Returns
    -------
    dict
        ``{"passed": bool, "failed": ["check_id (parameters)", ...]}``.
    """
    from telemicro_design.passivity import check_design

    report = check_design(design, suggest=False)
    return {"passed": bool(report.passed),
            "failed": [f"{c.id} ({c.parameters})" for c in report.failed()]}


def generate(design_path: str | Path, out: str | Path, *, force: bool = False, plant: bool = True) -> GeneratedSources:
    """``telemicro-runtime generate DESIGN.toml --out DIR``: gate, then write the C.

    Parameters
    ----------
    design_path : str or Path
        The design file (``telemicro_design.design.load_design``).
    out : str or Path
        Output directory.
    force : bool
        Generate even when the design fails the gate; every run of the binary then reports
        ``"forced": true``.
    plant : bool
        Also export the plant with the design's scenario, for ``--rig sim``.

    Raises
    ------
    DesignRejected
        When the design fails a check and ``force`` is false; names the failing checks.
    """
    from telemicro_design.closed_loop import plant_function, plant_initial_state, plant_measure
    from telemicro_design.controller import (DIAG_NAMES, controller_function, controller_initial_state,
                                             controller_parameters, controller_storage_function, parameter_names,
                                             state_names)

    from telemicro_design.design import load_design

    from .tuning import admissible_box

    design_path = Path(design_path)
    design = load_design(design_path)
    _refuse_uninvertible(design, design_path)
    gate = run_gate(design)
    if not gate["passed"] and not force:
        raise DesignRejected(
            f"{design_path}: the design fails the deployment gate (checks {', '.join(gate['failed'])}); "
            f"run `telemicro-design check {design_path}` for the margins and --suggest for a fix, "
            "or pass --force to generate anyway (the run will record forced = true)")
    forced = bool(force and not gate["passed"])
    design_sha256, inputs = seal.design_digest(design, forced)
    x0 = np.asarray(plant_initial_state(design), float).ravel()
    return generate_sources(
        out,
        controller_function(design.structure),
        parameters=np.asarray(controller_parameters(design), float).ravel(),
        # the controller starts where the plant is, as in closed_loop.simulate
        initial_state=np.asarray(controller_initial_state(design, x0[0], x0[2]), float).ravel(),
        sample_time=float(design.sample_time),
        plant=plant_function(design) if plant else None,
        plant_output=plant_measure(design) if plant else None,
        plant_initial_state=x0 if plant else None,
        cmd_names=list(CMD_NAMES[N_CMD_RIG:]),
        state_names=list(state_names(design.structure)),
        diag_names=list(DIAG_NAMES),
        par_names=list(parameter_names(design.structure)),
        storage=controller_storage_function(design.structure),
        tune_box=admissible_box(design),  # a forced build: nothing tunable
        runtime=design.runtime,
        duration=float(design.scenario["duration"]),
        design_name=str(design_path),
        design_sha256=design_sha256,
        forced=forced,
        gate=gate,
        inputs=inputs,
    )
