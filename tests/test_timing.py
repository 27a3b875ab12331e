"""Timing faults (issue 12, item 3): a stall longer than ``missed_periods_max`` periods (default
10) latches the safe state with the reason, on every rig backend.

Reproduces the issue's failure first: a 0.5 s stall (``--rig-opt inject=stall@100:500000``) used
to miss 5 435 of 10 000 periods with no safe state while an amplifier held its last voltage.
The watchdog thread zeroes the outputs during the stall (tm_watchdog.c); the loop also counts
the periods it skipped (a process stopped as a whole, SIGSTOP, is caught that way).

Real-time runs on a shared machine: the stalls injected here (>= 3 ms) are far above the
machine's own hiccups seen in these short runs (the 10-period default is 1 ms).
"""
from __future__ import annotations

import json
import re
import signal
import subprocess
import time

import pytest

from telemicro_id.experiments import load_experiment
from telemicro_runtime.rigsim import loop_binary, start_rig_sim, stop_rig_sim
from telemicro_runtime.run import EXIT_SAFE_STATE, run, run_command

from test_codegen import TS

# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = pytest.mark.timing

WATCHDOG = (r"timing: no cycle completed for (\d+) periods \([\d.]+ ms\) after the deadline of cycle (\d+) "
            r"\(limit missed_periods_max = \1\); the watchdog zeroed the outputs ([\d.]+) ms after that deadline")


@pytest.fixture(scope="module")
def built(standin):
    return standin


def test_a_half_second_rig_stall_latches_the_safe_state_during_the_stall(built, tmp_path):
    """The issue's command: the sim rig's read of cycle 100 takes 0.5 s.

    A run the machine itself stalled before cycle 100 (a 1 ms hiccup of this shared, non-real-time
    machine latches the same safe state earlier: seen once at cycle 36 in a fresh-clone run) says
    nothing about the injected stall: it is run again, at most three times in all."""
    for _ in range(3):
        s = run(built, duration=1.0, log=tmp_path / "stall.csv", rig_options=["inject=stall@100:500000"],
                overwrite_log=True)
        if not (s["safe_state"] and s["safe_state"]["cycle"] < 100):
            break
    assert s["exit_code"] == EXIT_SAFE_STATE and s["stop_reason"] == "safe_state"
    st = s["safe_state"]
    m = re.fullmatch(WATCHDOG, st["reason"])
    assert m and m.group(1) == "10" and m.group(2) == "100", st["reason"]
    assert st["cycle"] == 100 and st["time"] == pytest.approx(100 * TS)
    # zeroed ~1 ms after the deadline, not when the read came back 0.5 s later
    assert 1.0 <= float(m.group(3)) < 50.0 and st["wall_time"] < 0.1
    assert s["outputs_at_exit"] == [0, 0] and s["cycles"] == 100 == s["log_rows"]
    assert len(load_experiment(tmp_path / "stall.csv")) == 100


def test_the_loop_stalling_itself_is_latched_and_the_bound_is_configurable(built, tmp_path):
    s = run(built, duration=0.2, extra=["--inject-stall", "50:5000"])
    assert s["exit_code"] == EXIT_SAFE_STATE and s["safe_state"]["cycle"] == 50
    assert re.fullmatch(WATCHDOG, s["safe_state"]["reason"])
    # with a bound above the stall (50 periods) the periods are skipped and counted, no fault
    s = run(built, duration=0.2, extra=["--inject-stall", "50:5000"], limits={"missed_periods_max": 500})
    assert s["exit_code"] == 0 and s["safe_state"] is None and s["limits"]["missed_periods_max"] == 500
    assert s["missed_deadlines"] >= 49 and s["cycles"] + s["missed_deadlines"] == 2000


def test_a_free_running_loop_has_no_deadlines_to_miss(built, tmp_path):
    s = run(built, clock="free", realtime=False, duration=0.05, extra=["--inject-stall", "10:5000"])
    assert s["exit_code"] == 0 and s["safe_state"] is None and s["cycles"] == 500


def _stop_and_continue(cmd, stop_after_s=0.3, stopped_s=0.05):
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(stop_after_s)
    proc.send_signal(signal.SIGSTOP)  # the whole process, watchdog thread included
    time.sleep(stopped_s)
    proc.send_signal(signal.SIGCONT)
    out, err = proc.communicate(timeout=30)
    return proc.returncode, err


def assert_caught_the_stop(reason):
    """A 50 ms stop against a 100-period (10 ms) bound: by the watchdog when it runs first after
    SIGCONT (zeroed >= 40 ms late), else by the loop's count of skipped periods (>= 400)."""
    m = re.fullmatch(WATCHDOG, reason)
    n = re.fullmatch(r"timing: (\d+) consecutive periods missed after cycle \d+ \(limit missed_periods_max = 100\)",
                     reason)
    assert (m and m.group(1) == "100" and float(m.group(3)) >= 40) or (n and int(n.group(1)) >= 400), reason


def test_a_stopped_process_is_caught_when_it_resumes(built, tmp_path):
    summary = tmp_path / "s.json"
    rc, err = _stop_and_continue(run_command(built, duration=5.0, summary=summary, realtime=False,
                                             limits={"missed_periods_max": 100}))
    s = json.loads(summary.read_text())
    assert rc == EXIT_SAFE_STATE, err
    assert_caught_the_stop(s["safe_state"]["reason"])
    assert s["outputs_at_exit"] == [0, 0] and s["cycles"] < 50000


def test_udp_rig_latches_a_loop_stall_and_the_rig_sees_only_zero_volts_after_it(built, tmp_path):
    """The same on the udp backend (rig-sim in a second process).  Its own link checks are set
    loose here (this machine is not real-time), so the loop's timing check is what fires."""
    rs_path = tmp_path / "rigsim.json"
    proc, port = start_rig_sim(built, summary=rs_path, watchdog_ms=5000)
    try:
        p = subprocess.run([str(loop_binary(built)), "--rig", "udp", "--duration", "1.0", "--summary",
                            str(tmp_path / "loop.json"), "--rig-opt", f"port={port}", "--rig-opt", "silence=10000",
                            "--rig-opt", "late=10000", "--rig-opt", "wait_us=200", "--set", "stale_cycles=10000",
                            # 5 ms of slack before the stall: a loaded 2-core machine delays a lock-step
                            # udp cycle by more than the default 1 ms now and then (seen at cycle 1)
                            "--set", "missed_periods_max=50", "--inject-stall", "300:50000"],
                           capture_output=True, text=True, timeout=60)
    finally:
        assert stop_rig_sim(proc) == 0
    s, rs = json.loads((tmp_path / "loop.json").read_text()), json.loads(rs_path.read_text())
    assert p.returncode == EXIT_SAFE_STATE, p.stderr
    assert re.fullmatch(WATCHDOG, s["safe_state"]["reason"]) and s["safe_state"]["cycle"] == 300
    assert s["outputs_at_exit"] == [0, 0] and rs["last_volts"] == [0, 0] and rs["exit_reason"] == "bye"
    assert rs["steps"] == 300  # the stalled cycle's command never went out


def test_udp_rig_stopped_process_is_caught(built, tmp_path):
    rs_path = tmp_path / "rigsim.json"
    proc, port = start_rig_sim(built, summary=rs_path, watchdog_ms=5000)
    try:
        rc, err = _stop_and_continue([str(loop_binary(built)), "--rig", "udp", "--duration", "5.0", "--summary",
                                      str(tmp_path / "loop.json"), "--rig-opt", f"port={port}",
                                      "--rig-opt", "silence=10000", "--rig-opt", "late=10000", "--rig-opt",
                                      "wait_us=200", "--set", "stale_cycles=10000",
                                      "--set", "missed_periods_max=100"])
    finally:
        assert stop_rig_sim(proc) == 0
    s = json.loads((tmp_path / "loop.json").read_text())
    assert rc == EXIT_SAFE_STATE, err
    assert_caught_the_stop(s["safe_state"]["reason"])
    assert json.loads(rs_path.read_text())["last_volts"] == [0, 0]
