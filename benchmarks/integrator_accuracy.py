"""Accuracy of the discrete slave step (RODAS3, and ROS2 for comparison) against a VODE-BDF
reference at rtol 1e-11, on a 5 Hz, 10 V sine plus a 5 V step over 0.15 s at Ts = 1e-4 s.

    .venv/bin/python benchmarks/integrator_accuracy.py
"""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_models import TS, _reference  # noqa: E402  (the reference lives with the tests)

from telemicro_id.models import slave_model  # noqa: E402
from telemicro_id.parameters import paper_parameters  # noqa: E402

CASES = [("paper (Tables II-III)", {}),
         ("B2, sigma1, sigma2 x 10", {"B2": 10.787e3, "sigma1": 8e3, "sigma2": 2e5}),
         ("K2, sigma0 x 10", {"K2": 3e6, "sigma0": 5e5})]

print(f"{'case':<26}{'method':<8}" + "".join(f"n_sub={n:<6}" for n in (1, 2, 4)))
t = np.arange(1500) * TS
v = 10 * np.sin(2 * np.pi * 5 * t) + 5 * (t > 0.07)
for case, ch in CASES:
    p = paper_parameters("slave").replace(**ch)
    R = _reference(p, v)
    for method in ("rodas3", "ros2"):
        errs = []
        for n in (1, 2, 4):
            f = slave_model().step(TS, n, method)
            X = np.vstack([np.zeros(3), np.array(f.mapaccum(len(v) - 1)(np.zeros(3), np.vstack([v[:-1], 0 * v[:-1]]), p.vector())).T])
            errs.append(np.max(np.abs(X[:, 0] - R[:, 0])) / np.max(np.abs(R[:, 0])))
        print(f"{case:<26}{method:<8}" + "".join(f"{e:<12.1e}" for e in errs))
