"""Tuning and telemetry inside the real loop (``telemicro_rt --tune-port/--telemetry-port``).

The loop (tm_main.c) calls the hooks of tm_tuning.h (a validated update is applied at a cycle
boundary) and tm_telemetry.h (every N-th cycle's record to a loopback port).
"""
from __future__ import annotations

import json
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from telemicro_id.experiments import load_experiment
from telemicro_runtime.build import build
from telemicro_runtime.run import run, run_command
from telemicro_runtime.telemetry import TelemetryReceiver
from telemicro_runtime.tuning import TuningClient

from test_codegen import STANDIN_PAR, generate_standin

KEY_HEX = "a5" * 32


@pytest.fixture(scope="module")
def wired(tmp_path_factory):
    out = tmp_path_factory.mktemp("wired")
    generate_standin(out)
    build(out)
    helptext = subprocess.run([str(out / "telemicro_rt"), "--help"], capture_output=True, text=True).stdout
    assert "--tune-port" in helptext and "--telemetry-port" in helptext, "the loop lost its tuning/telemetry hooks"
    (out / "tuning.key").write_text(KEY_HEX + "\n")
    (out / "tuning.key").chmod(0o600)  # a key readable by others is refused
    return out


def free_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_update_takes_effect_exactly_at_the_reported_cycle(wired, tmp_path):
    """A real-time run takes a signed update mid-run: its log equals the untouched run up to the
    reported cycle and departs from it there (the plant steps once per cycle, so the two runs
    can be compared cycle by cycle)."""
    port, tel_port = free_port(), free_port()
    new_par = list(STANDIN_PAR)
    new_par[1] *= 2.0  # the stand-in's slave position gain
    reply = {}

    def tuner():
        time.sleep(0.4)
        with TuningClient(port, bytes.fromhex(KEY_HEX), timeout=2.0) as c:
            reply.update(c.send(new_par))

    with TelemetryReceiver(tel_port) as rx:
        th = threading.Thread(target=tuner)
        th.start()
        cmd = run_command(wired, duration=1.0, log=tmp_path / "tuned.csv", summary=tmp_path / "summary.json",
                          limits={"missed_periods_max": 1000})  # not a real-time machine: see test_timing.py
        cmd += ["--tune-port", str(port), "--tune-key-file", str(wired / "tuning.key"),
                "--telemetry-port", str(tel_port), "--telemetry-decimation", "50"]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        th.join()
        assert p.returncode == 0, p.stderr
        s = json.loads((tmp_path / "summary.json").read_text())
        rx.poll(0.3)
    assert reply["reason"] == "accepted", reply
    c = int(reply["cycle"])
    assert s["tuning"]["applied"] == 1 and s["tuning"]["last_applied_cycle"] == c and 0 < c < s["cycles"]
    ref = run(wired, clock="free", realtime=False, duration=1.0, log=tmp_path / "ref.csv")
    a, b = load_experiment(tmp_path / "tuned.csv"), load_experiment(tmp_path / "ref.csv")
    va, vb = a.extra["cmd_slave_voltage"], b.extra["cmd_slave_voltage"]  # before saturation
    np.testing.assert_array_equal(va[:c], vb[:c])
    assert va[c] != vb[c]
    np.testing.assert_array_equal(a.measurement[:c + 1], b.measurement[:c + 1])  # the plant had not seen it yet
    # telemetry: every 50th cycle of the run, the default signals, nothing rejected
    assert s["telemetry"]["dropped"] == 0 and rx.rejected == 0
    assert rx.received >= s["cycles"] // 50 and "state_x_fly" not in rx.names and "voltage" in rx.names
    assert rx.cycle == (s["cycles"] - 1) // 50 * 50


def test_tune_port_without_key_is_refused_at_start(wired):
    p = subprocess.run([str(wired / "telemicro_rt"), "--no-rt", "--clock", "free", "--duration", "0.01",
                        "--tune-port", str(free_port())], capture_output=True, text=True, timeout=30)
    assert p.returncode == 1 and "--tune-port needs --tune-key-file FILE" in p.stderr
    p = subprocess.run([str(wired / "telemicro_rt"), "--no-rt", "--clock", "free", "--duration", "0.01",
                        "--telemetry-port", "5000", "--telemetry-host", "10.1.2.3"], capture_output=True, text=True)
    assert p.returncode == 1 and "telemetry: host 10.1.2.3 is not a loopback address" in p.stderr
