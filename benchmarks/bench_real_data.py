"""Measured piezo data (issue 3 item 8): LuGre slave vs the best linear model on piezo-dbo.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_real_data.py [--lugre P.json] [--linear P.json]
        [--plot docs/real_data.png] [--extra LABEL=P.json]... [--json OUT.json]

Evaluates two parameter files (default: the shipped ``data/parameters/piezo_dbo_lugre.json`` and
``piezo_dbo_linear.json``, made by ``telemicro-id fit ... --starts``) the way the issue asks:
the whole 1 Hz record simulated from rest on its voltage, NRMSE on the fitted part (0-20 s) and
on the unseen part (20-40 s), each with the output offset fitted in that window, and on the
authors' test record.  Then what limits the result:

* harmonic floors on 20-40 s: the best periodic output made of harmonic 1 (any linear model),
  of the odd harmonics (any LuGre slave (5)-(6), see ``telemicro_id.multistart.harmonic_floor``)
  and of all harmonics (any periodic model); the sensor noise floor (second differences);
* the residual of each model split into its periodic part (the mean cycle), its even-harmonic
  share, a slow drift (1 s moving mean of the rest) and what remains;
* a static quadratic output map y = a + b*yhat + c*yhat^2 fitted on 2-20 s to each model's
  simulation and applied on 20-40 s (NOT the paper's model: it shows what an even nonlinearity
  would add).

``--extra LABEL=FILE`` scores further parameter files the same way (the fit variants of
docs/real_data.md, made by the ``telemicro-id fit`` commands listed there).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from telemicro_id.records import noise_level  # noqa: E402
from telemicro_id.experiments import load_experiment  # noqa: E402
from telemicro_id.multistart import harmonic_floor, input_frequency  # noqa: E402
from telemicro_id.parameters import ParameterSet, load_parameters  # noqa: E402
from telemicro_id.recipes import validate  # noqa: E402
from telemicro_id.simulate import nrmse, simulate_experiment  # noqa: E402

DATA = ROOT / "data" / "piezo-dbo"
PARAMS = ROOT / "data" / "parameters"
FIT, UNSEEN = (0.0, 20.0), (20.0, float("inf"))


def scores(p: ParameterSet, rec, test, fit_nrmse: float | None = None) -> dict:
    """NRMSE on the fitted part (the fit's own, from its estimated initial state, when given),
    the fitted part simulated from rest (first 2 cycles left out: the start is not forgotten
    yet), the unseen part (whole record simulated from rest) and the test record."""
    return {"fit": fit_nrmse if fit_nrmse is not None else validate(p, [rec], score=FIT)[0]["nrmse"],
            "fit_from_rest_2_20": validate(p, [rec], score=(2.0, FIT[1]))[0]["nrmse"],
            "unseen": validate(p, [rec], score=UNSEEN)[0]["nrmse"],
            "test": validate(p, [test])[0]["nrmse"]}


def fitted_nrmse(path) -> float | None:
    """The NRMSE a ``telemicro-id fit`` report gives for its (first) record, if any."""
    doc = json.loads(Path(path).read_text())
    exps = doc.get("experiments") or []
    return exps[0].get("nrmse") if exps else None


def floors(rec, window=UNSEEN) -> dict:
    """Harmonic floors (any linear / any LuGre (5)-(6) / any periodic model) and the noise floor."""
    f = input_frequency(rec)
    m = (rec.time >= window[0]) & (rec.time < window[1])
    return {"frequency": f,
            "linear_any": harmonic_floor(rec, [1], window, f),
            "odd_harmonics": harmonic_floor(rec, range(1, 40, 2), window, f),
            "all_harmonics": harmonic_floor(rec, range(1, 40), window, f),
            "noise": noise_level(rec.measurement) / float(np.std(rec.measurement[m]))}


def residual_parts(p: ParameterSet, rec, window=UNSEEN) -> dict:
    """Residual on ``window`` (rms, um): periodic mean cycle, its even harmonics, drift, rest."""
    y_hat = simulate_experiment(p, rec)
    m = (rec.time >= window[0]) & (rec.time < window[1])
    r = rec.measurement[m] - y_hat[m]
    r = r - r.mean()
    per = int(round(1.0 / (input_frequency(rec) * rec.sample_time)))
    n = (len(r) // per) * per
    r = r[:n]
    cyc = r.reshape(-1, per).mean(axis=0)
    periodic = np.tile(cyc, n // per)
    spec = np.fft.rfft(cyc)
    even = spec.copy()
    even[1::2] = 0.0
    even[0] = 0.0
    even_part = np.tile(np.fft.irfft(even, per), n // per)
    rest = r - periodic
    drift = np.convolve(rest, np.ones(per) / per, mode="same")
    um = lambda a: 1e6 * float(np.sqrt(np.mean(a ** 2)))  # noqa: E731
    return {"total_um": um(r), "periodic_um": um(periodic), "periodic_even_um": um(even_part),
            "drift_um": um(drift), "remainder_um": um(rest - drift)}


def quadratic_output_map(p: ParameterSet, rec) -> float:
    """NRMSE on 20-40 s of y = a + b*yhat + c*yhat^2, (a, b, c) fitted on 2-20 s (diagnostic;
    the first two cycles, where the simulation from rest has not forgotten its start, left out)."""
    y_hat = simulate_experiment(p, rec)
    fm = (rec.time >= 2.0) & (rec.time < FIT[1])
    um = rec.time >= UNSEEN[0]
    u = (y_hat - y_hat[fm].mean()) / np.std(y_hat[fm])
    A = np.column_stack([np.ones_like(u), u, u ** 2])
    c, *_ = np.linalg.lstsq(A[fm], rec.measurement[fm], rcond=None)
    pred = A[um] @ c
    return nrmse(rec.measurement[um], pred + np.mean(rec.measurement[um] - pred))


def plot(p_lugre, p_lin, rec, path: Path) -> Path:
    """Loop (position vs voltage) measured vs fitted, 20-40 s, and the residuals of both models."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    um = rec.time >= UNSEEN[0]
    y = rec.measurement[um] * 1e6
    fig, ax = plt.subplots(2, 2, figsize=(12, 8))
    sims = {}
    for name, p in (("LuGre slave", p_lugre), ("linear (no hysteresis)", p_lin)):
        y_hat = simulate_experiment(p, rec)[um] * 1e6
        sims[name] = y_hat + np.mean(y - y_hat)
    v = rec.voltage[um]
    last = rec.time[um] >= rec.time[-1] - 2.0
    ax[0, 0].plot(v[last], y[last], "k", lw=1.2, label="measured")
    for (name, yh), st in zip(sims.items(), ("--", ":")):
        ax[0, 0].plot(v[last], yh[last], st, lw=1.4, label=f"{name}: NRMSE {100 * nrmse(y, yh):.2f} %")
    ax[0, 0].set(xlabel="voltage [V]", ylabel="position [µm]",
                 title="hysteresis loop, last 2 cycles (unseen part)")
    ax[0, 0].legend(fontsize=8)
    for name, yh in sims.items():
        ax[0, 1].plot(v[last], (y - yh)[last], lw=1.0, label=name)
    ax[0, 1].set(xlabel="voltage [V]", ylabel="residual [µm]", title="residual vs voltage, last 2 cycles")
    ax[0, 1].legend(fontsize=8)
    for name, yh in sims.items():
        ax[1, 0].plot(rec.time[um], y - yh, lw=0.5, label=name)
    ax[1, 0].set(xlabel="time [s]", ylabel="residual [µm]", title="residual, 20-40 s (simulated from rest at 0 s)")
    ax[1, 0].legend(fontsize=8)
    per = int(round(1.0 / (input_frequency(rec) * rec.sample_time)))
    for name, yh in sims.items():
        r = (y - yh)[: (len(y) // per) * per]
        spec = np.abs(np.fft.rfft(r.reshape(-1, per).mean(axis=0))) * 2 / per
        ax[1, 1].bar(np.arange(1, 8) + (0.2 if "linear" in name else -0.2), spec[1:8], width=0.4, label=name)
    ax[1, 1].set(xlabel="harmonic of the 1 Hz input", ylabel="amplitude [µm]",
                 title="harmonics of the mean residual cycle (20-40 s)")
    ax[1, 1].legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def extra_rows(items, rec, test) -> list[dict]:
    """``LABEL=FILE`` parameter files (e.g. the fit variants of docs/real_data.md): one row each."""
    rows = []
    for it in items or []:
        label, sep, path = it.partition("=")
        if not sep:
            raise SystemExit(f"--extra {it!r}: expected LABEL=FILE.json")
        p = load_parameters(path, "slave")
        rows.append({"variant": label, "file": path, **scores(p, rec, test, fitted_nrmse(path)),
                     "params": dict(p)})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lugre", default=str(PARAMS / "piezo_dbo_lugre.json"))
    ap.add_argument("--linear", default=str(PARAMS / "piezo_dbo_linear.json"))
    ap.add_argument("--plot", help="write the figure (PNG)")
    ap.add_argument("--extra", action="append", metavar="LABEL=FILE",
                    help="also score this parameter file (repeatable), e.g. a fit variant")
    ap.add_argument("--json", help="write all numbers to this JSON file")
    ns = ap.parse_args(argv)
    rec = load_experiment(DATA / "piezo_dbo_model.csv")
    test = load_experiment(DATA / "piezo_dbo_test.csv")
    pl, pn = load_parameters(ns.lugre, "slave"), load_parameters(ns.linear, "slave")
    sl, sn = scores(pl, rec, test, fitted_nrmse(ns.lugre)), scores(pn, rec, test, fitted_nrmse(ns.linear))
    fl = floors(rec)
    out = {"lugre": sl, "linear": sn, "ratio": {k: sl[k] / sn[k] for k in sl}, "floors_unseen": fl,
           "floors_fit": floors(rec, FIT), "floors_fit_without_first_cycle": floors(rec, (1.0, 20.0)),
           "residual_lugre": residual_parts(pl, rec), "residual_linear": residual_parts(pn, rec),
           "quadratic_output_map_unseen": {"lugre": quadratic_output_map(pl, rec),
                                           "linear": quadratic_output_map(pn, rec)}}
    print(f"{'model':<26} {'fit window':>11} {'2-20 s, rest':>13} {'unseen 20-40 s':>15} {'test record':>12}")
    for name, s in (("LuGre slave", sl), ("linear, no hysteresis", sn)):
        print(f"{name:<26} {100 * s['fit']:>10.3f}% {100 * s['fit_from_rest_2_20']:>12.3f}% "
              f"{100 * s['unseen']:>14.3f}% {100 * s['test']:>11.3f}%")
    r = out["ratio"]
    print(f"{'ratio LuGre/linear':<26} {r['fit']:>11.3f} {r['fit_from_rest_2_20']:>13.3f} {r['unseen']:>15.3f} "
          f"{r['test']:>12.3f}   (target on the unseen part: <= 0.5)")
    print(f"floors on 20-40 s: any linear model {100 * fl['linear_any']:.3f} %, any LuGre slave (odd harmonics) "
          f"{100 * fl['odd_harmonics']:.3f} %, any periodic model {100 * fl['all_harmonics']:.3f} %, "
          f"sensor noise {100 * fl['noise']:.3f} %")
    print(f"best ratio any LuGre slave (5)-(6) can reach on 20-40 s: >= "
          f"{fl['odd_harmonics'] / fl['linear_any']:.3f} (odd-harmonic floor / linear floor)")
    for k in ("residual_lugre", "residual_linear"):
        r = out[k]
        print(f"{k}: rms {r['total_um']:.3f} um = periodic {r['periodic_um']:.3f} (even harmonics "
              f"{r['periodic_even_um']:.3f}) + drift {r['drift_um']:.3f} + rest {r['remainder_um']:.3f} um")
    q = out["quadratic_output_map_unseen"]
    print(f"diagnostic, + static quadratic output map fitted on 2-20 s (not the paper's model), 20-40 s: "
          f"LuGre {100 * q['lugre']:.3f} %, linear {100 * q['linear']:.3f} %, ratio {q['lugre'] / q['linear']:.3f}")
    if ns.extra:
        out["extra"] = extra_rows(ns.extra, rec, test)
        print(f"{'variant':<44} {'fit':>8} {'2-20 rest':>9} {'unseen':>8} {'test':>8}")
        for r in out["extra"]:
            print(f"{r['variant']:<44} {100 * r['fit']:>7.3f}% {100 * r['fit_from_rest_2_20']:>8.3f}% "
                  f"{100 * r['unseen']:>7.3f}% {100 * r['test']:>7.3f}%")
    if ns.plot:
        print(f"wrote {plot(pl, pn, rec, Path(ns.plot))}")
    if ns.json:
        Path(ns.json).write_text(json.dumps(out, indent=2, default=float) + "\n")
        print(f"wrote {ns.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
