"""Writes notebooks/05_codegen_runtime.ipynb (kept as a script so the notebook's source diffs cleanly)."""
import nbformat as nbf
from pathlib import Path

def key_numbers_cell(expr):
    """The last cell of every notebook: the numbers tests/test_notebooks.py re-executes and asserts."""
    return nbf.v4.new_code_cell("# key numbers (asserted by tests/test_notebooks.py)\nimport json\nKEY = " + expr
                                + "\nprint(\"key numbers:\", json.dumps(KEY, sort_keys=True))")


cells = [
    nbf.v4.new_markdown_cell("""# 05 — From the design to C, and a 10 kHz loop on the simulated rig

The chain a lab engineer runs before the rig: **check → generate → build → run → read the log back**.
`telemicro-runtime generate` refuses a design that fails `telemicro-design check`, then writes the CasADi-generated
C of the very `controller_step` that `telemicro-design simulate` runs, the plant of the simulated rig (the same
`telemicro_id.models` equations with the operator and the wall of §9), the design's numbers and a Makefile.
The loop (`telemicro_rt`, plain C11 + POSIX) logs every cycle into a file that `telemicro-id` reads as an experiment."""),
    nbf.v4.new_code_cell("""import json, os
from pathlib import Path
import numpy as np
%matplotlib inline
import matplotlib.pyplot as plt

from telemicro_design.design import load_design
from telemicro_design.closed_loop import simulate
from telemicro_id.experiments import load_experiment
from telemicro_runtime.codegen import generate, DesignRejected
from telemicro_runtime.build import build, check_object_symbols
from telemicro_runtime.run import run

ROOT = Path.cwd() if (Path.cwd() / "data").is_dir() else Path.cwd().parent
OUT = Path(os.environ.get("TELEMICRO_NB_OUT", ROOT / "out" / "notebooks"))
OUT.mkdir(parents=True, exist_ok=True)
GEN = OUT / "05_generated"
DESIGN = ROOT / "data/designs/corrected_table_iv.toml\""""),
    nbf.v4.new_markdown_cell("""## The gate

Table IV as printed fails the δ_v condition (43), so generation is refused unless forced:"""),
    nbf.v4.new_code_cell("""try:
    generate(ROOT / "data/designs/paper_table_iv.toml", OUT / "05_refused")
except DesignRejected as exc:
    print(exc)"""),
    nbf.v4.new_markdown_cell("The corrected design passes every check; generate and build it:"),
    nbf.v4.new_code_cell("""res = generate(DESIGN, GEN)
m = res.manifest
print("gate:", m["gate"], " forced:", m["forced"])
print("sizes:", m["sizes"], " controller SX instructions:", m["controller_instructions"])
exe = build(GEN)
for obj in ["build/controller_step.o", "build/plant_step.o"]:
    check_object_symbols(GEN / obj)   # raises if the generated code allocates or keeps static state
print(exe, "built; generated code: no allocation, no mutable static state")"""),
    nbf.v4.new_markdown_cell("""## A real-time run

Two seconds at 10 kHz on the sim rig. The summary records what the kernel granted (in a container:
SCHED_FIFO and mlockall may or may not be allowed) and the wake-up latency and compute time of each cycle.
The timing watchdog is raised from the design's 10 periods to 1 s here: a notebook server is not a
real-time machine (on a rig, keep the design's bound)."""),
    nbf.v4.new_code_cell("""rt = run(GEN, duration=2.0, log=OUT / "05_rt.csv", overwrite_log=True, limits={"missed_periods_max": 10000})
print({k: rt[k] for k in ["cycles", "missed_deadlines", "log_dropped", "safe_state", "stop_reason"]})
print("latency us:", rt["latency_us"])
print("compute us:", rt["compute_us"])
print("granted:", {k: rt["realtime"][k] for k in ["sched_policy", "memory_locked", "cpu_affinity", "preempt", "kernel_realtime"]})
log_rt = load_experiment(OUT / "05_rt.csv")
fig, ax = plt.subplots(1, 2, figsize=(9, 3))
lat = log_rt.extra["latency_us"]
ax[0].hist(lat, bins=np.logspace(np.log10(max(lat.min(), 0.5)), np.log10(lat.max() + 1), 60), log=True)
ax[0].set_xscale("log"); ax[0].set_xlabel("wake-up latency [µs]"); ax[0].set_ylabel("cycles")
ax[1].hist(log_rt.extra["compute_us"], bins=60, log=True)
ax[1].set_xlabel("compute time per cycle [µs]")
fig.tight_layout(); fig.savefig(OUT / "05_latency.png", dpi=100)"""),
    nbf.v4.new_markdown_cell("""## The paper's scenario, in C

The same loop with `--clock free` (no waiting) runs the whole 15 s scenario of §9 in a few seconds: operator pulling
to 20°, 60°, 0°, the slave meeting the wall on the way to 60°. The log is an experiment (`kind = slave_response`)."""),
    nbf.v4.new_code_cell("""s = run(GEN, clock="free", realtime=False, log=OUT / "05_paper.csv", log_diag=False, overwrite_log=True)
print({k: s[k] for k in ["cycles", "log_dropped", "safe_state", "saturated_cycles", "wall_seconds"]})
log = load_experiment(OUT / "05_paper.csv")
design = load_design(DESIGN)
scale = design.k_p * design.master["L_eff"]          # master angle -> slave space, eq. (7)
t = log.time
fig, ax = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
ax[0].plot(t, log.extra["theta"] * scale * 1e6, label="master k_p·L_eff·θ")
ax[0].plot(t, log.measurement * 1e6, "--", label="slave q2")
ax[0].set_ylabel("position [µm]"); ax[0].legend(fontsize=8)
ax[1].plot(t, log.extra["F1"] / design.k_f, label="F1 / k_f (operator)")
ax[1].plot(t, -log.force, "--", label="−F2 (wall)")
ax[1].set_ylabel("force [N]"); ax[1].legend(fontsize=8)
for n in ["L1", "L2", "E1", "E2"]:
    ax[2].plot(t, log.extra[f"state_xf_{n}"], label=n)
ax[2].set_ylabel("flywheel speed"); ax[2].set_xlabel("time [s]"); ax[2].legend(fontsize=8, ncol=4)
fig.tight_layout(); fig.savefig(OUT / "05_paper_scenario_c.png", dpi=100)"""),
    nbf.v4.new_markdown_cell("""## Same as the Python simulation?

`closed_loop.simulate` evaluates the same CasADi functions in CasADi's virtual machine; the C was compiled
with `-ffp-contract=off`, so the two agree to rounding, sample by sample, over the 15 s:"""),
    nbf.v4.new_code_cell("""ref = simulate(design)
pairs = {"theta": (log.extra["theta"], ref.meas["theta"]), "q2": (log.measurement, ref.meas["q2"]),
         "F2": (log.force, ref.meas["F2"]), "v_slave": (log.voltage, ref.cmd["v_slave"]),
         "v_master": (log.extra["master_voltage"], ref.cmd["v_master"])}
c_vs_python = {n: float(np.max(np.abs(a - b)) / np.max(np.abs(b))) for n, (a, b) in pairs.items()}
for n, d in c_vs_python.items():
    print(f"{n:9s} max |C - Python| / max|Python| = {d:.2e}")"""),
    nbf.v4.new_markdown_cell("""## Back into telemicro-id

The log's `voltage` (applied slave voltage), `position` (q2) and `force` (the wall's F2, the slave model's second
input) are what an identification experiment holds, so the run goes straight into `telemicro_id.estimation.fit`.
Closed-loop data: the voltage is itself a function of the position, and its first 0.3 s (free motion toward 20°)
do not show every parameter. With the datasheet values M2 and K2 held (from a v → q record only ratios are
identifiable, docs/model_notes.md) and the Stribeck parameters held (flat at these µm/s speeds), the fit starts 30 % off the
truth and recovers K′, σ0, σ1 and the identifiable sum B2 + σ2:"""),
]

FIT_CELL = """from telemicro_id.estimation import fit
from telemicro_id.simulate import nrmse, simulate_experiment
rec = log.segment(0.0, 0.3, name="05_first_0p3s")
truth = design.slave
start = truth.scaled(1.3, ["K_prime", "sigma0", "sigma1", "sigma2"])
held = {k: truth[k] for k in ["M2", "K2", "Fc", "Fs", "v_st"]}
res = fit([rec], model="slave", init=start, fix=held, offset=False, x0_rest=True)
print("IPOPT:", res.status, f"({res.iterations} iterations, {res.seconds:.1f} s)")
for note in res.notes:
    print("note:", note)
for n in ["K_prime", "sigma0", "sigma1"]:
    print(f"{n:9s} truth {truth[n]:10.5g}  start {start[n]:10.5g}  fit {res.params[n]:10.5g}  "
          f"({100 * (res.params[n] / truth[n] - 1):+.2f} %)")
bs = lambda p: p["B2"] + p["sigma2"]
print(f"B2+sigma2 truth {bs(truth):10.5g}  start {bs(start):10.5g}  fit {bs(res.params):10.5g}  "
      f"({100 * (bs(res.params) / bs(truth) - 1):+.2f} %)")
y_start, y_fit = simulate_experiment(start, rec), simulate_experiment(res.params, rec)
print(f"NRMSE of the logged position: start {100 * nrmse(rec.measurement, y_start):.2f} %, "
      f"fit {100 * nrmse(rec.measurement, y_fit):.4f} %")
fig, ax = plt.subplots(figsize=(8, 3))
ax.plot(rec.time, rec.measurement * 1e6, label="logged by telemicro_rt")
ax.plot(rec.time, y_start * 1e6, ":", label="start (30 % off)")
ax.plot(rec.time, y_fit * 1e6, "--", label="fitted")
ax.set_xlabel("time [s]"); ax.set_ylabel("q2 [µm]"); ax.legend(fontsize=8)
fig.tight_layout(); fig.savefig(OUT / "05_fit.png", dpi=100)"""


def main() -> None:
    nb = nbf.v4.new_notebook()
    nb["cells"] = cells + [nbf.v4.new_code_cell(FIT_CELL), key_numbers_cell(
        '{"free_clock_cycles": s["cycles"], "log_dropped": s["log_dropped"], '
        '"c_vs_python_max_relative": max(c_vs_python.values()), '
        '"fit_nrmse_percent": 100 * nrmse(rec.measurement, y_fit)}')]
    nb["metadata"]["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    path = Path(__file__).with_name("05_codegen_runtime.ipynb")
    nbf.write(nb, path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
