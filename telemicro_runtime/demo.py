"""The main job of the README (``make demo``), end to end on the shipped data.

Now: load the shipped experiments, simulate the paper's models (Tables I-III) on each logged
voltage, print the NRMSE, and write a figure.  Later stages (identify -> check -> generate ->
build -> run -> report) are added here as they land.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from telemicro_id.experiments import load_experiment  # noqa: E402
from telemicro_id.parameters import master_physical, paper_parameters  # noqa: E402
from telemicro_id.simulate import nrmse, simulate_experiment  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "data" / "experiments"


def run(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    params = {"master": paper_parameters("master"), "slave": paper_parameters("slave")}
    phys = master_physical(params["master"])
    print(f"[models] master (Table I): M1 = {phys['M1']:.4f}, B1 = {phys['B1']:.2f} (Table IV: 7.3304, 491.13)")
    files = sorted(DATA.glob("*.csv"))
    report = {"experiments": []}
    fig, axes = plt.subplots(len(files), 1, figsize=(8, 2.2 * len(files)))
    for ax, f in zip(axes, files):
        t0 = time.perf_counter()
        exp = load_experiment(f)
        y_hat = simulate_experiment(params[exp.model], exp)
        err = nrmse(exp.measurement, y_hat)
        dt = time.perf_counter() - t0
        print(f"[simulate] {f.name}: {exp.kind}, {len(exp)} samples, paper model NRMSE = {100 * err:.3f} % ({dt:.2f} s)")
        report["experiments"].append({"file": f.name, "kind": exp.kind, "nrmse": err})
        if exp.kind == "slave_sine":
            ax.plot(exp.voltage, exp.measurement * 1e6, lw=0.8, label="measured")
            ax.plot(exp.voltage, y_hat * 1e6, "--", lw=0.8, label="paper model")
            ax.set_xlabel("voltage [V]")
            ax.set_ylabel("q2 [µm]")
        else:
            scale = 1.0 if exp.model == "master" else 1e6
            ax.plot(exp.time, exp.measurement * scale, lw=0.8, label="measured")
            ax.plot(exp.time, y_hat * scale, "--", lw=0.8, label="paper model")
            ax.set_xlabel("time [s]")
            ax.set_ylabel("angle [rad]" if exp.model == "master" else "q2 [µm]")
        ax.set_title(f"{f.name}  (NRMSE {100 * err:.2f} %)", fontsize=9)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "experiments.png", dpi=110)
    (out / "report.json").write_text(json.dumps(report, indent=2) + "\n")
    print(f"[report] wrote {out / 'experiments.png'} and {out / 'report.json'}")
    return report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--out", default="out/demo", help="output directory (default out/demo)")
    ns = ap.parse_args(argv)
    run(Path(ns.out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
