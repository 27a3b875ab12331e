"""Link and ports (issue 12, item 7): per-packet authentication on the udp rig link, the tuning
port kept on loopback, key files readable by others refused, ports outside 1..65535 refused.

Reproduces the issue's failures first: a spoofed sensor datagram with a valid crc was taken as
a sample; tuning bound 0.0.0.0 on request; a 0666 key file was accepted; port 70000 became 4464.
The forger here is the rig-sim's ``forge`` fault: one answer whose q2 is changed after it was
built, with the crc made valid again -- what anyone who can send a datagram with the rig's
source address can do (``connect()`` filters addresses, not forgers).
"""
from __future__ import annotations

import json
import re
import subprocess

import numpy as np
import pytest

from telemicro_id.experiments import load_experiment
from telemicro_runtime.rigsim import loop_binary, start_rig_sim, stop_rig_sim

from test_codegen import TS

# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = pytest.mark.timing

ONSET = 0.02
S = round(ONSET / TS)
LOCKSTEP = ["--clock", "free", "--no-rt", "--rig-opt", "wait_us=100000"]


@pytest.fixture(scope="module")
def built(standin):
    return standin  # with link.key


def udp_run(built, tmp_path, *, faults=(), rig_key=None, loop_opts=(), duration=0.05):
    rs = tmp_path / "rigsim.json"
    proc, port = start_rig_sim(built, faults=faults, summary=rs, watchdog_ms=3000, key_file=rig_key)
    try:
        cmd = [str(loop_binary(built)), "--rig", "udp", *LOCKSTEP, "--duration", repr(duration),
               "--log", str(tmp_path / "udp.csv"), "--summary", str(tmp_path / "loop.json"),
               "--rig-opt", f"port={port}", "--rig-opt", f"stats={tmp_path / 'stats.json'}"]
        for o in loop_opts:
            cmd += ["--rig-opt", o]
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    finally:
        stop_rig_sim(proc)
    loop = json.loads((tmp_path / "loop.json").read_text()) if (tmp_path / "loop.json").is_file() else None
    return p, loop, json.loads(rs.read_text()) if rs.is_file() else None


def test_a_forged_sample_is_taken_on_a_plain_link(built, tmp_path):
    """The issue's failure, kept visible: without authentication a forgery is a sample (loopback
    only, where auth=auto leaves it off)."""
    p, loop, rs = udp_run(built, tmp_path, faults=[f"forge@{ONSET}"])
    assert p.returncode == 0 and loop["safe_state"] is None and rs["faults"][0]["fired_at_command"] > 0
    q2 = load_experiment(tmp_path / "udp.csv").measurement
    assert abs(np.diff(q2)[S - 1]) > 0.9e-6  # the forged 1 um step went into the controller


def test_an_authenticated_link_refuses_the_forgery(built, tmp_path):
    key = built / "link.key"
    p, loop, rs = udp_run(built, tmp_path, faults=[f"forge@{ONSET}"], rig_key=key,
                          loop_opts=["auth=on", f"key_file={key}"])
    assert p.returncode == 3, p.stderr
    st = loop["safe_state"]
    assert st["reason"].startswith("udp: malformed sensor packet (bad signature, 112 bytes)") and st["cycle"] == S
    assert loop["outputs_at_exit"] == [0, 0] and rs["last_volts"] == [0, 0] and rs["nonzero_after_safe"] == 0
    assert json.loads((tmp_path / "stats.json").read_text())["authenticated"] is True
    assert len(load_experiment(tmp_path / "udp.csv")) == S


def test_a_plain_packet_on_an_authenticated_link_is_refused(built, tmp_path):
    key = built / "link.key"
    p, loop, _ = udp_run(built, tmp_path, faults=[f"plain@{ONSET}"], rig_key=key,
                         loop_opts=["auth=on", f"key_file={key}"])
    assert p.returncode == 3 and loop["safe_state"]["cycle"] == S
    assert loop["safe_state"]["reason"].startswith("udp: malformed sensor packet (unauthenticated, 72 bytes)")


def test_an_authenticated_lockstep_run_equals_the_plain_one(built, tmp_path):
    key = built / "link.key"
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    p, loop, rs = udp_run(built, tmp_path / "a", rig_key=key, loop_opts=["auth=on", f"key_file={key}"])
    assert p.returncode == 0 and loop["cycles"] == 500 and rs["authenticated"] is True
    assert sum(rs["rejected"].values()) == 0
    p, plain, _ = udp_run(built, tmp_path / "b")
    a, b = load_experiment(tmp_path / "a" / "udp.csv"), load_experiment(tmp_path / "b" / "udp.csv")
    np.testing.assert_array_equal(a.measurement, b.measurement)
    np.testing.assert_array_equal(a.voltage, b.voltage)


def test_the_rig_refuses_a_loop_with_another_key(built, tmp_path):
    other = tmp_path / "other.key"
    other.write_text("a5" * 32)
    other.chmod(0o600)
    p, loop, rs = udp_run(built, tmp_path, rig_key=built / "link.key",
                          loop_opts=["auth=on", f"key_file={other}", "connect_ms=300"])
    assert p.returncode == 1 and "no answer from the rig" in p.stderr and loop is None
    assert rs["rejected"]["bad signature"] >= 1 and rs["steps"] == 0 and rs["commands"] == 0


@pytest.mark.parametrize("opts, message", [
    (["host=10.1.2.3"], "udp rig: the rig at 10.1.2.3 is not on this machine: its packets must be authenticated; "
                        "set key_file=FILE"),
    (["auth=on"], "udp rig: the rig at 127.0.0.1 asks for auth=on: its packets must be authenticated; set key_file"),
    (["auth=maybe"], "udp rig: auth=maybe: expected auth=auto, on or off"),
])
def test_authentication_is_on_by_default_off_this_machine(built, opts, message):
    cmd = [str(loop_binary(built)), "--rig", "udp", "--clock", "free", "--no-rt", "--duration", "0.01"]
    for o in opts:
        cmd += ["--rig-opt", o]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    assert p.returncode == 1 and message in p.stderr, p.stderr


@pytest.mark.parametrize("mode", [0o666, 0o644, 0o640])
def test_key_files_others_may_read_are_refused(built, tmp_path, mode):
    key = tmp_path / "open.key"
    key.write_text("5a" * 32)
    key.chmod(mode)
    for args in (["--rig-opt", "auth=on", "--rig-opt", f"key_file={key}", "--rig", "udp"],
                 ["--tune-port", "47999", "--tune-key-file", str(key)]):
        p = subprocess.run([str(loop_binary(built)), "--clock", "free", "--no-rt", "--duration", "0.01", *args],
                           capture_output=True, text=True, timeout=30)
        assert p.returncode == 1, p.stderr
        assert f"the key file {key} is readable or writable by others (mode {mode:04o})" in p.stderr
        assert f"chmod 600 {key}" in p.stderr
    rs = subprocess.run([str(built / "tm_rig_sim_udp"), "--key-file", str(key)], capture_output=True, text=True)
    assert rs.returncode == 2 and "readable or writable by others" in rs.stderr


def test_tuning_stays_on_loopback_unless_allowed(built, tmp_path):
    key = built / "link.key"
    p = subprocess.run([str(built / "telemicro_rt"), "--clock", "free", "--no-rt", "--duration", "0.01",
                        "--tune-port", "47998", "--tune-key-file", str(key), "--tune-bind", "0.0.0.0"],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 1 and "tuning: --tune-bind 0.0.0.0 is not a loopback address" in p.stderr
    assert "--tune-allow-remote" in p.stderr
    p = subprocess.run([str(built / "telemicro_rt"), "--clock", "free", "--no-rt", "--duration", "0.01",
                        "--tune-port", "47998", "--tune-key-file", str(key), "--tune-bind", "0.0.0.0",
                        "--tune-allow-remote"], capture_output=True, text=True, timeout=30)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["tuning"]["port"] == 47998


@pytest.mark.parametrize("argv", [
    ["rig-sim", "DIR", "--port", "70000"],
    ["watch", "--port", "70000"],
    ["tune", "DESIGN", "--set", "Kp=1", "--port", "70000"],
    ["run", "DIR", "--tune-port", "70000"],
    ["run", "DIR", "--telemetry-port", "-1"],
])
def test_ports_outside_1_to_65535_are_refused_with_exit_2(built, argv, capsys):
    from telemicro_runtime.cli import main

    argv = [str(built) if a == "DIR" else a for a in argv]
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert re.search(r"argument --(port|tune-port|telemetry-port): '(70000|-1)': expected a port number in [01]\.\.65535",
                     capsys.readouterr().err)
