"""Speed of the generated controller and of the real-time loop (issue 6, item 8).  Printed, not asserted.

1. The controller step in C (``tm_bench``), median over 1e6 calls in batches of 100, against
   the same CasADi Function called from Python (the baseline: what the design tools evaluate)
   and against the 100 us period (target: <= 1 %).
2. Its instruction count per call under ``valgrind --tool=callgrind`` (deterministic: a
   regression figure that does not depend on the machine's load).
3. The loop's wake-up latency (wake time - deadline) over ``--duration`` s at the design's
   sample time on the sim rig with the full log, against ``cyclictest`` (Debian package rt-tests)
   at the same interval, priority and CPU, measured in the same run, one after the other.
   Also the log drops (target 0).

    .venv/bin/python benchmarks/bench_runtime.py [--duration 60] [--design DESIGN.toml] [--step-only]

A design whose slave is a member of the model family (e.g. data/designs/family_example.toml)
benchmarks that member's controller.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from telemicro_runtime.build import build  # noqa: E402
from telemicro_runtime.codegen import generate  # noqa: E402
from telemicro_runtime.run import run  # noqa: E402


def bench_step(out: Path, calls: int) -> dict:
    p = subprocess.run([str(out / "tm_bench"), str(calls), "100"], capture_output=True, text=True, check=True)
    return json.loads(p.stdout)


def bench_casadi_python(design, n: int = 20000) -> float:
    from telemicro_design.controller import controller_function, controller_initial_state, controller_parameters

    f = controller_function(design.structure)  # the slave's family member (docs/model_family.md)
    par = np.asarray(controller_parameters(design), float)
    s = np.asarray(controller_initial_state(design), float)
    meas = np.array([0.35, 2e-6, 0.5, -0.05])
    times = []
    for _ in range(n // 100):
        t0 = time.perf_counter_ns()
        for _ in range(100):
            f(meas, s, par)
        times.append((time.perf_counter_ns() - t0) / 100)
    return float(np.median(times))


def callgrind_per_call(out: Path, calls: int = 2000) -> float | None:
    if shutil.which("valgrind") is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        cg = Path(tmp) / "cg.out"
        subprocess.run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={cg}",
                        "--toggle-collect=controller_step", str(out / "tm_bench"), str(calls), str(calls)],
                       capture_output=True, text=True, check=True)
        for line in cg.read_text().splitlines():
            if line.startswith("totals:") or line.startswith("summary:"):
                return int(line.split()[1]) / calls
    return None


def hist_quantiles(values_us: np.ndarray, counts: np.ndarray, overflow: int, vmax: float) -> dict:
    total = counts.sum() + overflow

    def q(p):
        need = max(1, int(p * total + 0.5))
        c = np.cumsum(counts)
        i = int(np.searchsorted(c, need))
        return float(values_us[i]) if i < len(values_us) else float(vmax)

    return {"p50": q(0.5), "p99": q(0.99), "p999": q(0.999), "max": float(vmax), "cycles": int(total)}


def run_cyclictest(interval_us: int, duration: float, priority: int, cpu: int) -> dict | None:
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    with tempfile.TemporaryDirectory() as tmp:
        js = Path(tmp) / "ct.json"
        cmd = [exe, "-m", "-p", str(priority), "-i", str(interval_us), "-t", "1", "-a", str(cpu),
               "-D", f"{int(duration)}", "-q", "-h", "10000", f"--histfile={Path(tmp) / 'ct.hist'}", f"--json={js}"]
        subprocess.run(cmd, capture_output=True, text=True, check=True)
        d = json.loads(js.read_text())
    th = d["thread"]["0"]
    hist = {int(k): int(v) for k, v in th["histogram"].items()}
    vals = np.array(sorted(hist))
    counts = np.array([hist[v] for v in vals])
    overflow = th["cycles"] - int(counts.sum())
    # cyclictest bins by whole microseconds (truncated): the bin of v us holds [v, v+1)
    out = hist_quantiles(vals + 1.0, counts, max(overflow, 0), th["max"])
    out.update(cmdline=" ".join(cmd), realtime_kernel=bool(d["sysinfo"]["realtime"]), version=d.get("rt_test_version:"))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--design", default=str(ROOT / "data/designs/corrected_table_iv.toml"))
    ap.add_argument("--duration", type=float, default=60.0, help="loop and cyclictest run time [s]")
    ap.add_argument("--calls", type=int, default=1_000_000)
    ap.add_argument("--out", default=str(ROOT / "out/bench_runtime"))
    ap.add_argument("--step-only", action="store_true", help="only the controller step (1, 2), not the loop")
    ns = ap.parse_args()
    from telemicro_design.design import load_design

    out = Path(ns.out)
    generate(ns.design, out)
    build(out)
    design = load_design(ns.design)
    Ts = float(design.sample_time)

    step = bench_step(out, ns.calls)
    py_ns = bench_casadi_python(design)
    print(f"[step] controller_step in C: median {step['median_ns']:.1f} ns/call over {step['calls']} calls "
          f"(min {step['min_ns']:.1f}, p99 {step['p99_ns']:.1f}); "
          f"{100 * step['median_ns'] * 1e-9 / Ts:.2f} % of the {Ts * 1e6:.0f} us period (target <= 1 %)")
    print(f"[step] baseline: the same CasADi Function called from Python: median {py_ns:.0f} ns/call "
          f"-> C is {py_ns / step['median_ns']:.0f}x faster")
    ir = callgrind_per_call(out)
    print(f"[step] callgrind: {ir:.0f} instructions per call" if ir is not None
          else "[step] callgrind: valgrind is not installed, skipped")
    if ns.step_only:
        return 0

    cpu = 1 if (Path("/sys/devices/system/cpu/cpu1").exists()) else 0
    with tempfile.TemporaryDirectory() as tmp:
        s = run(out, duration=ns.duration, log=Path(tmp) / "bench.csv", cpu=cpu, priority=80)
    lat, comp, rt = s["latency_us"], s["compute_us"], s["realtime"]
    print(f"[loop] telemicro_rt {ns.duration:g} s at {1 / Ts:.0f} Hz, sim rig, full log: {s['cycles']} cycles, "
          f"missed {s['missed_deadlines']}, log dropped {s['log_dropped']} (target 0)")
    print(f"[loop] latency us p50 {lat['p50']:.1f} p99 {lat['p99']:.1f} p99.9 {lat['p999']:.1f} max {lat['max']:.1f}; "
          f"compute us p50 {comp['p50']:.1f} p99 {comp['p99']:.1f} max {comp['max']:.1f}")
    print(f"[loop] granted: {rt['sched_policy']} prio {rt['sched_priority']}, mlockall {rt['memory_locked']}, "
          f"cpu {rt['cpu_affinity']}, cpu_dma_latency {rt['cpu_dma_latency_us']} us, kernel {rt['preempt']} "
          f"(real-time kernel: {rt['kernel_realtime']})")
    ct = run_cyclictest(int(round(Ts * 1e6)), ns.duration, 80, cpu)
    if ct is None:
        print("[loop] cyclictest not found (Debian package rt-tests): no baseline; "
              "install it with `apt-get install rt-tests` to compare")
    else:
        print(f"[loop] baseline cyclictest {ct['version']} ({ct['cmdline'].split(' --histfile')[0]}): "
              f"p50 {ct['p50']:.0f} p99 {ct['p99']:.0f} p99.9 {ct['p999']:.0f} max {ct['max']:.0f} us over {ct['cycles']} cycles")
        print(f"[loop] ratio telemicro_rt / cyclictest: p50 {lat['p50'] / ct['p50']:.2f}, p99 {lat['p99'] / ct['p99']:.2f} "
              f"(target <= 1.5), max {lat['max'] / ct['max']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
