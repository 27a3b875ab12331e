"""Speed of the N = 4 family fit on the whole piezo-dbo record (issue 15 item 6: <= 60 s), as a
ratio against another revision (default ``main``) measured in the same run.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_family_speed.py [--base main] [--rounds 1]
        [--elements 4] [--json OUT.json]

Both revisions run the same command, alternating (base, this checkout, base, ...), each in a
fresh process with the kernel cache warm (``~/.cache/telemicro``, as on a user's second run):

    telemicro-id fit data/piezo-dbo/piezo_dbo_model.csv --fix K2=3e5 --accept-poor \\
        --asymmetry quadratic --elements 4 --out P.json

The base revision is ``git archive``-d into a temporary directory (nothing in this checkout is
changed).  Printed per run: wall time, the load average, the fit's cost and its unseen 20-40 s
NRMSE (``telemicro-id validate ... --score 20:40``); then the median ratio this / base of the
CPU time (user + system of the fit's process: on this shared 2-core machine the wall time follows
the other jobs' load, the CPU time hardly).  The
two revisions must give the same fit (a speed-up that changes the answer is not one): the
costs are compared.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RECORD = "data/piezo-dbo/piezo_dbo_model.csv"


def export(ref: str, where: Path) -> Path:
    """The tree of ``ref`` written to ``where`` (``git archive``)."""
    where.mkdir(parents=True)
    arch = subprocess.run(["git", "-C", str(ROOT), "archive", ref], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(where)], input=arch, check=True)
    return where


def run_fit(tree: Path, elements: int, out: Path) -> dict:
    """One fit in ``tree`` (a fresh process); its wall time, cost and unseen NRMSE."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "telemicro_id.cli", "fit", str(ROOT / RECORD), "--fix", "K2=3e5",
           "--accept-poor", "--asymmetry", "quadratic", "--elements", str(elements), "--out", str(out)]
    load = os.getloadavg()[0]
    c0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (c1.ru_utime - c0.ru_utime) + (c1.ru_stime - c0.ru_stime)
    if p.returncode != 0:
        raise SystemExit(f"{tree}: fit exited {p.returncode}:\n{p.stderr[-2000:]}")
    v = subprocess.run([sys.executable, "-m", "telemicro_id.cli", "validate", str(out), str(ROOT / RECORD),
                        "--score", "20:40", "--json"], cwd=tree, env=env, capture_output=True, text=True)
    unseen = json.loads(v.stdout)[0]["nrmse"] if v.returncode == 0 else float("nan")
    cost = json.loads(out.read_text())["solver"]["stages"][-1]["cost"]
    return {"wall": wall, "cpu": cpu, "load": load, "cost": cost, "unseen": unseen}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", default="main", help="git revision to compare against (default main)")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--elements", type=int, default=4)
    ap.add_argument("--json", help="write the runs here")
    a = ap.parse_args(argv)
    rows = {"base": [], "this": []}
    with tempfile.TemporaryDirectory() as tmp:
        base = export(a.base, Path(tmp, "base"))
        for r in range(a.rounds):
            for name, tree in (("base", base), ("this", ROOT)):
                res = run_fit(tree, a.elements, Path(tmp, f"{name}{r}.json"))
                rows[name].append(res)
                print(f"{name:<5} round {r}: {res['cpu']:7.1f} s CPU, {res['wall']:7.1f} s wall (load "
                      f"{res['load']:.2f}), cost {res['cost']}, "
                      f"unseen 20-40 s {100 * res['unseen']:.3f} %", flush=True)
    b = statistics.median(x["cpu"] for x in rows["base"])
    t = statistics.median(x["cpu"] for x in rows["this"])
    same = all(x["cost"] == y["cost"] for x, y in zip(rows["base"], rows["this"]))
    print(f"N = {a.elements} on the whole record, CPU time: this {t:.1f} s, {a.base} {b:.1f} s, ratio this/{a.base} "
          f"{t / b:.3f}; same fit (cost): {same}")
    if a.json:
        Path(a.json).write_text(json.dumps({"base": a.base, "runs": rows, "ratio": t / b, "same": same}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
