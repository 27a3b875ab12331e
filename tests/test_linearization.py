"""Models out: the identified master and slave as python-control state spaces, the MATLAB export,
and the design's sampled loop linearised for frequency-domain study."""
import json
import subprocess
import sys

import control
import numpy as np
import pytest
from scipy.io import loadmat

from telemicro_id import linearize, paper_parameters
from telemicro_id.models import master_model, slave_model


def test_master_is_its_transfer_function_2():
    p = paper_parameters("master")
    G = linearize(p)
    s = 2j * np.pi * 3.0
    assert complex(G(s)[0, 0]) == pytest.approx(p["k"] / (s * (s + p["a"])), rel=1e-12)  # theta/v of (2)
    assert G.input_labels == ["voltage", "F1"] and G.output_labels == ["angle"]


@pytest.mark.parametrize("regime, stiffness, damping", [
    ("presliding", lambda p: p["K2"] + p["sigma0"], lambda p: p["B2"] + p["sigma1"] + p["sigma2"]),
    ("sliding", lambda p: p["K2"], lambda p: p["B2"] + p["sigma2"]),
])
def test_slave_regimes(regime, stiffness, damping):
    p = paper_parameters("slave")
    G = linearize(p, regime)
    s = 2j * np.pi * 5.0
    expect = p["K_prime"] / (p["M2"] * s**2 + damping(p) * s + stiffness(p))
    assert complex(G(s)[0, 0]) == pytest.approx(expect, rel=1e-12)
    assert float(control.dcgain(G)[0, 0]) == pytest.approx(p["K_prime"] / stiffness(p), rel=1e-12)
    assert G.input_labels == ["voltage", "F2"] and G.output_labels == ["position"]


def test_presliding_matches_the_nonlinear_model_for_small_inputs():
    """A 1 mV step: the LuGre slave stays presliding and its response is the linear one."""
    p = paper_parameters("slave")
    Ts, n = 1e-4, 400
    u = np.zeros((n, 2))
    u[:, 0] = 1e-3
    y = np.asarray(slave_model().simulate(p, u, Ts=Ts))[:, 0]
    t = np.arange(n) * Ts
    _, y_lin = control.forced_response(control.c2d(linearize(p)[0, 0], Ts, "zoh"), t, u[:, 0])
    assert np.max(np.abs(y - y_lin)) < 1e-3 * np.max(np.abs(y))
    assert master_model().nx == linearize(paper_parameters("master")).nstates


def test_export_writes_matrices_parameters_units_and_intervals(tmp_path, data_dir):
    out = tmp_path / "slave.mat"
    cmd = [sys.executable, "-m", "telemicro_id.cli", "export", str(data_dir / "parameters" / "slave.json"),
           "--out", str(out)]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    m = loadmat(out, squeeze_me=True, struct_as_record=False)
    fit = json.loads((data_dir / "parameters" / "slave.json").read_text())["parameters"]
    G = linearize(data_dir / "parameters" / "slave.json")
    np.testing.assert_allclose(m["A"], G.A, rtol=1e-12)
    np.testing.assert_allclose(m["B"], G.B, rtol=1e-12)
    assert list(m["InputName"]) == ["voltage", "F2"] and list(m["InputUnit"]) == ["V", "N"]
    s0 = m["parameters"].sigma0
    assert s0.value == fit["sigma0"]["value"] and s0.unit == "N/m" and s0.std == pytest.approx(fit["sigma0"]["std"])
    np.testing.assert_allclose(s0.ci95, fit["sigma0"]["ci95"])
    assert np.isnan(m["parameters"].K2.std) and m["parameters"].K2.status == "fixed"
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "slave.mat exists (an earlier result): pass --force" in again.stderr
    bad = subprocess.run(cmd[:-1] + [str(tmp_path / "x.csv")], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "export writes MATLAB data, name the file NAME.mat" in bad.stderr


def test_the_designs_loop_linearised(data_dir):
    from telemicro_design.closed_loop import linearize_loop, loop_margins
    from telemicro_design.design import load_design

    d = load_design(data_dir / "designs" / "corrected_table_iv.toml")
    G = linearize_loop(d)
    assert G.dt == d.sample_time and G.input_labels == ["F1", "F2"] and G.output_labels == ["Q1", "q2", "T1"]
    mags = np.sort(np.abs(np.linalg.eigvals(G.A)))
    assert mags[-1] == pytest.approx(1.0, abs=1e-9) and np.sum(mags > 1 - 1e-9) == 3 and mags[-4] < 0.995
    # at 1 Hz the slave follows the master (position tracking): |q2/Q1| = 1.016 (measured), within 3 %
    z = np.exp(2j * np.pi * 1.0 * d.sample_time)
    H = G(z)
    assert abs(H[1, 0] / H[0, 0]) == pytest.approx(1.0, abs=0.03)
    m = loop_margins(d)
    assert m["phase_margin_deg"] > 30 and m["gain_margin_db"] > 10 and m["stability_margin"] > 0.4
