"""Reading a rig log: the experiment loader against the one it replaced (issue 13 item 1).  Printed,
not asserted.

A C-loop log of the issue's size (137 000 cycles x 67 columns: the log's fixed columns, then
controller state and diagnostics, numbers as the loop writes them, %.10g) is written once; then,
in the same run, each reader parses it (best of ``--repeat``):

* ``previous``: the CSV reader of main at 7b0576e, verbatim below (csv.reader, one ``float()``
  per cell);
* ``np.loadtxt``: numpy's reader alone on the same text, the reference the issue names;
* ``readers.read_csv``: today's reader (one np.loadtxt call on the body, row-by-row only to
  name a bad cell);
* ``load_experiment``: today's whole loader (read, map to SI, validate, plausibility).

    .venv/bin/python benchmarks/bench_loader.py [--rows 137000] [--repeat 3]
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from telemicro_contract.formats import LOG_COLUMNS, LOG_KIND, log_units  # noqa: E402
from telemicro_id.experiments import ExperimentError, load_experiment  # noqa: E402
from telemicro_id.readers import read_csv  # noqa: E402


def previous_read_csv(path: Path) -> dict:
    """The reader this change replaced (telemicro_id/experiments.py at 7b0576e), minus its messages."""
    text = path.read_text()
    rows = list(csv.reader(text.splitlines()))
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    data = np.empty((len(body), len(header)))
    for i, row in enumerate(body):
        if len(row) != len(header):
            raise ValueError(f"row {i + 2} has {len(row)} fields")
        for j, cell in enumerate(row):
            data[i, j] = float(cell)
    return {h: data[:, j] for j, h in enumerate(header)}


def write_log(path: Path, rows: int, ncols: int = 67, Ts: float = 1e-4) -> None:
    rng = np.random.default_rng(0)
    fixed = [c.name for c in LOG_COLUMNS]
    names = fixed + [f"state_{i}" for i in range(12)] + [f"diag_{i}" for i in range(ncols - len(fixed) - 12)]
    data = rng.standard_normal((rows, len(names))) * 1e-3
    data[:, 0] = np.arange(rows) * Ts
    data[:, 1] = np.arange(rows)
    data[:, names.index("position")] *= 1e-2
    with open(path, "w") as f:
        f.write(",".join(names) + "\n")
        np.savetxt(f, data, delimiter=",", fmt="%.10g")
    path.with_suffix(".json").write_text(json.dumps({"kind": LOG_KIND, "sample_time": Ts, "units": log_units()}))


def best(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rows", type=int, default=137_000, help="cycles in the log (default 137000)")
    ap.add_argument("--repeat", type=int, default=3, help="best of N runs per reader (default 3)")
    ns = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rig_log.csv"
        write_log(path, ns.rows)
        text = path.read_text()
        body = text[text.index("\n") + 1:]
        print(f"log: {ns.rows} rows x {text[:text.index(chr(10))].count(',') + 1} columns, "
              f"{path.stat().st_size / 1e6:.1f} MB")
        a = previous_read_csv(path)
        b = read_csv(path, ExperimentError)
        assert list(a) == list(b) and all(np.array_equal(a[k], b[k]) for k in a), "readers disagree"
        t_prev = best(lambda: previous_read_csv(path), ns.repeat)
        t_np = best(lambda: np.loadtxt(io.StringIO(body), delimiter=","), ns.repeat)
        t_new = best(lambda: read_csv(path, ExperimentError), ns.repeat)
        t_load = best(lambda: load_experiment(path), ns.repeat)
    print(f"previous reader (csv + float per cell) {t_prev:6.2f} s")
    print(f"np.loadtxt alone                        {t_np:6.2f} s")
    print(f"readers.read_csv                        {t_new:6.2f} s   {t_prev / t_new:.2f}x faster than previous")
    print(f"load_experiment (read, SI, validate)    {t_load:6.2f} s   {t_prev / t_load:.2f}x faster than previous")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
