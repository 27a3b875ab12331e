"""What the integrity checks of issue 12 cost, against the same runs without them.  Printed, not asserted.

1. Start-up: the binary's own check of its constant tables (``seal_us`` in the summary: the
   SHA-256 of the tables + the comparison, tm_seal.c) against the whole start-up of a one-cycle
   run (process start to exit), and the launcher's check of the generated directory and the
   design files against the manifest (``seal.verify_directory``, SHA-256 of every file).
2. Crash-safe log: during a real-time run, how often the log file grows (the drain thread hands
   whole rows to the kernel every 2 ms; the issue asks for at least every 10 ms), polled from
   this process every 0.5 ms (the poller's own delays count against it).
3. Link authentication per cycle: lock-step ``--rig udp`` runs against ``tm_rig_sim_udp``
   (``--clock free``: one round trip per cycle, nothing waits for a clock), plain (version 1,
   crc32) and authenticated (version 2, HMAC-SHA256 with a session key on both sides),
   interleaved in the same run; the difference of the time per cycle is what the two HMACs of
   the loop and the two of the rig cost per cycle.

    .venv/bin/python benchmarks/bench_integrity.py [--design DESIGN.toml] [--cycles 20000] [--repeat 7]

On a shared machine a single lock-step run can be several times slower than the others (another
job took the CPU); the median and the best run are both printed.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from telemicro_runtime.build import build  # noqa: E402
from telemicro_runtime.codegen import generate  # noqa: E402
from telemicro_runtime.rigsim import build_rigs, loop_binary, start_rig_sim, stop_rig_sim  # noqa: E402
from telemicro_runtime.seal import verify_directory  # noqa: E402


def startup(out: Path, repeat: int) -> dict:
    exe = out / "telemicro_rt"
    seal, total = [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        p = subprocess.run([str(exe), "--clock", "free", "--no-rt", "--duration", "1e-4"], capture_output=True,
                           text=True, check=True)
        total.append((time.perf_counter() - t0) * 1e6)
        seal.append(json.loads(p.stdout)["seal_us"])
    verify = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        verify_directory(out)
        verify.append((time.perf_counter() - t0) * 1e6)
    return {"seal_us": statistics.median(seal), "startup_us": statistics.median(total),
            "verify_us": statistics.median(verify)}


def log_growth(out: Path, tmp: Path, seconds: float) -> dict:
    """Intervals [ms] between two growths of the log file of a real-time run."""
    log = tmp / "growth.csv"
    cmd = [str(out / "telemicro_rt"), "--duration", repr(seconds), "--log", str(log), "--overwrite-log",
           "--set", "missed_periods_max=10000", "--summary", str(tmp / "growth_summary.json")]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    times, last = [], -1
    while proc.poll() is None:
        size = log.stat().st_size if log.exists() else -1
        if size != last:
            times.append(time.perf_counter())
            last = size
        time.sleep(0.0005)
    gaps = sorted(1e3 * (b - a) for a, b in zip(times[1:], times[2:]))  # from the first row on
    q = lambda p: gaps[min(len(gaps) - 1, int(p * len(gaps)))]
    return {"n": len(gaps), "p50": q(0.5), "p99": q(0.99), "max": gaps[-1],
            "over_10ms": sum(g > 10.0 for g in gaps)}


def lockstep(out: Path, tmp: Path, cycles: int, key: Path | None) -> float:
    """Seconds per cycle of one lock-step udp run (plain when key is None)."""
    proc, port = start_rig_sim(out, summary=tmp / "rs.json", watchdog_ms=5000, key_file=key)
    cmd = [str(loop_binary(out)), "--rig", "udp", "--clock", "free", "--no-rt", "--duration",
           repr(cycles * 1e-4), "--summary", str(tmp / "loop.json"), "--rig-opt", f"port={port}",
           "--rig-opt", "wait_us=100000"]
    if key is not None:
        cmd += ["--rig-opt", "auth=on", "--rig-opt", f"key_file={key}"]
    try:
        subprocess.run(cmd, capture_output=True, text=True, check=True)
    finally:
        stop_rig_sim(proc)
    s = json.loads((tmp / "loop.json").read_text())
    assert s["cycles"] == cycles and s["safe_state"] is None, s["safe_state"]
    return s["wall_seconds"] / s["cycles"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--design", default=str(ROOT / "data" / "designs" / "corrected_table_iv.toml"))
    ap.add_argument("--cycles", type=int, default=20000, help="cycles per lock-step run")
    ap.add_argument("--repeat", type=int, default=7, help="runs of each kind (interleaved)")
    ns = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        out = tmp / "gen"
        generate(ns.design, out)
        build(out)
        build_rigs(out)
        key = tmp / "link.key"
        key.write_text("5a" * 32 + "\n")
        key.chmod(0o600)

        st = startup(out, max(ns.repeat * 4, 10))
        print(f"start-up (median of {max(ns.repeat * 4, 10)}), design {Path(ns.design).name}:")
        print(f"  binary's table check (seal_us)     {st['seal_us']:9.1f} us")
        print(f"  whole one-cycle run, exec to exit  {st['startup_us']:9.1f} us   "
              f"(check = {100 * st['seal_us'] / st['startup_us']:.2f} %)")
        print(f"  launcher's manifest check          {st['verify_us']:9.1f} us   (verify_directory, every file)")

        g = log_growth(out, tmp, 3.0)
        print(f"log file growth during a 3 s real-time run ({g['n']} intervals): p50 {g['p50']:.2f} ms, "
              f"p99 {g['p99']:.2f} ms, max {g['max']:.2f} ms, {g['over_10ms']} over 10 ms")

        plain, auth = [], []
        for _ in range(ns.repeat):
            plain.append(lockstep(out, tmp, ns.cycles, None))
            auth.append(lockstep(out, tmp, ns.cycles, key))
        p, a = statistics.median(plain), statistics.median(auth)
        pm, am = min(plain), min(auth)
        print(f"udp lock-step, {ns.cycles} cycles x {ns.repeat} runs each, interleaved (median | best):")
        print(f"  plain (crc32)                      {p * 1e6:9.2f} | {pm * 1e6:.2f} us/cycle  ({1 / p:9.0f} cycles/s)")
        print(f"  authenticated (HMAC-SHA256)        {a * 1e6:9.2f} | {am * 1e6:.2f} us/cycle  ({1 / a:9.0f} cycles/s)")
        print(f"  authentication per cycle           {(a - p) * 1e6:9.2f} | {(am - pm) * 1e6:.2f} us  (median ratio "
              f"{a / p:.3f}; {100 * (a - p) / 1e-4:.2f} % of the 100 us period; 2 HMACs in the loop + 2 in the rig)")
        print(f"  all runs plain [us]: {', '.join(f'{x * 1e6:.2f}' for x in plain)}")
        print(f"  all runs auth  [us]: {', '.join(f'{x * 1e6:.2f}' for x in auth)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
