"""Writes notebooks/02_identification.ipynb (kept as a script so the notebook's source diffs cleanly)."""
import nbformat as nbf
from pathlib import Path

def key_numbers_cell(expr):
    """The last cell of every notebook: the numbers tests/test_notebooks.py re-executes and asserts."""
    return nbf.v4.new_code_cell("# key numbers (asserted by tests/test_notebooks.py)\nimport json\nKEY = " + expr
                                + "\nprint(\"key numbers:\", json.dumps(KEY, sort_keys=True))")


cells = [
    nbf.v4.new_markdown_cell("""# 02 — Identification by optimization

The paper identifies its parameters by hand (§3; for LuGre "by trial and error"). Here both models are
fitted by an output-error NLP (CasADi, multiple shooting, IPOPT) to records made by the rig simulator
from a truth **far** from Tables I–III, starting from the paper's values — the situation of a new rig.
Then: what the data can and cannot determine, the plots, and the measured piezo data."""),
    nbf.v4.new_code_cell("""import os, json
from pathlib import Path
import numpy as np
%matplotlib inline
import matplotlib.pyplot as plt

from telemicro_id.parameters import ParameterSet, paper_parameters
from telemicro_id.synth import synth_master_step, synth_slave_step, synth_slave_sine
from telemicro_id.estimation import fit
from telemicro_id.identifiability import analyse
from telemicro_id.recipes import identify_master, format_table, validate
from telemicro_id.fitplots import plot_fit
from telemicro_id.parameters import load_parameters
from telemicro_id.experiments import load_experiment

ROOT = Path.cwd() if (Path.cwd() / "data").is_dir() else Path.cwd().parent
OUT = Path(os.environ.get("TELEMICRO_NB_OUT", ROOT / "out" / "notebooks"))
OUT.mkdir(parents=True, exist_ok=True)
truth_m = ParameterSet("master", {"a": 20.0, "k": 2500.0, "J": 0.35e-4, "L_eff": 0.15})
truth_s = paper_parameters("slave").replace(M2=0.6, B2=400.0, K_prime=0.75, sigma0=1.5e5, sigma1=3e3,
                                            sigma2=5e3, Fc=2.0, Fs=3.5, v_st=2.0)
print(truth_m); print(truth_s)"""),
    nbf.v4.new_markdown_cell("""## Master: `a`, `k` from the 24 V step (§3.2)

The encoder is quantised to 0.5°. `J` comes from the datasheet; `B = a·J`, `K = k·J`, `M1`, `B1` follow (eqs. (7)-(8))."""),
    nbf.v4.new_code_cell("""step_m = synth_master_step(truth_m)
res_m, rep_m = identify_master(step_m)
print(format_table(res_m, rep_m))
print(f"a error {100 * (res_m.params['a'] / 20 - 1):+.3f} %, k error {100 * (res_m.params['k'] / 2500 - 1):+.3f} %")"""),
    nbf.v4.new_markdown_cell("""## Slave: step and 1 Hz loop jointly

`K2` is fixed (datasheet): without it the forces are known only up to a common factor. `B2` and `sigma2`
enter (5)–(6) only as their sum; `Fc` and `v_st` are held because the Stribeck curve is flat at
`v_st = 45 m/s`. The fit says so in its notes and its report."""),
    nbf.v4.new_code_cell("""exps = [synth_slave_step(truth_s, duration=0.1, seed=6), synth_slave_sine(truth_s, frequency=1.0, duration=1.0, seed=7)]
res_s = fit(exps, "slave", paper_parameters("slave"), fix={"K2": 3e5})
rep_s = analyse(res_s)
for n in res_s.notes: print("note:", n)
print(format_table(res_s, rep_s))
print(f"{res_s.iterations} IPOPT iterations, {res_s.seconds:.1f} s")"""),
    nbf.v4.new_markdown_cell("### Against the truth, and validation at another frequency"),
    nbf.v4.new_code_cell("""for c in rep_s["columns"]:
    true = sum(truth_s[n] for n in c["name"].split("+"))
    print(f"{c['name']:>10}: {c['value']:11.5g}  truth {true:11.5g}  error {100 * (c['value'] / true - 1):+.3f} %  "
          f"95% [{c['ci95'][0]:.5g}, {c['ci95'][1]:.5g}]")
val = synth_slave_sine(truth_s, frequency=3.0, duration=0.5, seed=8)
val_nrmse = 100 * validate(res_s.params, [val])[0]["nrmse"]
print("validation NRMSE at 3 Hz:", f"{val_nrmse:.4f} %")"""),
    nbf.v4.new_markdown_cell("""### Identifiability report

Singular values of the scaled sensitivity matrix (all ten parameters, initial state and offset projected
out), the structural findings, and the correlations of the free parameters."""),
    nbf.v4.new_code_cell("""print("relative singular values:", np.array2string(np.array(rep_s["singular_values"]), precision=2))
for s in rep_s["statement"]: print("-", s)
names = rep_s["correlation"]["names"]
print("correlations:", names)
print(np.round(np.array(rep_s["correlation"]["matrix"]), 2))
for r in rep_s["residuals"]:
    print(f"{r['file']}: residual max autocorrelation {r['autocorrelation_max']:.3f} (band {r['band95']:.3f}), "
          f"max input cross-correlation {r['cross_correlation_max']:.3f}")"""),
    nbf.v4.new_markdown_cell("## Plots: output over time, the hysteresis loop, residuals"),
    nbf.v4.new_code_cell("""plot_fit(res_s)"""),
    nbf.v4.new_code_cell("""plot_fit(res_m)"""),
    nbf.v4.new_markdown_cell("""## Measured piezo data (Aye & Ang 2018)

Fitted on the first 20 s of the 1 Hz record by a multi-start (`telemicro-id fit ... --starts N`),
validated on the remaining 20 s and on the authors' test record; the parameter files in
`data/parameters/` were written by the commands in `docs/real_data.md`. The LuGre slave against the
best linear model (no hysteresis) fitted the same way, and the floors no model of each kind can beat on
20-40 s: any linear model makes only the input's harmonic 1, the LuGre slave (5)-(6) only odd harmonics
(it is odd in (q, z, v)):"""),
    nbf.v4.new_code_cell("""dbo = load_experiment(ROOT / "data/piezo-dbo/piezo_dbo_model.csv")
test = load_experiment(ROOT / "data/piezo-dbo/piezo_dbo_test.csv")
fig, ax = plt.subplots(figsize=(5, 4))
late = dbo.time >= 36
ax.plot(dbo.voltage[late], dbo.measurement[late] * 1e6, lw=1, label="measured")
from telemicro_id.simulate import simulate_experiment
unseen = {}
for name in ("lugre", "linear"):
    p = load_parameters(ROOT / f"data/parameters/piezo_dbo_{name}.json")
    rest = validate(p, [dbo], score=(20.0, 1e9))[0]
    other = validate(p, [test])[0]
    unseen[name] = 100 * rest["nrmse"]
    print(f"{name:>6}: NRMSE on the unseen 20-40 s {100 * rest['nrmse']:.2f} %, on the test record {100 * other['nrmse']:.2f} %")
    y = simulate_experiment(p, dbo) + rest["offset"]
    ax.plot(dbo.voltage[late], y[late] * 1e6, "--", lw=1, label=name)
ax.set_xlabel("voltage [V]"); ax.set_ylabel("position [µm, sensor zero]"); ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1))
fig.savefig(OUT / "02_piezo_dbo.png", dpi=100)
from telemicro_id.multistart import harmonic_floor
lin, odd = harmonic_floor(dbo, [1], (20.0, 1e9)), harmonic_floor(dbo, range(1, 40, 2), (20.0, 1e9))
print(f"floors on 20-40 s: any linear model {100 * lin:.2f} %, any LuGre slave {100 * odd:.2f} % "
      f"-> the best ratio reachable is {odd / lin:.2f} (the issue asks <= 0.5)")"""),
    key_numbers_cell('{"master_a_error_percent": 100 * (res_m.params["a"] / 20 - 1), '
                     '"master_k_error_percent": 100 * (res_m.params["k"] / 2500 - 1), '
                     '"slave_3Hz_validation_nrmse_percent": val_nrmse, '
                     '"piezo_lugre_unseen_nrmse_percent": unseen["lugre"], '
                     '"piezo_linear_unseen_nrmse_percent": unseen["linear"], "harmonic_floor_ratio": odd / lin}'),
]
nb = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
nbf.write(nb, Path(__file__).with_name("02_identification.ipynb"))
