"""Writes notebooks/06_design_study.ipynb (kept as a script so the notebook's source diffs cleanly)."""
import nbformat as nbf
from pathlib import Path

cells = [
    nbf.v4.new_markdown_cell("""# 06 — Design study: sweeps and constrained optimisation on the paper's scenario

A design study (`telemicro_design.studies`, `telemicro-design sweep` / `optimize`) runs the gate's
checks (with margins) and the §9 scenario at many points of the design space, on an executor of
`telemicro_contract.executors` (a local process pool here; a Dask cluster with `--scheduler`).
The runs are short (3 s of the 15 s scenario) so that the notebook executes in the test suite;
`docs/studies.md` has the full-size numbers and the commands that made them."""),
    nbf.v4.new_code_cell("""import os, time
from pathlib import Path
import numpy as np
import matplotlib.pyplot as plt
import pyarrow.parquet as pq
from IPython.display import Image, display

from telemicro_contract.executors import LocalPool
from telemicro_design.design import load_design
from telemicro_design.closed_loop import simulate
from telemicro_design.energy import summarize
from telemicro_design.passivity import check_design
from telemicro_design.studies import study_from_dict, run_sweep
from telemicro_design.studies.figures import pareto_front
from telemicro_design.studies.optimize import optimize_design

ROOT = Path.cwd() if (Path.cwd() / "data").is_dir() else Path.cwd().parent
OUT = Path(os.environ.get("TELEMICRO_NB_OUT", ROOT / "out" / "notebooks"))
OUT.mkdir(parents=True, exist_ok=True)
DESIGNS = ROOT / "data" / "designs"
pool = LocalPool(2)"""),
    nbf.v4.new_markdown_cell("""## A grid over the shape gains Kp, Kv (eq. (21))

The same layout as `data/studies/shape_gains.toml`, smaller: 3 × 3 points, log-spaced, 3 s each."""),
    nbf.v4.new_code_cell("""grid = study_from_dict({
    "study": {"design": str(DESIGNS / "corrected_table_iv.toml"), "method": "grid"},
    "set": {"scenario.duration": 3.0},
    "axis": [{"key": "controller.Kp", "min": 1e6, "max": 5e7, "num": 3, "scale": "log"},
             {"key": "controller.Kv", "min": 0.1, "max": 40.0, "num": 3, "scale": "log"}]}, "grid")
t0 = time.perf_counter()
res = run_sweep(grid, OUT / "sweep_grid", pool, force=True)
print(f"{len(res.rows)} points in {time.perf_counter() - t0:.1f} s (2 workers, their compilation included)")
table = pq.read_table(OUT / "sweep_grid" / "results.parquet")
print(table.num_rows, "rows,", table.num_columns, "columns; provenance keys:",
      sorted(__import__("json").loads(table.schema.metadata[b"telemicro.provenance"])))
for r in res.rows:
    print(f"Kp {r['controller.Kp']:9.3g} Kv {r['controller.Kv']:6.3g}  gate {'pass' if r['gate_passed'] else 'FAIL':4} "
          f"tightest {r['tightest_check']:26} {r['tightest_relative_margin']:+8.3f}  "
          f"pos rms {r['position_error_rms'] * 1e6:7.4f} µm  sat {r['saturated_fraction']:.3f}")
assert len(res.rows) == 9 and not res.failed"""),
    nbf.v4.new_markdown_cell("""Which check limits the gains: the margin figure shows the tightest check of every point
(Proposition 1, Kv > (ε + γ/2)·M_E, refuses the lowest Kv), the tracking figure the position error
of the points that pass and of those refused."""),
    nbf.v4.new_code_cell("""display(Image(filename=str(OUT / "sweep_grid" / "margins.png")))
display(Image(filename=str(OUT / "sweep_grid" / "tracking.png")))
refused = [r for r in res.rows if not r["gate_passed"]]
print("refused:", [(f"{r['controller.Kp']:.3g}", f"{r['controller.Kv']:.3g}", r["gate_failed"]) for r in refused])
import shutil
for n in ("margins", "tracking", "tradeoff"):
    shutil.copy(OUT / "sweep_grid" / f"{n}.png", OUT / f"06_grid_{n}.png")"""),
    nbf.v4.new_markdown_cell("""## Monte Carlo over the believed parameters

The corrected Table IV controller with its believed M1, M2, B2, K2 and L_eff drawn log-normally
around Table IV's (spread 0.3), 8 points of 3 s: the gate's margins move with the beliefs
(δ_v,max of (43) depends on the believed M_E), and so does the tracking."""),
    nbf.v4.new_code_cell("""mc = study_from_dict({
    "study": {"design": str(DESIGNS / "corrected_table_iv.toml"), "method": "monte_carlo", "samples": 8, "seed": 0},
    "set": {"scenario.duration": 3.0},
    "axis": [{"key": f"uncertainty.{k}", "relative": True, "spread": 0.3} for k in ("M1", "M2", "B2", "K2", "L_eff")]},
    "monte_carlo")
mres = run_sweep(mc, OUT / "sweep_mc", pool, force=True)
passed = np.array([r["gate_passed"] for r in mres.rows])
dv = np.array([r["margin.believed.delta_v"] for r in mres.rows])
pe = np.array([r["position_error_rms"] for r in mres.rows]) * 1e6
print(f"{passed.sum()} of {passed.size} belief draws pass the gate; delta_v margin (believed) "
      f"{dv.min():+.3f} .. {dv.max():+.3f}; position error rms {pe.min():.3f} .. {pe.max():.3f} µm")
fig, ax = plt.subplots(figsize=(5, 3.2))
ax.scatter([r["uncertainty.M2"] for r in mres.rows], dv, c=np.where(passed, "C0", "C3"))
ax.axhline(0, color="k", lw=0.8); ax.set_xlabel("believed M2 [kg]"); ax.set_ylabel("delta_v margin (43), believed")
fig.tight_layout(); fig.savefig(OUT / "06_monte_carlo.png", dpi=90)
assert len(mres.rows) == 8"""),
    nbf.v4.new_markdown_cell("""## Optimisation from Table IV with every guarantee kept

COBYQA (derivative-free, SciPy) over Kp, Kv, M′_L, B′_L and δ_v in log scale, each within ×/÷10
of Table IV, every check of the gate (identified and believed parameters) a constraint; the
objective is the position error rms. Table IV as printed fails (43), so the start is infeasible; the answer is the best evaluated
design that passes the whole gate. (2 s runs and 24 evaluations here; `docs/studies.md` has the
15 s answer.)"""),
    nbf.v4.new_code_cell("""start = load_design(DESIGNS / "paper_table_iv.toml")
t0 = time.perf_counter()
opt = optimize_design(start, ["Kp", "Kv", "M_L_des", "B_L_des", "delta_v"], "position_error_rms",
                      max_evals=24, duration=2.0)
print(f"position error rms over 2 s: {opt.start_objective * 1e6:.4f} -> {opt.objective * 1e6:.4f} µm "
      f"({opt.improvement:.2f}x) in {opt.evaluations} evaluations, {time.perf_counter() - t0:.1f} s")
for k, (a, b) in opt.values.items():
    print(f"  {k}: {a:.5g} -> {b:.5g}")
print("tightest check:", opt.tightest)
assert check_design(opt.design, suggest=False).passed and not check_design(start, suggest=False).passed
fig, ax = plt.subplots(figsize=(6, 3))
J = np.array([h["objective"] for h in opt.history]) * 1e6
feas = np.array([h["feasible"] for h in opt.history])
ax.semilogy(np.flatnonzero(feas), J[feas], "o", ms=4, label="passes the checks")
ax.semilogy(np.flatnonzero(~feas), J[~feas], "x", color="C3", label="violates a check")
ax.set_xlabel("evaluation"); ax.set_ylabel("position error rms [µm]"); ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1)); ax.grid(alpha=0.3)
fig.tight_layout(); fig.savefig(OUT / "06_optimisation.png", dpi=90)"""),
    nbf.v4.new_markdown_cell("""The optimum on the full 15 s scenario against Table IV (the tracking error q_E = Q1 − q2)."""),
    nbf.v4.new_code_cell("""runs = {"Table IV": simulate(start, jit=True), "optimised": simulate(opt.design, jit=True)}
fig, ax = plt.subplots(figsize=(8, 3))
for name, r in runs.items():
    d = r.design
    qE = d.k_p * d.master["L_eff"] * r.plant["theta"] - r.plant["q2"]
    s = summarize(r)
    ax.plot(r.time, qE * 1e6, lw=0.8, label=f"{name}: rms {s['position_error_rms'] * 1e6:.3f} µm, "
            f"force error {s['force_error_rms']:.4f} N")
ax.set_xlabel("time [s]"); ax.set_ylabel("q_E [µm]"); ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1)); ax.grid(alpha=0.3)
fig.tight_layout(); fig.savefig(OUT / "06_tracking_error.png", dpi=90)
pool.close()"""),
    nbf.v4.new_code_cell("""# key numbers (asserted by tests/test_notebooks.py)
import json
KEY = {"grid_points": len(res.rows), "grid_passed": int(sum(r["gate_passed"] for r in res.rows)),
       "mc_points": len(mres.rows), "mc_passed": int(passed.sum()),
       "optimised_passes": bool(check_design(opt.design, suggest=False).passed),
       "optimisation_improvement": float(opt.improvement)}
print("key numbers:", json.dumps(KEY, sort_keys=True))"""),
]
nb = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
nbf.write(nb, Path(__file__).with_name("06_design_study.ipynb"))
