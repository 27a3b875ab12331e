"""Writes notebooks/04_closed_loop.ipynb (kept as a script so the notebook's source diffs cleanly)."""
import nbformat as nbf
from pathlib import Path

def key_numbers_cell(expr):
    """The last cell of every notebook: the numbers tests/test_notebooks.py re-executes and asserts."""
    return nbf.v4.new_code_cell("# key numbers (asserted by tests/test_notebooks.py)\nimport json\nKEY = " + expr
                                + "\nprint(\"key numbers:\", json.dumps(KEY, sort_keys=True))")


cells = [
    nbf.v4.new_markdown_cell("""# 04 — The closed loop of section 9: three scenarios, robustness, flywheel thresholds

The passive bilateral controller (`telemicro_design.controller`, one CasADi `controller_step` per
100 µs sample, the function the C runtime generates) runs against the true plant
(`telemicro_design.closed_loop`: the identified master and LuGre slave of `telemicro_id.models`,
the operator as the paper's 70 N/m, 50 N·s/m spring-damper pulling toward 20°, 60°, 0°, and the
slave's force sensor as a 3e4 N/m wall at 16 µm). The controller believes Table IV's hatted
values. All runs are CasADi `mapaccum` loops compiled to C; the batches are one CasADi `map`."""),
    nbf.v4.new_code_cell("""import os, time
from pathlib import Path
import numpy as np
%matplotlib inline
import matplotlib.pyplot as plt

from telemicro_design.design import load_design
from telemicro_design.closed_loop import simulate, batch_metrics, believed_samples, robustness_study
from telemicro_design.energy import summarize

ROOT = Path.cwd() if (Path.cwd() / "data").is_dir() else Path.cwd().parent
OUT = Path(os.environ.get("TELEMICRO_NB_OUT", ROOT / "out" / "notebooks"))
OUT.mkdir(parents=True, exist_ok=True)
DESIGNS = ROOT / "data" / "designs"
names = ["paper_table_iv", "paper_shape_flywheels_off", "paper_locked_flywheels_off"]
designs = {n: load_design(DESIGNS / f"{n}.toml") for n in names}
base = designs["paper_table_iv"]
# the paper's parenthesised L thresholds (7, 10) stay below the initial speeds (9, 13.4): add a
# variant whose thresholds are above them, so that the locked flywheels really are off
designs["locked_thresholds_above_x0"] = base.replace(flywheels={"L1": {"f_o": 30.0}, "L2": {"f_o": 40.0}})"""),
    nbf.v4.new_markdown_cell("## The three scenarios of section 9 (and the variant)"),
    nbf.v4.new_code_cell("""t0 = time.perf_counter()
runs = {n: simulate(d, jit=True) for n, d in designs.items()}
summ = {n: summarize(r) for n, r in runs.items()}
print(f"{len(runs)} runs of 15 s in {time.perf_counter() - t0:.1f} s (one C compilation shared)")
keys = ["position_error_rms", "position_error_max", "force_error_rms", "contact_force_max",
        "controller_energy_max", "energy_bound"]
print(f"{'design':<30}" + "".join(f"{k[:18]:>20}" for k in keys))
for n, s in summ.items():
    print(f"{n:<30}" + "".join(f"{s[k]:>20.4g}" for k in keys))
for n, s in summ.items():
    print(n, "flywheel min speed", {k: round(v, 4) for k, v in s["flywheel_min_speed"].items()},
          "| broken:", [v["assumption"] for v in s["assumption_violations"]])"""),
    nbf.v4.new_code_cell("""fig, axs = plt.subplots(len(runs), 2, figsize=(11, 2.6 * len(runs)), sharex=True)
for row, (n, r) in zip(axs, runs.items()):
    d = r.design
    Q1 = d.k_p * d.master["L_eff"] * r.plant["theta"]
    row[0].plot(r.time, Q1 * 1e6, label="Q1 (master)")
    row[0].plot(r.time, r.plant["q2"] * 1e6, "--", label="q2 (slave)")
    row[0].set_ylabel("um"); row[0].set_title(n, fontsize=9)
    row[1].plot(r.time, r.meas["F1"] / d.k_f, label="F1/k_f (operator)")
    row[1].plot(r.time, -r.meas["F2"], "--", label="-F2 (wall)")
    row[1].set_ylim(-0.3, 1.2); row[1].set_ylabel("N")
axs[0, 0].legend(fontsize=8); axs[0, 1].legend(fontsize=8)
for ax in axs[-1]: ax.set_xlabel("time [s]")
fig.tight_layout(); fig.savefig(OUT / "04_scenarios.png", dpi=90)"""),
    nbf.v4.new_code_cell("""fig, axs = plt.subplots(1, 4, figsize=(12, 2.8))
for ax, fw in zip(axs, ["E1", "E2", "L1", "L2"]):
    for n, r in runs.items():
        ax.plot(r.time, r.controller_state[f"xf_{fw}"], label=n)
        ax.axhline(r.design.flywheels[fw]["f_o"], ls=":", lw=0.7, color=ax.lines[-1].get_color())
    ax.set_title(f"flywheel {fw} (dotted: f_o)"); ax.set_xlabel("time [s]"); ax.set_ylim(0, 45)
axs[0].legend(fontsize=6)
fig.tight_layout(); fig.savefig(OUT / "04_flywheels.png", dpi=90)"""),
    nbf.v4.new_markdown_cell("""What the runs say (compare the README table):

* all flywheels on: q2 tracks Q1 within ~0.4 µm in contact, and F1 ≈ −F2 (the contact force is
  reflected);
* shape flywheels off (E thresholds 30, 35 above the initial speeds 2.4, 2): P1 = P2 = 0 from the
  start, the F̂_E, K̂_E and B̂_E terms of (21) drop out and q_E grows about fivefold;
* locked flywheels with the paper's thresholds (7, 10): **no change at all**. The locked flywheels
  start at 9 and 13.4 and exchange micro-joules in this scenario (the flywheels hold 135 J, the
  whole run moves ~2e-4 J), so they never fall to 7 or 10. Only thresholds above the initial
  speeds (variant) turn them (partly) off; then the operator feels the slave's stiffness K2 and
  the force error grows about tenfold, while position tracking is kept."""),
    nbf.v4.new_markdown_cell("""## Transparency against the flywheel thresholds

One CasADi `map` over 17 controller variants (8 s each: free motion and contact). The shape
terms are switched by the binary regions C1, C2 (P1, P2); the locked terms fade with
g(x)·x = min(1, |x|/f_o)."""),
    nbf.v4.new_code_cell("""fo_E = [0.5, 1.0, 1.9, 2.0, 2.3, 2.5, 5.0, 30.0]
fo_L = [1.0, 3.0, 6.0, 9.0, 12.0, 20.0, 40.0, 100.0]
variants = ([base.replace(flywheels={"E1": {"f_o": f}, "E2": {"f_o": f}}) for f in fo_E]
            + [base.replace(flywheels={"L1": {"f_o": f}, "L2": {"f_o": 1.5 * f}}) for f in fo_L])
t0 = time.perf_counter()
sweep = batch_metrics(variants, duration=8.0)
print(f"{len(variants)} runs x 8 s in {time.perf_counter() - t0:.1f} s")
sE, sL = sweep[:len(fo_E)], sweep[len(fo_E):]
fig, axs = plt.subplots(1, 2, figsize=(10, 3.2))
axs[0].semilogx(fo_E, [r["position_error_rms"] * 1e6 for r in sE], "o-", label="position error rms [µm]")
axs[0].semilogx(fo_E, [r["force_error_rms"] for r in sE], "s--", label="force error rms [N]")
axs[0].axvline(2.0, color="k", lw=0.5); axs[0].axvline(2.4, color="k", lw=0.5)
axs[0].set_xlabel("E1 = E2 threshold f_o (lines: x0 of E2, E1)"); axs[0].legend(fontsize=8)
axs[1].semilogx(fo_L, [r["position_error_rms"] * 1e6 for r in sL], "o-", label="position error rms [µm]")
axs[1].semilogx(fo_L, [r["force_error_rms"] for r in sL], "s--", label="force error rms [N]")
axs[1].axvline(9.0, color="k", lw=0.5)
axs[1].set_xlabel("L1 threshold f_o (L2: 1.5x; line: x0 of L1)"); axs[1].legend(fontsize=8)
fig.tight_layout(); fig.savefig(OUT / "04_thresholds.png", dpi=90)
for f, r in zip(fo_E, sE): print(f"E f_o {f:>5}: pos {r['position_error_rms']*1e6:.3f} um, force {r['force_error_rms']:.4f} N")
for f, r in zip(fo_L, sL): print(f"L f_o {f:>5}: pos {r['position_error_rms']*1e6:.3f} um, force {r['force_error_rms']:.4f} N")
assert all(r["controller_energy_max"] <= r["energy_bound"] for r in sweep)"""),
    nbf.v4.new_markdown_cell("""The trade: high thresholds switch the "troublesome" terms off earlier — the controller keeps
more of its energy budget in reserve (stability margin) and pays in transparency (position error
for E, force error for L). With Table IV's energies the budget is never touched in this scenario,
so the trade only shows once the thresholds exceed the initial flywheel speeds.

## Robustness over parameter uncertainty

200 controllers whose believed parameters (M1, B1, M2, B2, K2, K′, the six LuGre values, L_eff)
are drawn log-normally around the truth (×exp(0.3·N(0,1)), about ±30 %), on the true plant, one
CasADi `map` with two threads (6 s each: free motion and the first contact)."""),
    nbf.v4.new_code_cell("""bs = believed_samples(base, 200, spread=0.3, seed=0)
t0 = time.perf_counter()
rob = robustness_study(base, bs, duration=6.0, threads=2)
print(f"{len(rob)} runs x 6 s in {time.perf_counter() - t0:.1f} s")
ok = np.array([r["finite"] for r in rob])
pe = np.array([r["position_error_rms"] for r in rob]) * 1e6
fe = np.array([r["force_error_rms"] if r["force_error_rms"] is not None else np.nan for r in rob])
W = np.array([r["controller_energy_max"] for r in rob])
print(f"stable: {ok.sum()}/{ok.size}; position error rms [µm] median {np.median(pe):.3f}, 95 % {np.percentile(pe, 95):.3f}, max {pe.max():.3f}")
print(f"force error rms in contact [N] median {np.nanmedian(fe):.4f}, 95 % {np.nanpercentile(fe, 95):.4f}")
print(f"largest generated energy {W.max():.3g} J against c^2 = {rob[0]['energy_bound']:.4g} J")
table_iv = robustness_study(base, [base.believed], duration=6.0, threads=1)[0]
fig, axs = plt.subplots(1, 2, figsize=(10, 3))
axs[0].hist(pe, bins=30); axs[0].axvline(table_iv["position_error_rms"] * 1e6, color="r", label="Table IV beliefs")
axs[0].set_xlabel("position error rms [µm]"); axs[0].legend(fontsize=8)
axs[1].hist(fe[np.isfinite(fe)], bins=30); axs[1].axvline(table_iv["force_error_rms"], color="r")
axs[1].set_xlabel("force error rms in contact [N]")
fig.tight_layout(); fig.savefig(OUT / "04_robustness.png", dpi=90)
assert ok.all() and (W <= rob[0]["energy_bound"]).all()"""),
    nbf.v4.new_markdown_cell("""Which beliefs matter? Rank correlation of each believed/true ratio with the errors. (In our
runs the believed L_eff dominates the force error: it is the master's voltage-to-force gain
v1 = T1·L_eff^/K, so a wrong L_eff scales every force the operator feels.)"""),
    nbf.v4.new_code_cell("""from scipy.stats import spearmanr
truth = base.identified()
for k in bs[0]:
    ratio = np.array([b[k] / truth[k] for b in bs])
    rho = spearmanr(ratio, pe).statistic
    rho_f = spearmanr(ratio[np.isfinite(fe)], fe[np.isfinite(fe)]).statistic
    print(f"{k:>8}: rho(position) = {rho:+.2f}   rho(force) = {rho_f:+.2f}")"""),
    key_numbers_cell('{"position_error_rms_um": {n: s["position_error_rms"] * 1e6 for n, s in summ.items()}, '
                     '"contact_force_max_N": summ["paper_table_iv"]["contact_force_max"], '
                     '"robustness_stable": int(ok.sum()), "robustness_runs": int(ok.size), '
                     '"robustness_energy_max_J": float(W.max()), "energy_bound_J": float(rob[0]["energy_bound"])}'),
]
nb = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3", "language": "python"}})
nbf.write(nb, Path(__file__).with_name("04_closed_loop.ipynb"))
