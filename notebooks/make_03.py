"""Writes notebooks/03_passivity_design.ipynb (kept as a script so the notebook's source diffs cleanly)."""
from pathlib import Path

import nbformat as nbf

def key_numbers_cell(expr):
    """The last cell of every notebook: the numbers tests/test_notebooks.py re-executes and asserts."""
    return nbf.v4.new_code_cell("# key numbers (asserted by tests/test_notebooks.py)\nimport json\nKEY = " + expr
                                + "\nprint(\"key numbers:\", json.dumps(KEY, sort_keys=True))")


cells = [
    nbf.v4.new_markdown_cell("""# 03 — Passivity design: margins, regions of passing designs, LuGre cross-check

`telemicro-design check DESIGN.toml` is the deployment gate (issue 4): it runs the conditions of the
paper — Barabanov–Ortega (10), Proposition 1, the Lyapunov function (23) with its bound (43) and decay
rate (25), the flywheel initialisations (35), (42), (48) — with the identified parameters and with the
parameters the controller believes (Table IV's hatted values). This notebook shows how the margins
move with the design choices and where the passing designs are."""),
    nbf.v4.new_code_cell("""import os
from pathlib import Path
import numpy as np
%matplotlib inline
import matplotlib.pyplot as plt

from telemicro_design.design import load_design
from telemicro_design.passivity import check_design, decay_rate_max, delta_v_max
from telemicro_design.lugre_passivity import max_energy_extraction

ROOT = Path.cwd() if (Path.cwd() / "data").is_dir() else Path.cwd().parent
OUT = Path(os.environ.get("TELEMICRO_NB_OUT", ROOT / "out" / "notebooks"))
OUT.mkdir(parents=True, exist_ok=True)
paper = load_design(ROOT / "data/designs/paper_table_iv.toml")
report = check_design(paper)
print(report.format_table())"""),
    nbf.v4.new_markdown_cell("""Table IV fails only `delta_v` (43), with both parameter sets; the suggestion is the largest
admissible δ_v over both. `data/designs/corrected_table_iv.toml` applies it (δ_v = 0.82) and passes:"""),
    nbf.v4.new_code_cell("""corrected = load_design(ROOT / "data/designs/corrected_table_iv.toml")
rc = check_design(corrected)
print("corrected passes:", rc.passed, "- smallest margin:", min((c.margin, c.id) for c in rc.checks))"""),
    nbf.v4.new_markdown_cell("""## δ_v,max and γ_max as functions of ε

(43): δ_v ≤ δ_v,max = sqrt(M_E/2 − ε² M_E²/(2 Kp)); with Kp = 5e6 the ε term is negligible and
δ_v,max ≈ sqrt(M_E/2) — 0.915 (identified M_E) or 0.823 (believed M_E), far below Table IV's 5.
(25): γ_max is the smallest generalised eigenvalue of (W, P) (SciPy); Proposition 1 needs γ < 2ε and
γ < 2(Kv/M_E − ε). With Kv = 7.45 the decay rate is limited by 2ε."""),
    nbf.v4.new_code_cell("""c = paper.controller
eps = np.linspace(0.005, 0.5, 100)
fig, axs = plt.subplots(1, 2, figsize=(10, 3.5))
for label, bel in (("identified", False), ("believed", True)):
    ME = float(paper.decomposition(bel).M_E)
    axs[0].plot(eps, [delta_v_max(e, c["Kp"], ME) for e in eps], label=f"δ_v,max ({label}, M_E = {ME:.3f})")
    axs[1].plot(eps, [decay_rate_max(e, c["Kv"], c["Kp"], ME) for e in eps], label=f"γ_max (25), {label}")
axs[0].axhline(c["delta_v"], color="r", ls="--", label="Table IV δ_v = 5")
axs[0].axhline(corrected.controller["delta_v"], color="g", ls=":", label="corrected δ_v = 0.82")
axs[0].set_yscale("log"); axs[0].set_xlabel("ε"); axs[0].legend(fontsize=7)
axs[1].plot(eps, 2 * eps, "k:", label="2ε (Proposition 1)")
axs[1].axhline(c["gamma"], color="r", ls="--", label="γ = 0.1")
axs[1].axvline(c["epsilon"], color="gray", lw=0.5)
axs[1].set_xlabel("ε"); axs[1].set_ylabel("rate [1/s]"); axs[1].legend(fontsize=7)
fig.tight_layout(); fig.savefig(OUT / "03_delta_gamma_vs_eps.png", dpi=100)
print("gamma_max(25) at eps = 0.06:", decay_rate_max(0.06, c["Kv"], c["Kp"], float(paper.decomposition().M_E)))"""),
    nbf.v4.new_markdown_cell("""## Region of passing designs in the (ε, γ) plane

Every other value from the corrected design; a point passes when all 22 checks of the paper's conditions
hold (both parameter sets; `sampled=False` leaves out the gate's two checks of the sampled loop, which
simulate the scenario, ~1 s a point). The upper edge is γ = γ_max(ε) of (25) (just below 2ε here); ε itself is free up to the
positive-definiteness of (23), which Kp = 5e6 makes irrelevant."""),
    nbf.v4.new_code_cell("""E = np.linspace(0.01, 0.3, 40)
G = np.linspace(0.01, 0.5, 40)
ok = np.array([[check_design(corrected.replace(controller={"epsilon": float(e), "gamma": float(g)}),
                             suggest=False, sampled=False).passed for e in E] for g in G])
fig, ax = plt.subplots(figsize=(5, 4))
ax.contourf(E, G, ok, levels=[-0.5, 0.5, 1.5], colors=["#f4c7c3", "#b7e1cd"])
ax.plot(E, 2 * E, "k:", label="γ = 2ε")
ax.plot(0.06, 0.1, "ko", label="Table IV (ε, γ)")
ax.set_xlabel("ε"); ax.set_ylabel("γ [1/s]"); ax.set_ylim(G[0], G[-1]); ax.legend()
ax.set_title("passing designs (green)")
fig.savefig(OUT / "03_region_eps_gamma.png", dpi=100)
print(f"{ok.mean():.0%} of the grid passes")"""),
    nbf.v4.new_markdown_cell("""## Flywheel thresholds: margins of (35 i), (42), (48)

The initial kinetic energy ½ M_f x0² must exceed ½ M_f f_o² plus a term that depends on the
design: |μ|/(1+μ) Ḡ_L for L1, and 2 F̂_E,max/(γ δ_v) V(0)^½ (E1) or 2 A_max/(γ δ_v) V(0)^½ (E2).
With Table IV's V(0) = 0 the shape terms vanish, so raising f_o to §9's values (30, 35) makes E1, E2
fail (`paper_shape_flywheels_off.toml`), while raising L1, L2 to 7, 10 still passes the
initialisation (the locked flywheels switch off during the run, when G_L exceeds Ḡ_L = 2)."""),
    nbf.v4.new_code_cell("""fo = np.linspace(0.5, 40, 200)
fig, ax = plt.subplots(figsize=(6, 3.5))
for name, col in (("L1", "C0"), ("E1", "C1"), ("E2", "C2")):
    m = [check_design(corrected.replace(flywheels={name: {"f_o": float(f)}}), suggest=False, sampled=False)
         .get(f"flywheel_{name}").margin for f in fo]
    ax.plot(fo, m, col, label=f"{name}: x0 = {corrected.flywheels[name]['x0']:g}")
    ax.axvline(corrected.flywheels[name]["f_o"], color=col, ls=":", lw=0.8)
for f, lab in ((7, "L1 (§9)"), (30, "E1 (§9)"), (35, "E2 (§9)")):
    ax.axvline(f, color="gray", lw=0.5); ax.text(f, 5, lab, rotation=90, fontsize=7)
ax.axhline(0, color="k", lw=0.8); ax.set_xlabel("threshold f_o"); ax.set_ylabel("margin [J]")
ax.set_ylim(-100, 50); ax.legend(fontsize=8); fig.tight_layout()
fig.savefig(OUT / "03_flywheel_margins.png", dpi=100)
off = check_design(load_design(ROOT / "data/designs/paper_shape_flywheels_off.toml"))
print("shape-off preset fails:", sorted({c.id for c in off.failed()}))
print({k: v["suggested"] for k, v in off.suggestions.items()})"""),
    nbf.v4.new_markdown_cell("""With V(0) > 0 the shape-flywheel bounds depend on γ δ_v: the smallest E1 initial speed that
passes (42), as a function of V(0), for Table IV's δ_v = 5 (invalid by (43)) and the corrected 0.82:"""),
    nbf.v4.new_code_cell("""V0 = np.logspace(-6, -1, 30)
fig, ax = plt.subplots(figsize=(5, 3.5))
for dv in (5.0, 0.82):
    need = [check_design(corrected.replace(bounds={"V0": float(v)}, controller={"delta_v": dv}),
                         suggest=False, sampled=False).get("flywheel_E1").rhs for v in V0]  # rhs of (42)
    ax.loglog(V0, np.sqrt(2 * np.array(need) / corrected.flywheels["E1"]["M_f"]), label=f"δ_v = {dv:g}")
ax.set_xlabel("V(0) [J]"); ax.set_ylabel("smallest E1 x0"); ax.legend()
fig.savefig(OUT / "03_e1_x0_vs_V0.png", dpi=100)"""),
    nbf.v4.new_markdown_cell("""## LuGre passivity without the inequality (item 6)

`max_energy_extraction` asks IPOPT for the velocity input (0 < q' ≤ v_max, horizon T, z(0) = 0) that
extracts the most energy −∫F_H q' dt from the LuGre model. On a test family with Fs − Fc = Fc
(so ρ = σ2 − σ1 and the boundary of (10) is σ2 = σ1 = 800 N s/m): below the boundary the optimiser
finds extraction that grows with the amplitude; above it, none."""),
    nbf.v4.new_code_cell("""base = dict(sigma0=5e4, sigma1=800.0, Fc=5.0, Fs=10.0, v_st=0.01)
rows = []
for s2 in (0.0, 400.0, 808.0, 2e4):
    for vm in (0.5, 2.0):
        r = max_energy_extraction({**base, "sigma2": s2}, v_max=vm, horizon=0.25)
        rows.append((s2, r.rho, vm, r.energy, r.energy_fine))
        print(f"sigma2 = {s2:7g}  rho = {r.rho:8.1f}  v_max = {vm:3g}  extracted = {r.energy * 1e3:9.4f} mJ"
              f"  (10x finer grid: {r.energy_fine * 1e3:9.4f} mJ)")
r = max_energy_extraction({**base, "sigma2": 0.0}, v_max=0.5, horizon=0.25)
fig, axs = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True)
axs[0].step(r.t[:-1], r.v, where="post"); axs[0].set_ylabel("q' [m/s]")
axs[1].plot(r.t, base["sigma0"] * r.z / base["Fs"]); axs[1].set_ylabel("σ0 z / Fs")
axs[1].set_xlabel("time [s]"); axs[0].set_title(f"extracting input, ρ = {r.rho:g}: {r.energy * 1e3:.2f} mJ")
fig.tight_layout(); fig.savefig(OUT / "03_lugre_extraction.png", dpi=100)"""),
    nbf.v4.new_markdown_cell("""The optimal input is a pump: load the bristles slowly (g ≈ Fs) above r_b = Fc(1 + σ2/σ1), then
release them at full speed (g → Fc), where σ1 ż q' < 0 outweighs the dissipation. r_b < Fs exactly
when ρ < 0, which is why (10) is the boundary. The paper's slave has ρ = 1.966e4 N s/m: passive with
a wide margin, identified and believed."""),
    nbf.v4.new_markdown_cell("""## The loop in the frequency domain

`telemicro_id.linearize` gives the identified slave as a python-control state space (presliding: σ0 in
parallel with K2; sliding: the Coulomb level removed, σ2 kept), and
`telemicro_design.closed_loop.linearize_loop` the design's sampled loop at rest (the very controller
step the runtime compiles, with the plant stepped over Ts). Bode: how the master (Q1) and the slave (q2)
follow the operator's force F1; Nyquist: the loop gain at the slave's voltage, with its margins."""),
    nbf.v4.new_code_cell("""import control
from telemicro_id import linearize
from telemicro_design.closed_loop import linearize_loop, loop_gain, loop_margins

for regime in ("presliding", "sliding"):
    Gs = linearize(corrected.slave, regime)
    wn = np.sqrt(abs(np.prod(np.linalg.eigvals(Gs.A))))
    print(f"slave {regime:>10}: DC gain {float(control.dcgain(Gs)[0, 0]) * 1e6:.4f} µm/V, "
          f"poles {np.round(np.linalg.eigvals(Gs.A), 1)} 1/s")
loop = linearize_loop(corrected)
f = np.logspace(-1, np.log10(0.5 / corrected.sample_time) - 0.01, 600)
z = np.exp(2j * np.pi * f * corrected.sample_time)
H = np.array([loop(zi) for zi in z])          # (frequency, output, input)
fig, axs = plt.subplots(2, 1, figsize=(8, 5), sharex=True, layout="constrained")
for j, (name, unit) in enumerate((("Q1 (master, eq. (7))", "m/N"), ("q2 (slave)", "m/N"))):
    axs[0].loglog(f, np.abs(H[:, j, 0]) * 1e6, label=f"{name} / F1")
    axs[1].semilogx(f, np.degrees(np.unwrap(np.angle(H[:, j, 0]))), label=f"{name} / F1")
axs[0].set_ylabel("gain [µm/N]"); axs[1].set_ylabel("phase [deg]"); axs[1].set_xlabel("frequency [Hz]")
axs[0].legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8, frameon=False)
axs[0].set_title("corrected Table IV: the pair's response to the operator's force (linearised at rest)")
for ax in axs: ax.grid(alpha=0.3, which="both")
follow = abs(H[np.argmin(abs(f - 1.0)), 1, 0] / H[np.argmin(abs(f - 1.0)), 0, 0])
print(f"|q2/Q1| at 1 Hz = {follow:.4f}")"""),
    nbf.v4.new_code_cell("""L = loop_gain(corrected)
Lw = np.array([complex(L(zi)) for zi in z])
m = loop_margins(corrected)
fig, ax = plt.subplots(figsize=(5.5, 5), layout="constrained")
ax.plot(Lw.real, Lw.imag, label="L(e^{jωTs}), 0.1 Hz ... Nyquist")
ax.plot(Lw.real, -Lw.imag, ":", color="C0", lw=0.8, label="negative frequencies")
ax.plot([-1], [0], "r+", ms=12, label="-1")
ax.add_patch(__import__("matplotlib").patches.Circle((-1, 0), m["stability_margin"], fill=False, ls="--", color="r", lw=0.6))
ax.set_xlim(-3, 16); ax.set_ylim(-9, 9); ax.set_aspect("equal")
ax.set_xlabel("Re L"); ax.set_ylabel("Im L"); ax.set_title("loop gain at the slave's voltage")
ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1), fontsize=8, frameon=False)
print(f"gain margin {m['gain_margin_db']:.1f} dB at {m['phase_crossover_hz']:.0f} Hz, phase margin "
      f"{m['phase_margin_deg']:.1f} deg at {m['gain_crossover_hz']:.1f} Hz, stability margin {m['stability_margin']:.3f}")"""),
    key_numbers_cell('{"paper_table_iv_passes": bool(report.passed), "corrected_passes": bool(rc.passed), '
                     '"grid_pass_fraction": float(ok.mean()), "phase_margin_deg": m["phase_margin_deg"], '
                     '"gain_margin_db": m["gain_margin_db"], "stability_margin": m["stability_margin"], '
                     '"slave_follows_master_1Hz": float(follow)}'),
]

nb = nbf.v4.new_notebook(cells=cells, metadata={"kernelspec": {"name": "python3", "display_name": "Python 3",
                                                               "language": "python"}})
out = Path(__file__).with_name("03_passivity_design.ipynb")
nbf.write(nb, out)
print(f"wrote {out}")
