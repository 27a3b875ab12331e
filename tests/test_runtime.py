"""The C loop on the sim rig: summary, lossless log, safety chain, signals, launcher.

Runs on the stand-in controller of tests/test_codegen.py (a test double) and the stand-in
plant built from telemicro_id.models; tests/test_runtime_design.py runs the real design.
"""
from __future__ import annotations

import json
import re
import signal
import subprocess
import time

import numpy as np
import pytest

from telemicro_id.experiments import load_experiment
from telemicro_runtime.build import build
from telemicro_runtime.codegen import generate_sources
from telemicro_runtime.run import EXIT_SAFE_STATE, IntegrityError, RunError, run, run_command

from test_codegen import (STANDIN_PAR, STANDIN_STATE0, TS, python_closed_loop,
                          standin_controller, standin_plant)

# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = [pytest.mark.timing, pytest.mark.usefixtures("built")]


@pytest.fixture(scope="module")
def built(standin):
    return standin


def free_run(built, tmp_path, **kw):
    kw.setdefault("duration", 0.05)
    return run(built, clock="free", realtime=False, log=tmp_path / "run.csv", **kw)


def test_realtime_run_summary_and_lossless_log(built, tmp_path):
    """A 1.5 s run at 10 kHz: every executed cycle is in the log, none dropped, and the log is
    an experiment telemicro-id loads."""
    # this machine is not real-time (millisecond stalls happen): the timing bound is raised to
    # 100 ms here, the 10-period default is tested in test_timing.py
    s = run(built, duration=1.5, log=tmp_path / "rt.csv", limits={"missed_periods_max": 1000})
    assert s["exit_code"] == 0 and s["stop_reason"] == "duration" and s["safe_state"] is None
    assert s["periods"] == 15000
    assert s["cycles"] + s["missed_deadlines"] == 15000
    assert s["log_dropped"] == 0 and s["log_rows"] == s["cycles"]
    lat, comp = s["latency_us"], s["compute_us"]
    assert 0 <= lat["p50"] <= lat["p99"] <= lat["p999"] <= lat["max"] + 0.1
    assert 0 < comp["p50"] <= comp["p99"] <= comp["max"] + 0.1
    rt = s["realtime"]
    assert rt["requested"] is True and rt["sched_policy"] in ("SCHED_FIFO", "SCHED_OTHER")
    assert (rt["sched_policy"] == "SCHED_FIFO") == (rt["sched_error"] is None)
    assert isinstance(rt["memory_locked"], bool) and isinstance(rt["kernel_realtime"], bool)
    assert s["outputs_at_exit"] == [0, 0] and s["forced"] is False
    exp = load_experiment(tmp_path / "rt.csv")
    assert exp.kind == "slave_response" and exp.sample_time == TS and len(exp) == s["cycles"]
    assert {"theta", "F1", "master_voltage", "T1", "state_x_fly", "diag_power", "latency_us"} <= set(exp.extra)
    assert exp.metadata["run"]["cycles"] == s["cycles"]
    # `period` counts deadlines: it advances by 1 per cycle, by more across skipped periods
    gaps = np.diff(exp.extra["period"])
    assert gaps.min() >= 1 and int(gaps.sum() - gaps.size) <= s["missed_deadlines"]


def test_free_run_reproduces_the_python_loop(built, tmp_path):
    """Same functions, same order of operations: the C loop and the Python loop agree."""
    n = 3000
    s = free_run(built, tmp_path, duration=n * TS)
    assert s["cycles"] == n and s["log_dropped"] == 0 and s["latency_us"] is None
    exp = load_experiment(tmp_path / "run.csv")
    ref = python_closed_loop(standin_controller(), standin_plant(), n, np.zeros(5), STANDIN_STATE0, STANDIN_PAR)
    sat = exp.extra["saturated"] != 0
    assert not sat.any()  # the stand-in stays inside the limits here: no saturation to model
    np.testing.assert_allclose(exp.extra["theta"], ref["meas"][:, 0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(exp.measurement, ref["meas"][:, 1], rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(exp.voltage, ref["cmd"][:, 3], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(exp.extra["state_e_int"], ref["state"][:, 2], rtol=1e-10, atol=1e-20)


@pytest.mark.parametrize("spec, cycle, reason", [
    ("nan@120:F1", 120, r"sensor F1 is not finite \(nan\)"),
    ("range@80:q2", 80, r"sensor q2 = \S+ out of range \[-0.0002, 0.0002\]"),
    ("stale@50", 52, r"sensors not updated for 3 cycles \(sequence 50\)"),
])
def test_sensor_faults_latch_the_safe_state(built, tmp_path, spec, cycle, reason):
    s = free_run(built, tmp_path, rig_options=[f"inject={spec}"])
    assert s["exit_code"] == EXIT_SAFE_STATE and s["stop_reason"] == "safe_state"
    st = s["safe_state"]
    assert st["cycle"] == cycle and st["time"] == pytest.approx(cycle * TS, abs=1e-15)
    assert re.fullmatch(reason, st["reason"]), st["reason"]
    assert s["outputs_at_exit"] == [0, 0]
    # the log holds every cycle before the fault (the faulting one is in the reason) and loads
    exp = load_experiment(tmp_path / "run.csv")
    assert len(exp) == cycle == s["log_rows"] == s["cycles"] and s["log_dropped"] == 0
    assert exp.time[-1] == pytest.approx((cycle - 1) * TS) and exp.voltage.any()
    assert exp.metadata["run"]["safe_state"]["reason"] == st["reason"]


def test_stale_threshold_is_configurable(built, tmp_path):
    s = free_run(built, tmp_path, rig_options=["inject=stale@50"], limits={"stale_cycles": 10})
    assert s["safe_state"]["cycle"] == 59
    assert s["safe_state"]["reason"] == "sensors not updated for 10 cycles (sequence 50)"


def test_saturation_clamps_and_counts(built, tmp_path):
    s = free_run(built, tmp_path, duration=0.2, limits={"slave_voltage_max": 2.0, "slave_voltage_min": -1.0})
    assert s["exit_code"] == 0 and s["safe_state"] is None
    exp = load_experiment(tmp_path / "run.csv")
    cmd = exp.extra["cmd_slave_voltage"]
    assert exp.voltage.max() == 2.0 and exp.voltage.min() >= -1.0
    clamped = (cmd > 2.0) | (cmd < -1.0)
    assert clamped.sum() > 100
    np.testing.assert_array_equal(exp.voltage[~clamped], cmd[~clamped])
    np.testing.assert_array_equal((exp.extra["saturated"].astype(int) & 2) != 0, clamped)
    assert s["saturated"]["slave_voltage"] == clamped.sum() == s["saturated_cycles"]
    assert s["limits"]["slave_voltage_max"] == 2.0


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_at_a_cycle_boundary_with_zero_outputs_and_a_flushed_log(built, tmp_path, sig):
    log, summ = tmp_path / "sig.csv", tmp_path / "summary.json"
    cmd = run_command(built, duration=60.0, log=log, summary=summ, realtime=False, limits={"missed_periods_max": 1000})
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    for _ in range(200):  # wait until the loop logs (the drain thread writes every 2 ms)
        if log.is_file() and log.stat().st_size > 200_000:
            break
        time.sleep(0.02)
    proc.send_signal(sig)
    proc.communicate(timeout=20)
    assert proc.returncode == 0
    s = json.loads(summ.read_text())
    assert s["stop_reason"] == sig.name and s["safe_state"] is None
    assert s["outputs_at_exit"] == [0, 0]
    assert 0 < s["cycles"] < 600000 and s["log_rows"] == s["cycles"] and s["log_dropped"] == 0
    assert not list(tmp_path.glob("*.tmp"))
    exp = load_experiment(log)
    assert len(exp) == s["cycles"]


def test_bad_command_lines_are_refused(built, tmp_path):
    exe = str(built / "telemicro_rt")
    for args, msg in [
        (["--rig", "nosuchrig"], "unknown rig 'nosuchrig'; compiled-in rigs: sim"),
        (["--set", "q3_max=1"], "--set q3_max=1: expected KEY=NUMBER"),
        (["--duration", "-1"], "--duration -1: expected a finite number of seconds in [0.0001, 1e+06]"),
        (["--rig-opt", "inject=boom@3"], "sim rig: unknown fault 'boom' in inject=boom@3"),
        (["--log", str(tmp_path / "no" / "dir" / "x.csv")], "log: cannot write"),
        (["--log", str(tmp_path / "a.csv"), "--summary", str(tmp_path / "a.json")], "is the log's sidecar"),
    ]:
        p = subprocess.run([exe, "--clock", "free", "--no-rt", "--duration", "0.01", *args],
                           capture_output=True, text=True)
        assert p.returncode in (1, 2) and msg in p.stderr, (args, p.stderr)
    with pytest.raises(RunError, match="unknown rig 'nosuchrig'"):
        run(built, rig="nosuchrig", duration=0.01, realtime=False)
    with pytest.raises(IntegrityError, match=r"manifest.json: missing; run `telemicro-runtime generate"):
        run(tmp_path, duration=0.01)
    (built / "telemicro_rt").rename(tmp_path / "moved_rt")
    try:
        with pytest.raises(RunError, match=r"not built; run `telemicro-runtime build"):
            run(built, duration=0.01)
    finally:
        (tmp_path / "moved_rt").rename(built / "telemicro_rt")


@pytest.mark.parametrize("args, msg", [
    # issue 12: each of these used to run (a check turned off, INT_MIN, 0 cycles, port 4464)
    (["--set", "q2_max=nan"], "--set q2_max=nan: q2_max must be a finite number"),
    (["--set", "q2_min=-inf"], "--set q2_min=-inf: q2_min must be a finite number"),
    (["--set", "stale_cycles=1e30"], "--set stale_cycles=1e30: stale_cycles must be an integer in [1, 10000]"),
    (["--set", "stale_cycles=2.5"], "--set stale_cycles=2.5: stale_cycles must be an integer in [1, 10000]"),
    (["--set", "missed_periods_max=0"], "missed_periods_max must be an integer in [1, 10000]"),
    (["--duration", "inf"], "--duration inf: expected a finite number of seconds"),
    (["--duration", "nan"], "--duration nan: expected a finite number of seconds"),
    (["--duration", "1e-5"], "--duration 1e-5: expected a finite number of seconds in [0.0001, 1e+06] (at least one"),
    (["--duration", "2e6"], "--duration 2e6: expected a finite number of seconds in [0.0001, 1e+06]"),
    (["--tune-port", "70000"], "--tune-port 70000: expected a port number in 1..65535"),
    (["--telemetry-port", "0"], "--telemetry-port 0: expected a port number in 1..65535"),
    (["--telemetry-decimation", "10x"], "--telemetry-decimation 10x: expected an integer in 1..1000000"),
    (["--priority", "100"], "--priority 100: expected 1..99"),
    (["--ring", "1e9"], "--ring 1e9: expected 16..16777216 records"),
    (["--set", "q2_max=1"], "limit q2 range [-0.0002, 1] m is wider than the design's [-0.0002, 0.0002]: --set may "
                            "only narrow it"),
    (["--set", "q2_min=1e-4", "--set", "q2_max=-1e-4"], "limit q2_min = 0.0001 m must be below q2_max = -0.0001 m"),
    (["--duration"], "--duration needs a value"),
    (["--bogus"], "unknown option '--bogus'"),
    (["extra"], "unexpected argument 'extra'"),
])
def test_bad_numbers_are_refused_before_anything_starts(built, tmp_path, args, msg):
    """Every number of the command line is validated where it is read: exit 2, the option, the
    value and what is expected; no log is started."""
    log = tmp_path / "never.csv"
    p = subprocess.run([str(built / "telemicro_rt"), "--clock", "free", "--no-rt", "--log", str(log), *args],
                       capture_output=True, text=True)
    assert p.returncode == 2 and msg in p.stderr, (args, p.stderr)
    assert p.stderr.count("\n") == 1 and not log.exists() and not log.with_suffix(".json").exists()


def test_overrides_and_limits_are_in_the_summary_as_valid_json(built, tmp_path):
    s = free_run(built, tmp_path, limits={"q2_max": 1e-4, "stale_cycles": 7})
    assert s["limits"]["q2_max"] == 1e-4 and s["limits"]["stale_cycles"] == 7
    assert s["limits"]["missed_periods_max"] == 10
    assert {"key": "q2_max", "design": 2e-4, "value": 1e-4} in s["limits_set"]
    assert {"key": "stale_cycles", "design": 3, "value": 7} in s["limits_set"]
    # the launcher parses strictly: NaN/Infinity would not be JSON (run() refuses them)
    assert s["duration"] == 0.05 and s["latency_us"] is None


def test_non_finite_controller_output_latches_the_safe_state(tmp_path):
    """TEST DOUBLE controller whose slave command becomes NaN once theta passes 0.3 rad."""
    import casadi as ca

    base = standin_controller()
    meas, state, par = ca.SX.sym("meas", 4), ca.SX.sym("state", 4), ca.SX.sym("par", 6)
    cmd, s_next, diag = base(meas, state, par)
    cmd = ca.vertcat(cmd[0:3], cmd[3] + ca.sqrt(0.3 - meas[0]))
    bad = ca.Function("controller_step", [meas, state, par], [cmd, s_next, diag],
                      ["meas", "state", "par"], ["cmd", "state_next", "diag"])
    out = tmp_path / "nan"
    generate_sources(out, bad, parameters=STANDIN_PAR, initial_state=STANDIN_STATE0, sample_time=TS,
                     plant=standin_plant(), plant_initial_state=np.zeros(5), duration=1.0)
    build(out)
    s = run(out, clock="free", realtime=False, log=tmp_path / "nan.csv")
    assert s["exit_code"] == EXIT_SAFE_STATE and s["outputs_at_exit"] == [0, 0]
    assert re.fullmatch(r"controller cmd\[3\] is not finite \(-?nan\)", s["safe_state"]["reason"])
    exp = load_experiment(tmp_path / "nan.csv")
    k = s["safe_state"]["cycle"]
    assert len(exp) == k > 100 and exp.extra["theta"].max() <= 0.3
    # the faulting cycle read theta > 0.3: the plant moved on from the last logged state
    assert exp.extra["theta"][-1] > 0.29


def test_cli_run_json_and_exit_status(built, tmp_path, capsys):
    from telemicro_runtime.cli import main

    code = main(["run", str(built), "--clock", "free", "--no-rt", "--duration", "0.05", "--inject", "nan@10:theta",
                 "--log", str(tmp_path / "cli.csv"), "--json"])
    assert code == EXIT_SAFE_STATE
    s = json.loads(capsys.readouterr().out)
    assert s["safe_state"]["cycle"] == 10 and s["safe_state"]["reason"] == "sensor theta is not finite (nan)"
    assert main(["run", str(built), "--clock", "free", "--no-rt", "--duration", "0.05", "--set", "q2_max"]) == 2
    assert "--set q2_max: expected KEY=NUMBER" in capsys.readouterr().err
    assert main(["run", str(built), "--clock", "free", "--no-rt", "--duration", "0.02"]) == 0
    out = capsys.readouterr().out
    assert "[run] 200 cycles at 10000 Hz on the sim rig (free clock), missed deadlines 0, log dropped 0" in out


def test_a_late_cycle_skips_the_missed_periods_instead_of_bursting(built, tmp_path):
    """The rig stalls 2 ms (20 periods) in cycle 200: those deadlines are skipped and counted,
    the loop does not run 20 cycles back to back to catch up."""
    s = run(built, duration=0.1, log=tmp_path / "stall.csv", realtime=False, rig_options=["inject=stall@200:2000"],
            limits={"missed_periods_max": 1000})  # above the stall: this test is about skipping (test_timing.py)
    assert s["exit_code"] == 0 and s["cycles"] + s["missed_deadlines"] == 1000
    assert s["missed_deadlines"] >= 19
    period = load_experiment(tmp_path / "stall.csv").extra["period"]
    assert np.all(np.diff(period) >= 1)
    assert period[201] - period[200] >= 20        # the next cycle runs at the next future deadline
    assert len(period) == s["cycles"] and period[-1] <= 999
