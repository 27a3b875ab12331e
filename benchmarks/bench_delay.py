"""``--delay auto`` (telemicro_id.delay): what it decides and what the decision costs.

1. The decision's CPU time against the warm 2 s fit it precedes (bench_fit's light rig, 1 Hz loop,
   10 kHz, seed 700), interleaved over ``--rounds`` rounds: the median ratio and its spread.
2. Rig 3 (benchmarks/rigs/rig3.toml) loop + step records delayed by 0 ... ``--max-shift`` samples
   (``synth --delay``): the delay the equation error decides (before the output-error refinement of
   ``telemicro-id fit``).

    nice -n 10 .venv/bin/python benchmarks/bench_delay.py [--rounds 5] [--max-shift 3]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from bench_convergence import records  # noqa: E402
from bench_fit import LIGHT  # noqa: E402

from telemicro_id.delay import decide_delay  # noqa: E402
from telemicro_id.estimation import FitError, fit  # noqa: E402
from telemicro_id.parameters import load_parameters, paper_parameters  # noqa: E402
from telemicro_id.synth import delay_output  # noqa: E402


def _cpu(fn) -> float:
    c0 = time.process_time()
    try:
        fn()
    except FitError:
        pass
    return time.process_time() - c0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--max-shift", type=int, default=3)
    ns = ap.parse_args(argv)
    start = paper_parameters("slave")
    recs = records(LIGHT, "loop", 2.0, 0.2, seed=700)
    fix = {"K2": LIGHT["K2"]}
    run_fit = lambda: fit(recs, "slave", start, fix=fix)  # noqa: E731
    run_delay = lambda: decide_delay(recs, "slave", start, fix=fix)  # noqa: E731
    run_fit(), run_delay()  # warm: kernels compiled / cached
    fits, delays = [], []
    for _ in range(ns.rounds):
        fits.append(_cpu(run_fit))
        delays.append(_cpu(run_delay))
    ratio = np.array(delays) / np.array(fits)
    print(f"warm 2 s fit (light rig loop): CPU {np.median(fits):.2f} s (runs {', '.join(f'{t:.2f}' for t in fits)}); "
          f"--delay auto's decision: CPU {np.median(delays):.2f} s (runs {', '.join(f'{t:.2f}' for t in delays)}); "
          f"ratio median {np.median(ratio):.2f} ({ratio.min():.2f} ... {ratio.max():.2f}); "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"  decided on these records: {run_delay()[1]}")
    rig3 = load_parameters(ROOT / "benchmarks" / "rigs" / "rig3.toml", "slave")
    base = records(rig3, "loop+step", 2.0, 0.2, seed=700)
    for k in range(ns.max_shift + 1):
        d, text, _ = decide_delay([delay_output(r, k) for r in base], "slave", start, fix={"K2": rig3["K2"]})
        print(f"rig 3 loop + step delayed by {k} samples: decided {d}: {text}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
