"""The udp chain's loop timing next to the sim rig's (issue 7, item 7).  Printed, not asserted.

Same generated design, same machine, same run, one after the other:

1. real-time at the design's sample time: ``telemicro_rt --rig sim`` (the baseline: plant in
   process) and ``telemicro_rt --rig udp`` against ``tm_rig_sim_udp`` on loopback (a second
   process, SCHED_FIFO, pinned to another CPU).  Wake-up latency and compute time (for udp it
   includes the round trip: command sent -> sample back) p50/p99/max, missed deadlines, how the
   run ended, and the udp/sim ratios.
2. free-running lock-step throughput (``--clock free``): cycles per second of each chain and
   their ratio, i.e. the cost of a loopback round trip per cycle without the clock.

    .venv/bin/python benchmarks/bench_udp.py [--duration 10] [--design DESIGN.toml]

A safe state in the udp real-time run is reported, not hidden: on a loaded machine without a
real-time kernel a scheduling hiccup longer than ``silence`` periods is exactly what the udp
rig must latch on.
"""
from __future__ import annotations

import argparse
import json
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
from telemicro_runtime.run import run  # noqa: E402


def udp_run(out: Path, duration: float, clock: str, tmp: Path, wait_us: int) -> dict:
    proc, port = start_rig_sim(out, summary=tmp / "rigsim.json", watchdog_ms=5000)
    cmd = [str(loop_binary(out)), "--rig", "udp", "--clock", clock, "--duration", repr(duration),
           "--summary", str(tmp / "udp.json"), "--rig-opt", f"port={port}", "--rig-opt", f"wait_us={wait_us}",
           "--rig-opt", f"stats={tmp / 'stats.json'}"]
    if clock == "free":
        cmd.append("--no-rt")
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    stop_rig_sim(proc)
    s = json.loads((tmp / "udp.json").read_text())
    s["wall"] = wall
    s["exit_code"] = p.returncode
    s["udp"] = json.loads((tmp / "stats.json").read_text())
    s["rigsim"] = json.loads((tmp / "rigsim.json").read_text())
    return s


def fmt(h: dict | None) -> str:
    if not h:
        return "-"
    return f"p50 {h['p50']:.1f} p99 {h['p99']:.1f} max {h['max']:.1f}"


def ended(s: dict) -> str:
    st = s["safe_state"]
    return "completed" if st is None else f"SAFE STATE at cycle {st['cycle']}: {st['reason']}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=10.0, help="real-time run length [s] (each chain)")
    ap.add_argument("--free-duration", type=float, default=2.0, help="free-running length [s of plant time]")
    ap.add_argument("--design", default=str(ROOT / "data" / "designs" / "corrected_table_iv.toml"))
    ap.add_argument("--wait-us", type=int, default=50, help="udp answer budget per read [us]")
    ns = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        out = tmp / "gen"
        generate(ns.design, out)
        build(out)
        build_rigs(out)
        Ts = json.loads((out / "manifest.json").read_text())["sample_time"]
        print(f"[setup] {ns.design}: generated, built, rig simulator linked; sample time {Ts * 1e6:.0f} us")

        sim = run(out, rig="sim", duration=ns.duration)
        udp = udp_run(out, ns.duration, "realtime", tmp, ns.wait_us)
        rt = sim["realtime"]
        print(f"[realtime] granted: {rt['sched_policy']} prio {rt['sched_priority']}, mlockall {rt['memory_locked']}, "
              f"kernel {rt['preempt']}; rig-sim: {udp['rigsim']['realtime']}")
        for name, s in (("sim (baseline)", sim), ("udp", udp)):
            print(f"[realtime] {name:15s} {s['cycles']} cycles, missed {s['missed_deadlines']}, "
                  f"latency us {fmt(s['latency_us'])}; compute us {fmt(s['compute_us'])}; {ended(s)}")
        u = udp["udp"]
        print(f"[realtime] udp link: {u['fresh']} fresh samples, {u['silent_reads']} silent reads, {u['lagging']} "
              f"lagging answers, rejected {sum(v for k, v in u['packets'].items() if k != 'accepted')}")
        if sim["latency_us"] and udp["latency_us"]:
            print(f"[realtime] ratio udp / sim: latency p50 {udp['latency_us']['p50'] / sim['latency_us']['p50']:.2f} "
                  f"p99 {udp['latency_us']['p99'] / sim['latency_us']['p99']:.2f}; compute p50 "
                  f"{udp['compute_us']['p50'] / sim['compute_us']['p50']:.2f} "
                  f"p99 {udp['compute_us']['p99'] / sim['compute_us']['p99']:.2f}")

        t0 = time.perf_counter()
        fs = run(out, rig="sim", clock="free", realtime=False, duration=ns.free_duration)
        sim_wall = time.perf_counter() - t0
        fu = udp_run(out, ns.free_duration, "free", tmp, 200000)
        rs, ru = fs["cycles"] / sim_wall, fu["cycles"] / fu["wall"]
        print(f"[free] lock-step throughput: sim {rs:.0f} cycles/s, udp {ru:.0f} cycles/s "
              f"(ratio udp / sim {ru / rs:.2f}; {1e6 / ru - 1e6 / rs:.1f} us per cycle for the round trip); "
              f"udp {ended(fu)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
