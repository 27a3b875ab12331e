"""Points per second of a design study on this machine, in one run: a single process (plain loop,
the baseline), the serial executor, the local pool with 1 and 2 workers, and a Dask LocalCluster
of 2 single-threaded workers.

The study is data/studies/shape_gains.toml (25 grid points over Kp x Kv, each the gate's checks
plus the section 9 scenario compiled to C) with the scenario shortened to --duration seconds.
Every executor is warmed up first (its workers import the packages and compile the closed loop
once), so the times are the steady state; the warm-up is reported separately.  Per-point
overhead = (executor time - plain-loop time) / points, with the same number of workers doing the
same work.  Every executor's table is checked to be the plain loop's, bit for bit.

    .venv/bin/python benchmarks/bench_sweep.py [--duration 3] [--points 25]
"""
import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from telemicro_contract.executors import DaskExecutor, LocalPool, SerialExecutor  # noqa: E402
from telemicro_design.studies import load_study, with_values  # noqa: E402
from telemicro_design.studies.sweep import evaluate_point  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--points", type=int, default=25)
    ns = ap.parse_args()
    study = load_study(ROOT / "data/studies/shape_gains.toml")
    designs = [with_values(d, {"scenario.duration": ns.duration}) for d in study.designs[:ns.points]]
    tasks = [(d, True) for d in designs]
    n = len(tasks)
    print(f"{n} points of {study.path.name}, scenario {ns.duration:g} s ({int(ns.duration * 1e4)} samples) each")

    t = time.perf_counter()
    evaluate_point(tasks[0])  # compile in this process
    warm = time.perf_counter() - t
    t = time.perf_counter()
    reference = [evaluate_point(x) for x in tasks]
    base = time.perf_counter() - t
    rows = [("single process (plain loop, baseline)", 1, base, warm)]

    gate_tasks = [(d, False) for d in designs] * 20  # the gate only: ~1 ms of work per task
    t = time.perf_counter()
    gate_ref = [evaluate_point(x) for x in gate_tasks]
    gate_base = time.perf_counter() - t
    gate = {}

    def timed(make, label):
        t = time.perf_counter()
        ex = make()
        ex.map(evaluate_point, tasks[:ex.workers] * 2)  # every worker compiles once
        w = time.perf_counter() - t
        t = time.perf_counter()
        out = ex.map(evaluate_point, tasks)
        dt = time.perf_counter() - t
        assert all(r.ok for r in out), [r.error for r in out if not r.ok]
        same = [r.value for r in out] == reference
        t = time.perf_counter()
        g = ex.map(evaluate_point, gate_tasks)
        gate[label] = (time.perf_counter() - t, ex.workers, [r.value for r in g] == gate_ref)
        ex.close()
        rows.append((label + ("" if same else "  TABLE DIFFERS"), ex.workers, dt, w))

    timed(SerialExecutor, "serial executor")
    timed(lambda: LocalPool(1), "local pool, 1 worker")
    timed(lambda: LocalPool(2), "local pool, 2 workers")

    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    client = Client(cluster)
    timed(lambda: DaskExecutor(client), "Dask LocalCluster, 2 workers")
    client.close()
    cluster.close()

    print(f"{'executor':<40} {'workers':>7} {'seconds':>8} {'points/s':>9} {'x baseline':>10} "
          f"{'overhead/point':>15} {'warm-up':>8}")
    for label, w, dt, wu in rows:
        over = (dt - base / w) / n  # against the ideal share of the plain loop
        print(f"{label:<40} {w:>7} {dt:>8.2f} {n / dt:>9.2f} {base / dt:>10.2f} {over * 1e3:>12.1f} ms "
              f"{wu:>7.1f}s")
    print(f"\nper-task overhead, {len(gate_tasks)} gate-only tasks (no simulation; plain loop "
          f"{1e3 * gate_base / len(gate_tasks):.2f} ms per task):")
    for label, (dt, w, same) in gate.items():
        print(f"  {label:<38} {1e3 * dt / len(gate_tasks):7.2f} ms per task wall, "
              f"{1e3 * (dt * w - gate_base) / len(gate_tasks):7.2f} ms of worker time over the plain loop"
              + ("" if same else "  RESULTS DIFFER"))
    one = next(dt for label, w, dt, _ in rows if label.startswith("local pool, 1"))
    two = next(dt for label, w, dt, _ in rows if label.startswith("local pool, 2"))
    dask = next(dt for label, w, dt, _ in rows if label.startswith("Dask"))
    print(f"speed-up 2 workers vs 1: local pool {one / two:.2f}x, Dask (2) vs local pool (1) {one / dask:.2f}x")


if __name__ == "__main__":
    main()
