"""The numerical falsification of (10) at its defaults, on both sides of the boundary (issue 15).

Prints, per sigma2 of the test family of tests/test_lugre_passivity.py (boundary sigma2 = 800), the
verdict of :func:`telemicro_design.lugre_passivity.cross_check`, the amplitude it found extraction
at, the energy and the time.  Every rho < 0 must read "extracts" or "inconclusive", never "none".

    python benchmarks/bench_falsification.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from telemicro_design.lugre_passivity import cross_check  # noqa: E402

BASE = dict(sigma0=5e4, sigma1=800.0, Fc=5.0, Fs=10.0, v_st=0.01)


def main() -> int:
    print("| σ2 | ρ [N·s/m] | verdict | found at v_max [m/s] | energy [mJ] | time |")
    print("|---|---|---|---|---|---|")
    bad = 0
    for s2 in (0.0, 400.0, 700.0, 757.0, 799.9, 808.0, 2e4):
        t = time.perf_counter()
        c = cross_check({**BASE, "sigma2": s2})
        dt = time.perf_counter() - t
        bad += c["rho"] < 0 and c["verdict"] == "none"
        print(f"| {s2:g} | {c['rho']:+.1f} | {c['verdict']} | {c['v_max']:.4g} | {1e3 * c['energy']:.4g} | {dt:.1f} s |")
    print("false 'none' verdicts:", bad)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
