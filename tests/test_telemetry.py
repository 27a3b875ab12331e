"""Live telemetry: the loop hook (tm_telemetry.c, driven here by a small C loop that calls
tm_telemetry_cycle once per cycle with a log-like record) and the receiver / ``watch``."""
from __future__ import annotations

import json
import math
import shutil
import socket
import subprocess
import threading
from pathlib import Path

import pytest

from telemicro_runtime import watch
from telemicro_runtime.telemetry import TelemetryError, TelemetryReceiver, decode, encode_data

C = Path(__file__).resolve().parents[1] / "telemicro_runtime" / "c"
# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = [pytest.mark.timing, pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")]

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
#include "tm_telemetry.h"
/* usage: drv HOST PORT CYCLES DECIMATION PACE_US -> telemetry JSON.  The record has 20 columns,
 * column c of cycle k holds c + k/1000; the last cycle latches the safe state. */
int main(int argc, char **argv)
{
    if (argc != 6)
        return 2;
    static const char *const cols[20] = {"time", "period", "theta", "position", "F1", "force", "T1", "T2",
        "cmd_master_voltage", "cmd_slave_voltage", "master_voltage", "voltage", "saturated", "latency_us",
        "compute_us", "state_z", "state_xf_L1", "state_xf_L2", "state_xf_E1", "state_xf_E2"};
    const char *names[TM_TEL_MAX];
    int idx[TM_TEL_MAX];
    int n = tm_telemetry_pick(cols, 20, tm_telemetry_default_signals, names, idx);
    tm_telemetry_config cfg = {argv[1], atoi(argv[2]), atoi(argv[4]), 0, 1e-4, n, names, idx};
    char err[256];
    tm_telemetry *t = tm_telemetry_open(&cfg, err, sizeof err);
    if (t == NULL) {
        fprintf(stderr, "%s\n", err);
        return 1;
    }
    long cycles = atol(argv[3]), pace = atol(argv[5]);
    double rec[20];
    for (long k = 0; k < cycles; k++) {
        for (int c = 0; c < 20; c++)
            rec[c] = c + k / 1000.0;
        int safe = k == cycles - 1;
        if (safe)
            tm_telemetry_event(t, k, k * 1e-4, "udp: silence: no sensor packet for 3 periods");
        tm_telemetry_cycle(t, k, k * 1e-4, safe, rec);
        if (pace > 0) {
            struct timespec ts = {0, pace * 1000L};
            nanosleep(&ts, NULL);
        }
    }
    tm_telemetry_json(stdout, t);
    printf("\n");
    tm_telemetry_close(t);
    return 0;
}
"""


@pytest.fixture(scope="module")
def sender(tmp_path_factory):
    d = tmp_path_factory.mktemp("tel")
    (d / "drv.c").write_text(DRIVER)
    exe = d / "drv"
    p = subprocess.run(["gcc", "-std=c11", "-D_GNU_SOURCE", "-O2", "-Wall", "-Wextra", "-Werror", f"-I{C}",
                        str(d / "drv.c"), str(C / "tm_telemetry.c"), str(C / "tm_packet.c"), "-o", str(exe), "-lz"],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr

    def run(port, cycles=2000, decimation=10, pace_us=0, host="127.0.0.1"):
        return subprocess.run([str(exe), host, str(port), str(cycles), str(decimation), str(pace_us)],
                              capture_output=True, text=True, timeout=30)
    return run


def test_decimated_signals_arrive_with_schema_values_and_the_safe_state(sender):
    with TelemetryReceiver(0) as rx:
        p = sender(rx.port, cycles=2000, decimation=10)
        assert p.returncode == 0, p.stderr
        rx.poll(0.5)
        sent = json.loads(p.stdout)
        assert sent == {"port": rx.port, "decimation": 10, "signals": 12, "sent": 200 + 1 + 2 + 1, "dropped": 0}
        assert rx.rejected == 0 and rx.lost == 0 and rx.received == 204  # 200 data, 3 schema, 1 event
        assert rx.names == ["theta", "position", "F1", "force", "master_voltage", "voltage", "latency_us",
                            "compute_us", "state_xf_L1", "state_xf_L2", "state_xf_E1", "state_xf_E2"]
        assert rx.sample_time == 1e-4
        # the last data datagram is cycle 1990: column c of the record holds c + k/1000
        assert rx.cycle == 1990 and rx.latest["theta"] == 2 + 1.990 and rx.latest["state_xf_E2"] == 19 + 1.990
        assert list(rx.time)[:2] == [0.0, 10 * 1e-4] and len(rx.time) == 200
        s = rx.status()
        assert s["safe"] and s["event"] == "udp: silence: no sensor packet for 3 periods"
        assert s["flywheels"] == {"L1": 16 + 1.99, "L2": 17 + 1.99, "E1": 18 + 1.99, "E2": 19 + 1.99}
        line = rx.status_line()
        assert "cycle 1990" in line and "latency 15.0 us" in line and "flywheels L1 18 L2 19 E1 20 E2 21" in line
        assert "safe state: LATCHED (udp: silence: no sensor packet for 3 periods)" in line


def test_nobody_listening_costs_a_counted_drop_not_a_stall(sender):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = sender(port, cycles=1000, decimation=10)
    out = json.loads(p.stdout)
    assert p.returncode == 0 and out["sent"] + out["dropped"] == 100 + 1 + 1 + 1 and out["sent"] >= 1


def test_telemetry_stays_on_loopback_unless_allowed(sender):
    p = sender(47999, host="192.0.2.7")
    assert p.returncode == 1
    assert "telemetry: host 192.0.2.7 is not a loopback address" in p.stderr
    assert "telemetry_allow_remote = true" in p.stderr


def test_receiver_rejects_bad_datagrams():
    good = encode_data([1.0, 2.0], seq=1, cycle=0, time_s=0.0)
    assert decode(good)["values"] == [1.0, 2.0]
    for bad, msg in [(good[:-1], "171 bytes"), (b"XXXX" + good[4:], "bad magic"),
                     (good[:50] + bytes([good[50] ^ 1]) + good[51:], "bad crc32")]:
        with pytest.raises(TelemetryError, match=msg):
            decode(bad)
    with TelemetryReceiver(0) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(good[:-1], ("127.0.0.1", rx.port))
        s.sendto(good, ("127.0.0.1", rx.port))
        rx.poll(0.3)
        assert rx.rejected == 1 and rx.received == 1 and rx.names == []  # values wait for a schema


def test_watch_headless_plots_and_prints_the_status(sender, tmp_path, capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # the sender paces itself at ~100 us per cycle for 0.3 s while watch draws 6 frames of 100 ms
    result = {}
    th = threading.Timer(0.05, lambda: result.setdefault("p", sender(port, cycles=3000, decimation=20, pace_us=100)))
    th.start()
    out = tmp_path / "watch.png"
    rc = watch.main(["--port", str(port), "--frames", "8", "--interval-ms", "100", "--out", str(out), "--json"])
    th.join()
    assert rc == 0 and out.is_file() and out.stat().st_size > 10000
    status = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert result["p"].returncode == 0
    assert status["received"] >= 100 and status["rejected"] == 0 and status["safe"] is True
    assert status["cycle"] == 2980 and status["cycle_rate_hz"] > 0
    assert math.isclose(status["latency_us"], 13 + 2.98) and set(status["flywheels"]) == {"L1", "L2", "E1", "E2"}
    assert watch.main(["--frames", "3"]) == 2
