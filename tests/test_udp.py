"""The ``udp`` rig against ``telemicro-runtime rig-sim``: two processes on loopback.

The loop is the runtime's ``telemicro_rt`` with the hardware backends linked in
(:func:`telemicro_runtime.rigsim.build_rigs`), on the stand-in controller and plant of
tests/test_codegen.py (test doubles of the design's functions, built from telemicro_id.models).
Runs are lock-step (``--clock free`` with a generous ``wait_us``), so every number below is
deterministic: the cycle a fault is latched at, the reason, the outputs, the log.
"""
from __future__ import annotations

import json
import re
import socket
import struct
import subprocess
import time
import zlib

import numpy as np
import pytest

from telemicro_id.experiments import load_experiment
from telemicro_runtime.rigsim import RigSimError, loop_binary, start_rig_sim, stop_rig_sim
from telemicro_runtime.run import run

from test_codegen import TS

# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = pytest.mark.timing

ONSET = 0.05                    # fault time [s] in the plant's clock
S = round(ONSET / TS)           # the cycle that reads the first faulty sample
LOCKSTEP = ["wait_us=100000"]   # a 100 ms answer budget: lock-step, also on a loaded machine


@pytest.fixture(scope="module")
def built(standin):
    return standin


def udp_run(built, tmp_path, faults=(), rig_opts=(), duration=0.1, clock="free", loop_args=()):
    """One loop run on the udp rig against a fresh rig-sim: (loop summary, rig-sim summary, log)."""
    rs_path = tmp_path / "rigsim.json"
    proc, port = start_rig_sim(built, faults=faults, summary=rs_path, watchdog_ms=5000)
    try:
        cmd = [str(loop_binary(built)), "--rig", "udp", "--clock", clock, "--duration", repr(duration),
               "--log", str(tmp_path / "udp.csv"), "--summary", str(tmp_path / "loop.json"),
               "--rig-opt", f"port={port}", "--rig-opt", f"stats={tmp_path / 'stats.json'}"]
        if clock == "free":
            cmd.append("--no-rt")
        for o in list(rig_opts):
            cmd += ["--rig-opt", o]
        cmd += list(loop_args)
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    finally:
        assert stop_rig_sim(proc) == 0  # it exits on the loop's BYE, not on its watchdog
    loop = json.loads((tmp_path / "loop.json").read_text())
    loop["exit_code"], loop["stderr"] = p.returncode, p.stderr
    loop["udp"] = json.loads((tmp_path / "stats.json").read_text())
    return loop, json.loads(rs_path.read_text()), load_experiment(tmp_path / "udp.csv")


def test_lockstep_udp_run_reproduces_the_sim_run_exactly(built, tmp_path):
    """Same generated plant, same order of operations, doubles sent bit for bit: the two-process
    chain and the in-process sim rig write the same log."""
    loop, rs, exp = udp_run(built, tmp_path, rig_opts=LOCKSTEP, duration=0.3)
    assert loop["exit_code"] == 0 and loop["safe_state"] is None and loop["cycles"] == 3000
    assert rs["steps"] == 3000 and rs["exit_reason"] == "bye" and rs["last_volts"] == [0, 0]
    assert sum(rs["rejected"].values()) == 0 and rs["replayed"] == 0 and rs["foreign"] == 0
    assert loop["udp"]["fresh"] == 3001 and loop["udp"]["silent_reads"] == 0  # 3000 reads + the hello
    sim = run(built, clock="free", realtime=False, duration=0.3, log=tmp_path / "sim.csv")
    ref = load_experiment(tmp_path / "sim.csv")
    for col in ("theta", "F1", "master_voltage", "T1", "state_x_fly"):
        np.testing.assert_array_equal(exp.extra[col], ref.extra[col])
    np.testing.assert_array_equal(exp.measurement, ref.measurement)
    np.testing.assert_array_equal(exp.voltage, ref.voltage)
    assert np.abs(ref.voltage).max() > 1.0  # the comparison is about a moving rig


# kind, rig options, reason, cycles from S to the latch (docs/rig_protocol.md, "Fault reactions")
FAULT_CASES = [
    ("checksum", [], r"^udp: malformed sensor packet \(bad checksum, 72 bytes\)", {0}),
    ("version", [], r"^udp: malformed sensor packet \(wrong version, 72 bytes\)", {0}),
    ("short", [], r"^udp: malformed sensor packet \(short, 40 bytes\)", {0}),
    ("duplicate", [], r"^udp: duplicated sensor packet: seq \d+ was received already", {0, 1}),
    ("reorder", [], r"^udp: reordered sensor packet: seq \d+ arrived after seq \d+", {1, 2}),
    ("lost", [], r"^udp: lost 1 sensor packet\(s\): seq (\d+)\.\.\1 never arrived", {2}),
    ("late:2", [], r"^udp: late sensor packet: seq \d+ answers command \d+, 2 commands behind \(limit late=1\)", {2}),
    ("silence", [], r"^udp: silence: no sensor packet for 3 periods", {2}),
    ("silence", ["silence=5", "--set", "stale_cycles=10"], r"^udp: silence: no sensor packet for 5 periods", {4}),
    # the loop's own staleness check (stale_cycles = 3 by default) fires first when silence > 3
    ("silence", ["silence=5"], r"^sensors not updated for 3 cycles", {2}),
    ("stuck", ["stuck=50"], r"^udp: sensors stuck: all values unchanged for 50 packets", {50}),
    ("nan:F1", [], r"^sensor F1 is not finite \(nan\)", {0}),
    ("range", [], r"^sensor q2 = 1e\+06 out of range \[-0\.0002, 0\.0002\]", {0}),
]


@pytest.mark.parametrize("kind, opts, reason, reaction", FAULT_CASES,
                         ids=[f"{c[0]}{'-' + '-'.join(c[1]) if c[1] else ''}" for c in FAULT_CASES])
def test_fault_is_latched_with_reason_zero_outputs_and_complete_log(built, tmp_path, kind, opts, reason, reaction):
    name, _, arg = kind.partition(":")
    spec = f"{name}@{ONSET}" + (f":{arg}" if arg else "")
    loop_args = opts[opts.index("--set"):] if "--set" in opts else []
    opts = opts[:len(opts) - len(loop_args)]
    loop, rs, exp = udp_run(built, tmp_path, faults=[spec], rig_opts=LOCKSTEP + opts, loop_args=loop_args)
    safe = loop["safe_state"]
    assert loop["exit_code"] == 3 and safe is not None, loop["stderr"]
    assert re.search(reason, safe["reason"]), safe["reason"]
    assert safe["cycle"] - S in reaction
    # the rig saw the fault fire, then only 0 V: the SAFE command, never a non-zero one after it
    assert rs["faults"][0]["fired_at_command"] > 0 and rs["first_safe_after_fault"] > rs["first_fault_command"]
    assert rs["nonzero_after_safe"] == 0 and rs["last_volts"] == [0, 0] and loop["outputs_at_exit"] == [0, 0]
    # the faulting cycle computes nothing: exactly one plant step per cycle before it
    assert rs["steps"] == safe["cycle"]
    # complete log up to the fault: every cycle 0..cycle-1, in order (the faulting cycle is in
    # safe_state, not in the log: its values are invalid)
    assert loop["log_dropped"] == 0 and loop["log_rows"] == len(exp) == safe["cycle"]
    np.testing.assert_allclose(exp.time, np.arange(safe["cycle"]) * TS, rtol=0, atol=1e-12)
    assert np.abs(exp.voltage).max() > 1.0
    assert loop["udp"]["fault"] == safe["reason"] or not safe["reason"].startswith("udp")


def test_no_rig_listening_fails_at_open_with_the_fix(built, tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    p = subprocess.run([str(loop_binary(built)), "--rig", "udp", "--clock", "free", "--no-rt", "--duration", "0.01",
                        "--rig-opt", f"port={port}", "--rig-opt", "connect_ms=200"],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 1
    assert f"no answer from the rig at 127.0.0.1:{port} within 200 ms: start it first" in p.stderr
    assert "telemicro-runtime rig-sim DIR" in p.stderr


@pytest.mark.parametrize("opt, message", [
    ("silence=0", r"udp rig: silence=0: expected an integer in \[1, 1000000\]"),
    ("host=localhost", r"udp rig: host=localhost: expected a numeric IPv4 address"),
    ("speed=3", r"udp rig: unknown option 'speed=3': the udp rig takes host, port"),
])
def test_bad_udp_options_are_named(built, opt, message):
    p = subprocess.run([str(loop_binary(built)), "--rig", "udp", "--no-rt", "--rig-opt", opt],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 1 and re.search(message, p.stderr), p.stderr


def test_unknown_fault_is_refused(built):
    with pytest.raises(RigSimError, match=r"--fault jitter@1.0: expected KIND@TIME\[:ARG\] with KIND one of silence"):
        start_rig_sim(built, faults=["jitter@1.0"])
    p = subprocess.run([str(built / "tm_rig_sim_udp"), "--fault", "nan@0.1:F9"], capture_output=True, text=True)
    assert p.returncode == 2 and "unknown channel 'F9'" in p.stderr


def command(seq, flags=0, volts=(0.0, 0.0), version=1, ack=0):
    """A command packet, encoded here independently of the C (docs/rig_protocol.md)."""
    body = b"TMRP" + struct.pack("<BBHQQQ4dI", version, 2, flags, seq, 0, ack, *volts, 0.0, 0.0, 0)
    return body + struct.pack("<I", zlib.crc32(body))


def test_rig_sim_applies_only_fresh_well_formed_commands_from_its_peer(built, tmp_path):
    rs_path = tmp_path / "rs.json"
    proc, port = start_rig_sim(built, summary=rs_path, watchdog_ms=3000)
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as me, \
                socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as other:
            me.settimeout(2.0)
            me.sendto(command(1, flags=3), ("127.0.0.1", port))      # HELLO|SAFE: the peer is fixed
            reply = me.recv(200)
            assert len(reply) == 72 and reply[:4] == b"TMRP" and reply[5] == 1
            assert struct.unpack_from("<I", reply, 68)[0] == zlib.crc32(reply[:68])
            assert struct.unpack_from("<Q", reply, 24)[0] == 1         # ack = the hello's seq
            me.sendto(command(2, volts=(1.0, 2.0)), ("127.0.0.1", port))
            me.recv(200)
            me.sendto(command(2, volts=(5.0, 5.0)), ("127.0.0.1", port))   # replayed seq
            me.sendto(command(3, volts=(5.0, 5.0), version=7), ("127.0.0.1", port))
            bad = bytearray(command(4, volts=(5.0, 5.0)))
            bad[40] ^= 0xFF
            me.sendto(bytes(bad), ("127.0.0.1", port))
            me.sendto(command(5)[:30], ("127.0.0.1", port))
            me.sendto(command(6) + b"x", ("127.0.0.1", port))
            other.sendto(command(7, volts=(9.0, 9.0)), ("127.0.0.1", port))   # not the peer
            me.sendto(command(8, flags=5), ("127.0.0.1", port))                 # SAFE|BYE
    finally:
        assert stop_rig_sim(proc) == 0
    rs = json.loads(rs_path.read_text())
    assert rs["steps"] == 1 and rs["replayed"] == 1 and rs["foreign"] == 1
    assert rs["rejected"] == {"short": 1, "oversized": 1, "bad magic": 0, "wrong version": 1, "bad checksum": 1,
                              "unauthenticated": 0, "bad signature": 0,
                              "wrong type": 0, "undefined flags": 0, "reserved not zero": 0}
    assert rs["last_volts"] == [0, 0] and rs["exit_reason"] == "bye"


def test_comedi_rig_without_a_board_fails_at_open_with_a_clear_message(built):
    """The loop built by the generated Makefile lists the comedi rig; without a board (and with
    or without comedilib) `--rig comedi` exits 1 with the reason, never a crash."""
    exe = loop_binary(built)
    rigs = subprocess.run([str(exe), "--list-rigs"], capture_output=True, text=True).stdout
    assert [line.split("\t")[0] for line in rigs.splitlines()] == ["sim", "udp", "comedi"]
    p = subprocess.run([str(exe), "--rig", "comedi", "--no-rt", "--duration", "0.01", "--rig-opt", "device=/dev/comedi7",
                        "--rig-opt", "enc.theta=2/0/2000", "--rig-opt", "ai.q2=0/0/0/diff/1e-5",
                        "--rig-opt", "ai.F1=0/1/0/diff", "--rig-opt", "ai.F2=0/2/0/diff",
                        "--rig-opt", "ao.master=1/0/0/ground", "--rig-opt", "ao.slave=1/1/0/ground/15"],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode == 1
    assert ("comedi rig: cannot open /dev/comedi7: " in p.stderr
            or "comedi rig: this program was built without comedilib: install it" in p.stderr), p.stderr


def test_rig_sim_command_line_serves_one_run_then_exits(built, tmp_path):
    """`telemicro-runtime rig-sim DIR --port P` (rigsim.main) serves a loop and exits 0 on its BYE."""
    import threading

    from telemicro_runtime import rigsim

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc = {}
    th = threading.Thread(target=lambda: rc.setdefault("rc", rigsim.main(
        [str(built), "--port", str(port), "--watchdog-ms", "5000", "--summary", str(tmp_path / "rs.json")])))
    th.start()
    p = subprocess.run([str(loop_binary(built)), "--rig", "udp", "--clock", "free", "--no-rt", "--duration", "0.05",
                        "--rig-opt", f"port={port}", "--rig-opt", "wait_us=100000", "--summary",
                        str(tmp_path / "loop.json")], capture_output=True, text=True, timeout=30)
    th.join(timeout=30)
    assert p.returncode == 0 and rc["rc"] == 0
    assert json.loads((tmp_path / "rs.json").read_text())["steps"] == 500
    assert rigsim.main([str(tmp_path / "nowhere")]) == 1


def test_rig_process_killed_mid_run_latches_the_safe_state(built, tmp_path):
    proc, port = start_rig_sim(built, watchdog_ms=5000)
    try:
        loop = subprocess.Popen([str(loop_binary(built)), "--rig", "udp", "--duration", "30", "--no-rt",
                                 "--rig-opt", f"port={port}", "--rig-opt", "wait_us=2000",
                                 "--set", "missed_periods_max=1000",  # about the rig, not timing (test_timing.py)
                                 "--summary", str(tmp_path / "loop.json")],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(0.3)
        proc.kill()
        out, err = loop.communicate(timeout=30)
    finally:
        stop_rig_sim(proc)
    s = json.loads((tmp_path / "loop.json").read_text())
    # the whole summary and stderr in the message: it failed once in ~130 runs at load 10-15 (session 10)
    assert loop.returncode == 3 and s["cycles"] > 100 and s["outputs_at_exit"] == [0, 0], (loop.returncode, s, err)
    assert re.match(r"udp: (rig at 127\.0\.0\.1:\d+ unreachable \(connection refused\)|silence: no sensor packet)",
                    s["safe_state"]["reason"]), s["safe_state"]
