"""Code generation and build: the generated C equals the CasADi functions, allocates nothing,
keeps no static state, and compiles with -Wall -Wextra -Werror.

The tests run on a development stand-in controller defined here (a TEST DOUBLE with the
signature of ``telemicro_design.controller.controller_function``, never shipped) and on a stand-in
plant built from ``telemicro_id.models`` (master + slave + a spring-damper operator + a wall).
"""
from __future__ import annotations

import ctypes
import json
import math
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from telemicro_id.models import master_model, slave_model
from telemicro_id.parameters import paper_parameters
from telemicro_runtime.build import BuildError, build, check_object_symbols
from telemicro_runtime.codegen import CodegenError, generate_sources, runtime_limits

TS = 1e-4
pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")

# ---------------------------------------------------------------------------------------------
# Test doubles (same signatures as the real controller_step / plant_step)
# ---------------------------------------------------------------------------------------------
STANDIN_STATE = ["theta_f", "q2_f", "e_int", "x_fly"]
STANDIN_DIAG = ["e", "power"]


def standin_controller() -> ca.Function:
    """TEST DOUBLE: a filtered P/PI position coupling with a switch, a |.|, an exp and a sqrt,
    so that the code generator sees the operations the real controller uses."""
    meas, state, par = ca.SX.sym("meas", 4), ca.SX.sym("state", 4), ca.SX.sym("par", 6)
    theta, q2, F1, F2 = (meas[i] for i in range(4))
    scale, kp_s, ki_s, kp_m, alpha, f_o = (par[i] for i in range(6))
    theta_f = state[0] + alpha * (theta - state[0])
    q2_f = state[1] + alpha * (q2 - state[1])
    e = scale * theta_f - q2_f
    e_int = state[2] + TS * e
    power = e * F2
    x_fly = ca.sqrt(ca.fmax(state[3] ** 2 - 2 * TS * power * ca.if_else(ca.fabs(power) > f_o, 1, 0), 0))
    v_slave = kp_s * e + ki_s * e_int
    v_master = -kp_m * (theta_f - q2_f / scale) * ca.exp(-ca.fabs(F1)) + 0.01 * F2
    cmd = ca.vertcat(F1 - F2, F2 - F1, v_master, v_slave)
    return ca.Function("controller_step", [meas, state, par],
                       [cmd, ca.vertcat(theta_f, q2_f, e_int, x_fly), ca.vertcat(e, power)],
                       ["meas", "state", "par"], ["cmd", "state_next", "diag"])


STANDIN_PAR = [1e-4, 2e5, 2e7, 2.0, 0.12, 1e-6]
STANDIN_STATE0 = [0.0, 0.0, 0.0, 1.5]


def standin_plant() -> ca.Function:
    """Stand-in for closed_loop.plant_function: the real master and slave steps of
    telemicro_id.models with a spring-damper operator pulling towards 20 deg / 60 deg and a
    spring wall at 80 µm."""
    mp, sp = paper_parameters("master"), paper_parameters("slave")
    mstep, sstep = master_model().step(TS), slave_model().step(TS)
    x, volt, t = ca.SX.sym("x", 5), ca.SX.sym("volt", 2), ca.SX.sym("t")
    L = mp["L_eff"]
    ref = ca.if_else(t < 0.2, math.radians(20), math.radians(60))
    F1 = 70.0 * L * (ref - x[0]) - 5.0 * L * x[1]
    F2 = -3e4 * ca.fmax(x[2] - 80e-6, 0.0)
    xm = mstep(x[0:2], ca.vertcat(volt[0], F1), mp.vector())
    xs = sstep(x[2:5], ca.vertcat(volt[1], F2), sp.vector())
    return ca.Function("plant_step", [x, volt, t], [ca.vertcat(xm, xs), ca.vertcat(x[0], x[2], F1, F2)],
                       ["x", "volt", "t"], ["x_next", "meas"])


def python_closed_loop(ctl: ca.Function, plant: ca.Function, n: int, x0, s0, par) -> dict:
    """The loop the C program runs, in Python: read, step, saturate (none here), write."""
    xs, ts = plant.mx_in(0), plant.mx_in(2)
    meas_f = ca.Function("m", [xs, ts], [plant(xs, ca.DM.zeros(2), ts)[1]])
    x, s = np.array(x0, float), np.array(s0, float)
    rows = {"meas": [], "cmd": [], "state": []}
    for k in range(n):
        t = k * TS
        m = np.asarray(meas_f(x, t)).ravel()
        cmd, s_next, _ = ctl(m, s, par)
        cmd = np.asarray(cmd).ravel()
        x = np.asarray(plant(x, cmd[2:4], t)[0]).ravel()
        s = np.asarray(s_next).ravel()
        rows["meas"].append(m)
        rows["cmd"].append(cmd)
        rows["state"].append(s)
    return {k: np.array(v) for k, v in rows.items()}


def generate_standin(out: Path, **kw):
    args = dict(parameters=STANDIN_PAR, initial_state=STANDIN_STATE0, sample_time=TS, plant=standin_plant(),
                plant_initial_state=np.zeros(5), state_names=STANDIN_STATE, diag_names=STANDIN_DIAG,
                duration=1.0, design_name="stand-in (test double)", design_sha256="0" * 64)
    args.update(kw)
    return generate_sources(out, standin_controller(), **args)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("gen")
    generate_standin(out)
    build(out)
    return out


# ---------------------------------------------------------------------------------------------
# ctypes access to the generated functions
# ---------------------------------------------------------------------------------------------
class GeneratedLib:
    """Calls a CasADi-generated function of libtelemicro_gen.so through its C ABI."""

    def __init__(self, path: Path):
        self.lib = ctypes.CDLL(str(path))

    def call(self, name: str, inputs: list[np.ndarray], n_out: list[int]) -> list[np.ndarray]:
        work = getattr(self.lib, f"{name}_work")
        sz = [ctypes.c_longlong() for _ in range(4)]
        assert work(*[ctypes.byref(s) for s in sz]) == 0
        n_arg, n_res, n_iw, n_w = (max(s.value, 1) for s in sz)
        ins = [np.ascontiguousarray(a, dtype=float) for a in inputs]
        outs = [np.zeros(n) for n in n_out]
        arg = (ctypes.POINTER(ctypes.c_double) * n_arg)(*[a.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for a in ins])
        res = (ctypes.POINTER(ctypes.c_double) * n_res)(*[o.ctypes.data_as(ctypes.POINTER(ctypes.c_double)) for o in outs])
        iw = (ctypes.c_longlong * n_iw)()
        w = (ctypes.c_double * n_w)()
        assert getattr(self.lib, name)(arg, res, iw, w, 0) == 0
        return outs


def rel_err(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300 + np.abs(b).max() * 1e-12 + 1e-300)))


def controller_c_error(lib: "GeneratedLib", f, par, state0, seed: int, n: int = 300) -> float:
    """Largest relative difference between the compiled ``controller_step`` and the CasADi ``f`` on
    ``n`` random measurements and states around ``state0`` (non-finite entries must agree)."""
    sizes = [f.size1_out(i) for i in range(3)]
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(n):
        meas = rng.normal(size=4) * [0.5, 2e-5, 3.0, 0.5]
        state = state0 + rng.normal(size=state0.size) * np.maximum(np.abs(state0), 1e-5)
        c_out = lib.call("controller_step", [meas, state, par], sizes)
        py_out = [np.asarray(o).ravel() for o in f(meas, state, par)]
        for c, p in zip(c_out, py_out):
            assert np.all(np.isfinite(c) == np.isfinite(p))
            ok = np.isfinite(p)
            worst = max(worst, rel_err(c[ok], p[ok]) if ok.any() else 0.0)
    return worst


# ---------------------------------------------------------------------------------------------
def test_generated_files_and_manifest(built):
    for name in ["controller_step.c", "controller_step.h", "plant_step.c", "plant_step.h", "tm_design.c",
                 "tm_design.h", "Makefile", "manifest.json", "runtime/tm_main.c", "runtime/tm_rig.h"]:
        assert (built / name).is_file(), name
    man = json.loads((built / "manifest.json").read_text())
    assert man["sizes"] == {"meas": 4, "cmd": 4, "state": 4, "par": 6, "diag": 2, "plant_x": 5}
    assert man["state_names"] == STANDIN_STATE and man["forced"] is False
    assert man["limits"]["stale_cycles"] == 3
    # the design's numbers are written exactly (repr round-trips a double)
    design_c = (built / "tm_design.c").read_text()
    assert "const double tm_controller_par[TM_ALLOC(TM_N_PAR)] = {0.0001, 200000.0, 20000000.0, 2.0, 0.12, 1e-06};" in design_c
    for prog in ["telemicro_rt", "tm_bench", "libtelemicro_gen.so"]:
        assert (built / prog).is_file()


def test_generated_code_allocates_nothing_and_has_no_static_state(built):
    for obj in ["build/controller_step.o", "build/plant_step.o"]:
        syms = check_object_symbols(built / obj)
        assert syms["mutable"] == []
        assert not {"malloc", "calloc", "realloc", "free"} & set(syms["undefined"])
    src = (built / "controller_step.c").read_text()
    assert "malloc" not in src and "calloc" not in src
    # the runtime sizes the work vectors once from the generated *_work function
    assert "controller_step_work" in (built / "runtime/tm_controller.c").read_text()


def test_symbol_check_catches_malloc_and_static_state(tmp_path):
    bad = tmp_path / "bad.c"
    bad.write_text("#include <stdlib.h>\nstatic int counter;\n"
                   "double *f(int n) { counter++; return malloc(sizeof(double) * (size_t)(n + counter)); }\n")
    subprocess.run(["gcc", "-O2", "-c", str(bad), "-o", str(tmp_path / "bad.o")], check=True)
    with pytest.raises(BuildError, match=r"allocation calls \['malloc'\], mutable static symbols \['counter'\]"):
        check_object_symbols(tmp_path / "bad.o")


def test_makefile_builds_standalone_with_werror(built):
    mk = (built / "Makefile").read_text()
    assert "-O2" in mk and "-Wall -Wextra -Werror" in mk and "-std=c11" in mk
    proc = subprocess.run(["make", "-C", str(built), "-n", "-B", "telemicro_rt"], capture_output=True, text=True, check=True)
    own = [l for l in proc.stdout.splitlines() if "runtime/tm_main.c" in l]
    assert own and "-Werror" in own[0] and "-Wno-unused-parameter" not in own[0]


def test_generated_directory_builds_on_its_own(built, tmp_path):
    """The user's one command: `make` in a copy of the directory, no Python involved."""
    copy = tmp_path / "copy"
    shutil.copytree(built, copy, ignore=shutil.ignore_patterns("build", "telemicro_rt", "tm_bench", "*.so"))
    proc = subprocess.run(["make", "-C", str(copy), "-j2"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "warning" not in proc.stderr.lower()
    p = subprocess.run([str(copy / "telemicro_rt"), "--list-rigs"], capture_output=True, text=True, check=True)
    assert p.stdout.startswith("sim\t")


def test_c_controller_equals_casadi_on_random_inputs(built):
    lib = GeneratedLib(built / "libtelemicro_gen.so")
    f = standin_controller()
    rng = np.random.default_rng(6)
    worst = 0.0
    for _ in range(200):
        meas = rng.normal(size=4) * [0.5, 5e-5, 2.0, 2.0]
        state = rng.normal(size=4) * [0.5, 5e-5, 1e-5, 1.0]
        par = np.array(STANDIN_PAR) * rng.uniform(0.5, 1.5, size=6)
        c_out = lib.call("controller_step", [meas, state, par], [4, 4, 2])
        py_out = [np.asarray(o).ravel() for o in f(meas, state, par)]
        for c, p in zip(c_out, py_out):
            worst = max(worst, rel_err(c, p))
    assert worst <= 1e-12


def test_c_plant_equals_casadi_on_random_inputs(built):
    lib = GeneratedLib(built / "libtelemicro_gen.so")
    f = standin_plant()
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(100):
        x = rng.normal(size=5) * [0.5, 2.0, 5e-5, 1e-3, 1e-7]
        volt = rng.normal(size=2) * [5.0, 30.0]
        t = rng.uniform(0, 1)
        xn, = lib.call("plant_step", [x, volt, np.array([t])], [5])
        meas, = lib.call("plant_output", [x, np.array([t])], [4])
        p_xn, p_meas = (np.asarray(o).ravel() for o in f(x, volt, t))
        worst = max(worst, rel_err(xn, p_xn), rel_err(meas, p_meas))
    assert worst <= 1e-12


def test_bad_functions_and_numbers_are_rejected_before_writing(tmp_path):
    out = tmp_path / "gen"
    a, b, c = (ca.SX.sym(n, 3) for n in "abc")
    wrong = ca.Function("f", [a, b, c], [a, b, c], ["meas", "state", "par"], ["cmd", "state_next", "diag"])
    with pytest.raises(CodegenError, match=r"controller: 'meas' must be a column of 4, got shape \(3, 1\)"):
        generate_sources(out, wrong, parameters=[0] * 3, initial_state=[0] * 3, sample_time=TS)
    with pytest.raises(CodegenError, match=r"controller parameters: entry 2 is nan \(not finite\)"):
        generate_standin(out, parameters=[1, 2, float("nan"), 4, 5, 6])
    with pytest.raises(CodegenError, match=r"controller initial state: expected 4 values, got 3"):
        generate_standin(out, initial_state=[0, 0, 0])
    with pytest.raises(CodegenError, match=r"sample_time = 0: expected seconds"):
        generate_standin(out, sample_time=0)
    # a plant whose measurement depends on the command would need the command before it exists
    xs, v, t = ca.SX.sym("x", 5), ca.SX.sym("volt", 2), ca.SX.sym("t")
    leaky = ca.Function("p", [xs, v, t], [xs, ca.vertcat(xs[0], v[0], 0, 0)], ["x", "volt", "t"], ["x_next", "meas"])
    with pytest.raises(CodegenError, match=r"plant: 'meas' depends on 'volt'; .* pass plant_output"):
        generate_standin(out, plant=leaky)
    assert not out.exists() or not any(out.iterdir())


def test_runtime_limits_validation():
    assert runtime_limits({"slave_voltage_max": 60.0, "other_setting": "x"})["slave_voltage_max"] == 60.0
    with pytest.raises(CodegenError, match=r"\[runtime\] q2_min = 0.001 must be below q2_max = 0.0002"):
        runtime_limits({"q2_min": 1e-3})
    with pytest.raises(CodegenError, match=r"\[runtime\] stale_cycles = 0: expected an integer in \[1, 10000\]"):
        runtime_limits({"stale_cycles": 0})
