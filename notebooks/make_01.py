"""Writes notebooks/01_models_and_data.ipynb (kept as a script so the notebook's source diffs cleanly)."""
import nbformat as nbf
from pathlib import Path

def key_numbers_cell(expr):
    """The last cell of every notebook: the numbers tests/test_notebooks.py re-executes and asserts."""
    return nbf.v4.new_code_cell("# key numbers (asserted by tests/test_notebooks.py)\nimport json\nKEY = " + expr
                                + "\nprint(\"key numbers:\", json.dumps(KEY, sort_keys=True))")


cells = [
    nbf.v4.new_markdown_cell("""# 01 — A tour of the models and the data

The master (eqs. (2)-(4)) and the LuGre slave (eqs. (5)-(6)) are symbolic CasADi models in `telemicro_id.models`,
the single source of truth for the dynamics. This notebook simulates them on the shipped experiments
(`data/experiments`, synthetic, made by `telemicro-id synth paper-set`) and looks at the measured
piezo data (`data/piezo-dbo`, Aye & Ang 2018, MIT licence)."""),
    nbf.v4.new_code_cell("""import os
from pathlib import Path
import numpy as np
%matplotlib inline
import matplotlib.pyplot as plt

from telemicro_id.parameters import paper_parameters, master_physical
from telemicro_id.experiments import load_experiment
from telemicro_id.models import slave_model, master_model
from telemicro_id.simulate import simulate_experiment, nrmse

ROOT = Path.cwd() if (Path.cwd() / "data").is_dir() else Path.cwd().parent
OUT = Path(os.environ.get("TELEMICRO_NB_OUT", ROOT / "out" / "notebooks"))
OUT.mkdir(parents=True, exist_ok=True)
master, slave = paper_parameters("master"), paper_parameters("slave")
print(master); print(slave)"""),
    nbf.v4.new_markdown_cell("Scaled master parameters of eq. (8) from Table I (Table IV prints M1 = 7.3304, B1 = 491.13):"),
    nbf.v4.new_code_cell("""phys = master_physical(master)
{k: round(v, 6) for k, v in phys.items()}"""),
    nbf.v4.new_markdown_cell("## Master 24 V step, encoder quantised to 0.5°"),
    nbf.v4.new_code_cell("""step = load_experiment(ROOT / "data/experiments/master_step_24V.csv")
sim = simulate_experiment(master, step)
step_nrmse = 100 * nrmse(step.measurement, sim)
fig, ax = plt.subplots(figsize=(7, 3))
ax.step(step.time, np.degrees(step.measurement), where="post", lw=0.8, label="encoder")
ax.plot(step.time, np.degrees(sim), "--", label="model (Table I)")
ax.set_xlabel("time [s]"); ax.set_ylabel("angle [deg]"); ax.legend()
fig.savefig(OUT / "01_master_step.png", dpi=100)
print(f"NRMSE = {100 * nrmse(step.measurement, sim):.3f} %")"""),
    nbf.v4.new_markdown_cell("""## The slave's 1 Hz hysteresis loop (§3.4.2)

The loop's width comes from σ1, σ2 (rate dependence); its tilt from σ0; Fc, Fs and v_st hardly show
at v_st = 45 m/s (see docs/model_notes.md)."""),
    nbf.v4.new_code_cell("""sine = load_experiment(ROOT / "data/experiments/slave_sine_1Hz.csv")
sim = simulate_experiment(slave, sine)
sine_nrmse = 100 * nrmse(sine.measurement, sim)
fig, ax = plt.subplots(figsize=(5, 4))
ax.plot(sine.voltage, sine.measurement * 1e6, lw=0.6, label="measured (synthetic)")
ax.plot(sine.voltage, sim * 1e6, "--", lw=0.8, label="model (Tables II-III)")
ax.set_xlabel("voltage [V]"); ax.set_ylabel("q2 [µm]"); ax.legend()
fig.savefig(OUT / "01_hysteresis_1Hz.png", dpi=100)
print(f"NRMSE = {100 * nrmse(sine.measurement, sim):.3f} %  (noise floor: 2 nm on a few µm)")"""),
    nbf.v4.new_markdown_cell("The loop depends on frequency (the model is rate dependent):"),
    nbf.v4.new_code_cell("""fig, ax = plt.subplots(figsize=(5, 4))
for f in ["0p5", "1", "3", "10"]:
    e = load_experiment(ROOT / f"data/experiments/slave_sine_{f}Hz.csv")
    last = e.time >= e.time[-1] - 1.0 / e.metadata["frequency_hz"]
    ax.plot(e.voltage[last], e.measurement[last] * 1e6, lw=0.8, label=f"{e.metadata['frequency_hz']:g} Hz")
ax.set_xlabel("voltage [V]"); ax.set_ylabel("q2 [µm]"); ax.legend()
fig.savefig(OUT / "01_loops_by_frequency.png", dpi=100)"""),
    nbf.v4.new_markdown_cell("""## Measured piezo data (Aye & Ang 2018)

Real data no one here made: a 0–3.6 V, 1 Hz sine on a piezo micromanipulator sampled at 200 Hz. The
sensor column is labelled "Output Displacement (um)" by its authors and has an arbitrary zero, so any fit
needs an output offset."""),
    nbf.v4.new_code_cell("""dbo = load_experiment(ROOT / "data/piezo-dbo/piezo_dbo_model.csv")
fig, ax = plt.subplots(figsize=(5, 4))
first = dbo.time < 1.0
ax.plot(dbo.voltage[~first], dbo.measurement[~first] * 1e6, lw=0.3, label="cycles 2-40")
ax.plot(dbo.voltage[first], dbo.measurement[first] * 1e6, "r", lw=1.0, label="first cycle (virgin curve)")
ax.set_xlabel("voltage [V]"); ax.set_ylabel("sensor [µm, arbitrary zero]"); ax.legend()
fig.savefig(OUT / "01_piezo_dbo_loop.png", dpi=100)
print(len(dbo), "samples,", dbo.duration, "s")"""),
    nbf.v4.new_markdown_cell("""## Why an implicit integrator

The LuGre damping puts a slave pole near −1e4 rad/s; ten times more damping puts it at −1e5 rad/s,
where an explicit method at Ts = 1e-4 s would diverge. The discrete step uses the L-stable RODAS3."""),
    nbf.v4.new_code_cell("""m = slave_model()
for label, p in [("paper", slave), ("10x damped", slave.replace(B2=1.0787e4, sigma1=8e3, sigma2=2e5))]:
    A = np.array(m.rhs.jacobian()([0, 0, 0], [0, 0], p.vector(), 0)[0])
    lam = np.linalg.eigvals(A)
    print(f"{label:>10}: eigenvalues {np.sort(lam.real)} 1/s,  h*lambda_min = {1e-4 * lam.real.min():.2f}")"""),
    key_numbers_cell('{"master_step_nrmse_percent": step_nrmse, "slave_1Hz_nrmse_percent": sine_nrmse, '
                     '"M1": phys["M1"], "B1": phys["B1"], "piezo_dbo_samples": len(dbo)}'),
]
nb = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
nbf.write(nb, Path(__file__).with_name("01_models_and_data.ipynb"))
