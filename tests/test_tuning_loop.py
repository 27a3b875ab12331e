"""Tuning and telemetry inside the real loop (``telemicro_rt --tune-port/--telemetry-port``).

The loop (tm_main.c) calls the hooks of tm_tuning.h (a validated update is applied at a cycle
boundary) and tm_telemetry.h (every N-th cycle's record to a loopback port).
"""
from __future__ import annotations

import json
import re
import signal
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

from test_codegen import STANDIN_PAR

# wall-clock sensitive (real-time loop, deadlines, timeouts): `make test` runs it alone after the parallel phase
pytestmark = pytest.mark.timing

KEY_HEX = "a5" * 32


@pytest.fixture(scope="module")
def wired(standin):
    out = standin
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


# ---------------------------------------------------------------------------------------------
# issue 12, item 2: tuning bound to the running design, on the real design's loop
# ---------------------------------------------------------------------------------------------
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def deployed(tmp_path_factory):
    """corrected_table_iv.toml with a tuning key, generated (gate, admissible box, storage
    function) and built."""
    from telemicro_design.design import load_design, save_design
    from telemicro_runtime.codegen import generate

    d = tmp_path_factory.mktemp("deployed")
    (d / "tuning.key").write_text(KEY_HEX + "\n")
    (d / "tuning.key").chmod(0o600)
    base = load_design(ROOT / "data" / "designs" / "corrected_table_iv.toml")
    path = save_design(base.replace(runtime={"tuning_key_file": "tuning.key"}), d / "design.toml")
    other = save_design(load_design(path).replace(sample_time=5e-5), d / "other.toml")
    generate(path, d / "gen")
    build(d / "gen")
    return {"dir": d / "gen", "path": path, "other": other, "key": d / "tuning.key"}


def test_tuning_is_bound_to_the_running_design_its_box_and_its_energy(deployed, tmp_path):
    """The issue's failures, each refused now: an update computed from another design (Ts 5e-5)
    replaced Ts; delta_v = 5, a 1000 V limit and Kp = 1e300 were applied with the key; a
    flywheel mass 1 -> 2 put 40 J into the flywheels; changes were not recorded."""
    from telemicro_design.controller import PARAMETER_NAMES, controller_parameters
    from telemicro_design.design import load_design
    from telemicro_runtime import tuning as tn
    from telemicro_runtime.seal import design_digest

    design = load_design(deployed["path"])
    par0 = [float(v) for v in controller_parameters(design)]
    idx = {n: i for i, n in enumerate(PARAMETER_NAMES)}
    port, key = free_port(), bytes.fromhex(KEY_HEX)
    out = {}

    def raw(cl, changes, sha):
        par = list(par0)
        for n, v in changes.items():
            par[idx[n]] = v
        return cl._exchange(tn.encode_update(par, session=cl.session(), seq=time.time_ns(), key=key,
                                             design_sha256=sha), None)

    def tuner():
        time.sleep(0.3)
        try:
            with pytest.raises(tn.TuningError, match=r"runs design [0-9a-f]{16}\.\.\., not .*other\.toml"):
                tn.tune(deployed["other"], {"Kp": 5e6}, port=port)
            with TuningClient(port, key, timeout=2.0) as cl:
                cl.session()
                sha = bytes.fromhex(cl.loop_design)
                assert cl.loop_design == design_digest(design, False)[0]
                other = [float(v) for v in controller_parameters(load_design(deployed["other"]))]
                out["other"] = cl._exchange(tn.encode_update(other, session=cl.session(), seq=time.time_ns(), key=key,
                                                             design_sha256=bytes.fromhex(design_digest(
                                                                 load_design(deployed["other"]), False)[0])), None)
                out["Ts"] = raw(cl, {"Ts": 5e-5}, sha)
                out["delta_v"] = raw(cl, {"delta_v": 5.0}, sha)
                out["v_slave_max"] = raw(cl, {"v_slave_max": 1000.0}, sha)
                out["Kp_huge"] = raw(cl, {"Kp": 1e300}, sha)
            with pytest.raises(tn.TuningError, match=r"the loop refused the update: rejected \(adds energy\)") as exc:
                tn.tune(deployed["path"], {"L1.M_f": 2.0}, port=port)
            out["flywheel"] = str(exc.value)
            with pytest.raises(tn.TuningRejected, match=r"fails the deployment gate \(checks sampled_stability"):
                tn.tune(deployed["path"], {"Kp": 1e300}, port=port)  # the gate itself refuses it now
            out["applied"] = tn.tune(deployed["path"], {"Kp": 4.5e6}, port=port)
        except BaseException as e:  # reported by the test thread
            out["error"] = e

    cmd = run_command(deployed["dir"], duration=60.0, log=tmp_path / "tuned.csv", summary=tmp_path / "s.json",
                      log_diag=False,  # a lighter log: its writer shares the machine with the tuner's gate
                      # 52 s of log ring (default 6.5 s): on a loaded machine the writer fell 6.5 s
                      # behind in 19 s and dropped rows (the log then had irregular time)
                      ring=2 ** 19,
                      limits={"missed_periods_max": 10000})  # not a real-time machine: see test_timing.py
    cmd += ["--tune-port", str(port), "--tune-key-file", str(deployed["key"])]
    loop = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    th = threading.Thread(target=tuner)
    th.start()
    th.join(timeout=120)
    loop.send_signal(signal.SIGINT)  # the tuner is done: stop the loop at a cycle boundary
    _, err = loop.communicate(timeout=30)
    if "error" in out:
        raise out["error"]
    assert loop.returncode == 0, err
    assert out["other"]["reason"] == "other design"
    assert out["Ts"]["reason"] == "outside box" and "Ts = 5e-05: Ts is not tunable online" in out["Ts"]["text"]
    assert out["delta_v"]["reason"] == "outside box"
    assert re.search(r"delta_v = 5 is outside its admissible box \[0\.16\d*, 0\.82\]", out["delta_v"]["text"])
    assert "v_slave_max = 1000: v_slave_max is not tunable online (fixed at 150" in out["v_slave_max"]["text"]
    assert re.search(r"Kp = 1e\+300 is outside its admissible box \[4000000, 25000000\]", out["Kp_huge"]["text"])
    m = re.search(r"it would add ([\d.]+) J to the controller at its current state \(flywheels \+([\d.]+) J",
                  out["flywheel"])
    # 0.5 * (2 - 1) * 9^2 = 40.5 J at L1's initial speed (the scenario does not drain L1)
    assert m and float(m.group(2)) == pytest.approx(40.5, abs=0.5), out["flywheel"]
    c = out["applied"].applied_cycle
    s = json.loads((tmp_path / "s.json").read_text())
    t = s["tuning"]
    assert t["applied"] == 1 and t["rejected"]["other design"] == 1 and t["rejected"]["outside box"] == 4
    assert t["rejected"]["adds energy"] == 1
    assert t["changes"] == [{"cycle": c, "seq": out["applied"].reply["seq"], "name": "Kp", "old": 5e6, "new": 4.5e6,
                             "energy_J": t["changes"][0]["energy_J"]}]
    assert t["changes"][0]["energy_J"] <= 0.0  # a softer spring gives energy back
    log = load_experiment(tmp_path / "tuned.csv")
    kp = log.extra["par_Kp"]
    assert np.all(kp[:c] == 5e6) and np.all(kp[c:] == 4.5e6) and log.extra["par_M_f_L1"].max() == 1.0
    assert "par_Ts" not in log.extra and "par_v_slave_max" not in log.extra  # not tunable: no column
    assert log.metadata["run"]["tuning"]["changes"] == t["changes"]  # the sidecar has them too
