"""Speed of the 15 s closed-loop scenario of section 9 at 10 kHz (150 000 samples).

Baseline (named ``python-loop``): a plain Python/NumPy loop that calls the *same* CasADi
functions ``controller_step`` and ``plant_step`` once per sample (no second copy of the
equations), timed on the first 1.5 s (15 000 samples) and scaled by 10.  Against it:
``mapaccum-vm`` (``simulate(jit=False)``: chunks of 5 000 samples, CasADi's virtual machine) and
``mapaccum-jit`` (``simulate(jit=True)``: the same chunk compiled to C; compilation excluded,
reported separately).  All in the same run, so the ratios are meaningful on a shared machine.

    .venv/bin/python benchmarks/bench_closed_loop.py [DESIGN.toml]
"""
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from telemicro_design import closed_loop as CL  # noqa: E402
from telemicro_design.controller import (controller_function, controller_initial_state,  # noqa: E402
                                         controller_parameters)
from telemicro_design.design import load_design  # noqa: E402

path = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "data/designs/paper_table_iv.toml"
design = load_design(path)
Ts = design.sample_time
N_FULL = int(round(15.0 / Ts))
N_BASE = N_FULL // 10

# baseline: per-sample Python loop over the same CasADi functions
ctrl, plant_function = controller_function(), CL.plant_function(design)
par = controller_parameters(design)
x = CL.plant_initial_state(design)
cs = controller_initial_state(design)
meas = np.asarray(CL.plant_measure(design)(x, 0.0)).ravel()
q2_base = np.empty(N_BASE)
t0 = time.perf_counter()
for k in range(N_BASE):
    cmd, cs, _ = ctrl(meas, cs, par)
    cmd = np.asarray(cmd).ravel()
    xn, meas = plant_function(x, cmd[2:4], k * Ts)
    q2_base[k] = x[2]
    x, meas, cs = np.asarray(xn).ravel(), np.asarray(meas).ravel(), np.asarray(cs).ravel()
t_base = (time.perf_counter() - t0) * N_FULL / N_BASE

t0 = time.perf_counter()
r_vm = CL.simulate(design)
t_vm = time.perf_counter() - t0          # includes building the mapaccum (cached after)
t0 = time.perf_counter()
r_vm = CL.simulate(design)
t_vm2 = time.perf_counter() - t0

t0 = time.perf_counter()
CL.simulate(design, duration=0.5, jit=True)   # compiles the chunk once
t_compile = time.perf_counter() - t0
walls, cpus = [], []
for _ in range(5):
    t0, c0 = time.perf_counter(), time.process_time()
    r_jit = CL.simulate(design, jit=True)
    walls.append(time.perf_counter() - t0)
    cpus.append(time.process_time() - c0)
t_jit = min(walls)

d1 = design.replace(scenario={"plant_substeps": 1})
CL.simulate(d1, duration=0.5, jit=True)
walls1 = []
for _ in range(5):
    t0 = time.perf_counter()
    r1 = CL.simulate(d1, jit=True)
    walls1.append(time.perf_counter() - t0)
t_jit1 = min(walls1)
dq1 = np.max(np.abs(r1.plant["q2"] - r_jit.plant["q2"]))

dq_vm = np.max(np.abs(r_vm.plant["q2"][:N_BASE] - q2_base))
dq_jit = np.max(np.abs(r_jit.plant["q2"] - r_vm.plant["q2"]))
print(f"design {design.name}: 15 s at {1 / Ts:.0f} Hz = {N_FULL} samples")
print(f"{'method':<16}{'wall [s]':>10}{'x real time':>13}{'x baseline':>12}")
for name, t in (("python-loop", t_base), ("mapaccum-vm", t_vm2), ("mapaccum-jit", t_jit),
                ("jit, 1 substep", t_jit1)):
    print(f"{name:<16}{t:>10.3f}{15.0 / t:>13.1f}{t_base / t:>12.1f}")
print(f"(mapaccum-vm first call incl. building: {t_vm:.3f} s; jit compilation: {t_compile:.2f} s; "
      f"jit runs: {', '.join(f'{w:.3f}' for w in walls)} s)")
print(f"1 plant sub-step instead of 2: max |q2 difference| = {dq1:.2e} m over the run")
print(f"agreement: max |q2 vm - q2 python-loop| = {dq_vm:.2e} m (first 1.5 s), "
      f"max |q2 jit - q2 vm| = {dq_jit:.2e} m")
load = os.getloadavg()[0]
print(f"jit CPU time (process): min {min(cpus):.3f} s; load average {load:.1f} on {os.cpu_count()} cores "
      "(wall times on a shared machine are upper bounds)")
target = 0.15
print(f"target <= {target} s (100x real time): wall {'met' if t_jit <= target else 'NOT met'} "
      f"({15.0 / t_jit:.0f}x real time), CPU {'met' if min(cpus) <= target else 'NOT met'} "
      f"({15.0 / min(cpus):.0f}x)")
