"""Crash-safe logs (issue 12, item 6): the log is an experiment from its first row on, complete
rows reach the file within a drain period, a write error latches the safe state, the summary
counts the rows on disk, and the launcher's death stops the loop with zero outputs.

Reproduces the issue's failures first: after SIGKILL the log stayed ``.csv.tmp`` without a
sidecar, with a cut last row telemicro-id refused and up to ~0.1 s of rows lost in stdio
buffers; on a full disk the loop kept controlling and reported 5 000 rows with 245 on disk.
"""
from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from telemicro_contract.formats import LOG_SOURCE
from telemicro_id.experiments import load_experiment
from telemicro_runtime.run import EXIT_SAFE_STATE, run, run_command

from test_codegen import TS

# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = pytest.mark.timing


@pytest.fixture(scope="module")
def built(standin):
    return standin


def test_after_sigkill_the_log_loads_up_to_its_last_row_with_nothing_lost(built, tmp_path):
    """The loop stalls itself at cycle 20000 (free clock: no watchdog) and is killed there:
    every one of the 20000 rows before it is on disk, under the final name, with its sidecar."""
    log = tmp_path / "killed.csv"
    cmd = run_command(built, clock="free", realtime=False, duration=10.0, log=log,
                      extra=["--inject-stall", "20000:5000000"])
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and (not log.is_file() or log.stat().st_size < 20000 * 200):
        time.sleep(0.05)
    time.sleep(0.5)  # in the 5 s stall: the drain thread has long written everything it had
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["killed.csv", "killed.json"]
    side = json.loads(log.with_suffix(".json").read_text())
    assert side["kind"] == "slave_response" and side["run"]["stop_reason"] == "running"
    exp = load_experiment(log)
    assert len(exp) == 20000
    np.testing.assert_array_equal(exp.time, np.arange(20000) * TS)


def test_a_row_cut_by_a_crash_is_dropped_with_a_warning(built, tmp_path):
    log = tmp_path / "cut.csv"
    s = run(built, clock="free", realtime=False, duration=0.01, log=log)
    text = log.read_text()
    assert s["log_rows"] == 100 and text.endswith("\n")
    log.write_text(text[:-40])  # the kill came in the middle of the last row
    with pytest.warns(UserWarning, match=r"cut.csv: the last row \(101\) is cut \(\d+ of \d+ fields, no end of line\): "
                                         r"dropped"):
        exp = load_experiment(log)
    assert len(exp) == 99
    # cut inside its last value (%.17g digits, here a long one): every field is there and is a
    # number, a shorter, wrong one
    head, _, last = text.rstrip("\n").rpartition("\n")
    cells = last.split(",")
    log.write_text(head + "\n" + ",".join(cells[:-1] + ["0.12345678901234567"[:6]]))
    with pytest.warns(UserWarning, match=r"the last row \(101\) is cut \(its writer ends every row, no end of line\)"):
        exp = load_experiment(log)
    assert len(exp) == 99
    # the same file without the log's sidecar (a hand-written file whose last end of line is missing): kept
    sidecar = json.loads(log.with_suffix(".json").read_text())
    assert sidecar["source"] == LOG_SOURCE
    del sidecar["source"]
    log.with_suffix(".json").write_text(json.dumps(sidecar))
    log.write_text(text[:-1])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(load_experiment(log)) == 100


def test_an_existing_log_is_never_replaced_unless_asked(built, tmp_path):
    log = tmp_path / "once.csv"
    run(built, clock="free", realtime=False, duration=0.01, log=log)
    before = log.read_bytes()
    p = subprocess.run(run_command(built, clock="free", realtime=False, duration=0.02, log=log),
                       capture_output=True, text=True)
    assert p.returncode == 1 and f"log: {log} exists; a log is never replaced" in p.stderr
    assert log.read_bytes() == before
    log.unlink()  # the sidecar alone is protected too
    p = subprocess.run(run_command(built, clock="free", realtime=False, duration=0.02, log=log),
                       capture_output=True, text=True)
    assert p.returncode == 1 and "once.json exists" in p.stderr and not log.exists()
    s = run(built, clock="free", realtime=False, duration=0.02, log=log, overwrite_log=True)
    assert s["log_rows"] == 200 == len(load_experiment(log))


def _limit_file_size(nbytes):
    def pre():
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return pre


def test_a_write_error_mid_run_latches_the_safe_state_and_the_summary_counts_rows_on_disk(built, tmp_path):
    log, summary = tmp_path / "big.csv", tmp_path / "summary.json"
    # free clock: the loop waits for the log when its ring is full, so it is still running when
    # the write fails
    cmd = run_command(built, clock="free", realtime=False, duration=60.0, log=log, summary=summary)
    p = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=_limit_file_size(300_000))
    s = json.loads(summary.read_text())
    assert p.returncode == EXIT_SAFE_STATE, p.stderr
    assert s["safe_state"]["reason"] == f"log: write failed writing {log} (File too large)"
    assert s["outputs_at_exit"] == [0, 0] and s["log_ok"] is False and s["cycles"] < 600000
    # the row the failed write cut is taken back: the file ends on a complete row (a row cut inside its
    # last value read as a whole row with a shorter number: seen once as 918 rows read against 917)
    assert log.read_bytes().endswith(b"\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no cut row left to drop
        on_disk = len(load_experiment(log))
    assert s["log_rows"] == on_disk > 0
    assert f"{s['log_rows']} complete rows are on disk" in p.stderr


def test_a_full_disk_at_start_is_refused(built, tmp_path):
    log = tmp_path / "full.csv"
    log.symlink_to("/dev/full")
    p = subprocess.run(run_command(built, clock="free", realtime=False, duration=0.01, log=log, overwrite_log=True),
                       capture_output=True, text=True)
    assert p.returncode == 1 and f"log: cannot write {log}: disk full" in p.stderr


@pytest.fixture()
def small_disk(tmp_path):
    """A 256 KiB tmpfs, when this process may mount one (root); skipped otherwise."""
    mnt = tmp_path / "small"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (needs root): the file size limit test covers the path")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_a_disk_filling_up_mid_run_latches_the_safe_state(built, tmp_path, small_disk):
    """The issue's case: a full disk used to keep the loop controlling with no safe state."""
    log = small_disk / "run.csv"
    s = run(built, clock="free", realtime=False, duration=60.0, log=log, summary=tmp_path / "s.json")
    assert s["exit_code"] == EXIT_SAFE_STATE and s["outputs_at_exit"] == [0, 0]
    assert s["safe_state"]["reason"] == f"log: disk full writing {log} (No space left on device)"
    assert log.read_bytes().endswith(b"\n")  # the cut row taken back
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert s["log_rows"] == len(load_experiment(log)) > 0


def _children(pid: int) -> list[int]:
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        kids += [int(c) for c in (task / "children").read_text().split()]
    return kids


def test_the_launchers_death_stops_the_loop_with_zero_outputs(built, tmp_path):
    log, summary = tmp_path / "orphan.csv", tmp_path / "summary.json"
    launcher = subprocess.Popen([sys.executable, "-m", "telemicro_runtime.cli", "run", str(built), "--no-rt",
                                 "--duration", "60", "--log", str(log), "--summary", str(summary),
                                 "--set", "missed_periods_max=1000"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and (not log.is_file() or log.stat().st_size < 100_000):
        time.sleep(0.05)
    (loop_pid,) = _children(launcher.pid)
    launcher.send_signal(signal.SIGKILL)
    launcher.wait(timeout=10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and Path(f"/proc/{loop_pid}").exists() and \
            "zombie" not in Path(f"/proc/{loop_pid}/status").read_text():
        time.sleep(0.02)
    assert not Path(f"/proc/{loop_pid}").exists() or "zombie" in Path(f"/proc/{loop_pid}/status").read_text()
    s = json.loads(summary.read_text())
    assert s["stop_reason"] == "launcher died" and s["outputs_at_exit"] == [0, 0] and s["safe_state"] is None
    assert s["log_rows"] == s["cycles"] == len(load_experiment(log)) and 0 < s["cycles"] < 600000
