"""The real design through the whole runtime chain: gate -> generate -> build -> run.

* the gate refuses paper_table_iv.toml (delta_v fails, eq. (43)) unless forced, and a forced
  build says so in every run;
* the compiled controller_step equals telemicro_design.controller.controller_function on random
  inputs to 1e-12;
* the C loop on the sim rig reproduces telemicro_design.closed_loop.simulate over the whole 15 s
  paper scenario.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from telemicro_id.experiments import load_experiment
from telemicro_runtime.build import build, check_object_symbols
from telemicro_runtime.cli import main as cli_main
from telemicro_runtime.codegen import DesignRejected, generate
from telemicro_runtime.run import run

from test_codegen import GeneratedLib, controller_c_error

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = ROOT / "data" / "designs"
PASSING = DESIGNS / "corrected_table_iv.toml"
FAILING = DESIGNS / "paper_table_iv.toml"

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None,
                                reason="needs gcc and make")


@pytest.fixture(scope="module")
def deployed(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("deploy")
    assert cli_main(["generate", str(PASSING), "--out", str(out)]) == 0
    assert cli_main(["build", str(out)]) == 0
    return out


def test_cli_generate_json_and_bad_input(tmp_path, capsys):
    assert cli_main(["generate", str(PASSING), "--out", str(tmp_path / "j"), "--no-plant", "--json"]) == 0
    man = json.loads(capsys.readouterr().out)
    assert man["plant"] is False and "controller_step.c" in man["files"] and "plant_step.c" not in man["files"]
    build(tmp_path / "j")  # a hardware-only build: no sim rig compiled in
    p = subprocess.run([str(tmp_path / "j" / "telemicro_rt"), "--rig", "sim"], capture_output=True, text=True)
    assert p.returncode == 2 and "unknown rig 'sim'" in p.stderr
    assert cli_main(["generate", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "m")]) == 2
    assert "missing.toml" in capsys.readouterr().err
    assert cli_main(["build", str(tmp_path / "nothing")]) == 1
    assert "no Makefile/manifest.json here; run `telemicro-runtime generate" in capsys.readouterr().err


def test_gate_refuses_a_failing_design_unless_forced(tmp_path, capsys):
    with pytest.raises(DesignRejected, match=r"paper_table_iv.toml: the design fails the deployment gate "
                                             r"\(checks delta_v \(identified\), delta_v \(believed\)\); .*--force"):
        generate(FAILING, tmp_path / "refused")
    assert not (tmp_path / "refused" / "controller_step.c").exists()
    assert cli_main(["generate", str(FAILING), "--out", str(tmp_path / "cli")]) == 1
    assert "fails the deployment gate" in capsys.readouterr().err
    res = generate(FAILING, tmp_path / "forced", force=True)
    assert res.manifest["forced"] is True and res.manifest["gate"]["passed"] is False
    assert "const int tm_forced = 1;" in (tmp_path / "forced" / "tm_design.c").read_text()
    build(tmp_path / "forced")
    s = run(tmp_path / "forced", clock="free", realtime=False, duration=0.01, log=tmp_path / "forced.csv")
    assert s["forced"] is True and s["design"].endswith("paper_table_iv.toml")
    assert s["gate_failed"] == "delta_v (identified), delta_v (believed)"
    assert "WARNING: FORCED build: the design failed the deployment gate (delta_v (identified)" in s["stderr"]
    assert load_experiment(tmp_path / "forced.csv").metadata["run"]["forced"] is True
    # the forced flag is part of the design hash (a tuning update must carry it)
    from telemicro_design.design import load_design
    from telemicro_runtime.seal import design_digest
    assert s["design_sha256"] == res.manifest["design_sha256"] == design_digest(load_design(FAILING), True)[0]
    assert s["design_sha256"] != design_digest(load_design(FAILING), False)[0]
    # issue 12: flipping tm_forced to 0 in tm_design.c (and make) used to hide a --force build
    design_c = tmp_path / "forced" / "tm_design.c"
    design_c.write_text(design_c.read_text().replace("const int tm_forced = 1;", "const int tm_forced = 0;"))
    subprocess.run(["make", "-C", str(tmp_path / "forced")], capture_output=True, check=True)
    p = subprocess.run([str(tmp_path / "forced" / "telemicro_rt"), "--clock", "free", "--no-rt", "--duration", "0.01"],
                       capture_output=True, text=True)
    assert p.returncode == 2 and "integrity: generated file(s) changed since generate: tm_design.c" in p.stderr


def test_manifest_of_the_deployed_design(deployed):
    from telemicro_design.controller import CMD_NAMES, DIAG_NAMES, STATE_NAMES, controller_parameters
    from telemicro_design.design import load_design

    man = json.loads((deployed / "manifest.json").read_text())
    assert man["gate"] == {"passed": True, "failed": []} and man["forced"] is False
    assert man["state_names"] == list(STATE_NAMES) and man["diag_names"] == list(DIAG_NAMES)
    assert man["sizes"]["cmd"] == len(CMD_NAMES) and man["sample_time"] == 1e-4 and man["duration"] == 15.0
    assert man["sizes"]["par"] == len(controller_parameters(load_design(PASSING)))
    for obj in ["build/controller_step.o", "build/plant_step.o"]:
        assert check_object_symbols(deployed / obj)["mutable"] == []


def test_compiled_controller_equals_casadi_on_random_inputs(deployed):
    """Item 1: the C step and the Python CasADi function on the same random inputs and states."""
    from telemicro_design.controller import controller_function, controller_initial_state, controller_parameters
    from telemicro_design.design import load_design

    design = load_design(PASSING)
    f = controller_function()
    par0 = np.asarray(controller_parameters(design), float)
    s0 = np.asarray(controller_initial_state(design), float)
    lib = GeneratedLib(deployed / "libtelemicro_gen.so")
    assert controller_c_error(lib, f, par0, s0, seed=2010) <= 1e-12


def test_c_loop_reproduces_the_python_closed_loop_over_15_s(deployed, tmp_path):
    """Item 7: the C loop on the sim rig against closed_loop.simulate, same design, every sample."""
    from telemicro_design.closed_loop import simulate
    from telemicro_design.design import load_design

    log = tmp_path / "paper.csv"
    s = run(deployed, clock="free", realtime=False, log=log, log_diag=False)
    assert s["exit_code"] == 0 and s["cycles"] == 150000 and s["log_dropped"] == 0 and s["safe_state"] is None
    exp = load_experiment(log)
    ref = simulate(load_design(PASSING))
    assert len(exp) == len(ref.time) == 150000
    np.testing.assert_array_equal(exp.time, ref.time)
    pairs = {"theta": (exp.extra["theta"], ref.meas["theta"]), "q2": (exp.measurement, ref.meas["q2"]),
             "F1": (exp.extra["F1"], ref.meas["F1"]), "F2": (exp.force, ref.meas["F2"]),
             "T1": (exp.extra["T1"], ref.cmd["T1"]), "T2": (exp.extra["T2"], ref.cmd["T2"]),
             "v_master": (exp.extra["cmd_master_voltage"], ref.cmd["v_master"]),
             "v_slave": (exp.extra["cmd_slave_voltage"], ref.cmd["v_slave"])}
    pairs.update({n: (exp.extra[f"state_{n}"], v) for n, v in ref.controller_state.items()})
    worst = {n: float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-300)) for n, (a, b) in pairs.items()}
    assert max(worst.values()) <= 1e-9, worst
    # the runtime's own limits did not act: the applied voltages are the controller's
    np.testing.assert_array_equal(exp.voltage, exp.extra["cmd_slave_voltage"])
    assert s["saturated_cycles"] == 0
    # and the run is the paper's: the slave pushes into the wall while the master is at 60 deg
    assert ref.meas["F2"].min() < -0.1 and exp.force.min() == pytest.approx(ref.meas["F2"].min(), rel=1e-9)
