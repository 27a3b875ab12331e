"""Design files: loading, validation messages, defaults, round trip."""
import math
import re

import numpy as np
import pytest

from telemicro_design.design import (OPTION_DEFAULTS, SCENARIO_DEFAULTS, DesignError, load_design,
                                     save_design)
from telemicro_id.parameters import save_parameters

PRESET = "data/designs/paper_table_iv.toml"


@pytest.fixture
def paper(root):
    return load_design(root / PRESET)


@pytest.fixture
def text(root):
    return (root / PRESET).read_text()


def _write(tmp_path, text, name="d.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_paper_design_scaling_and_decomposition(paper):
    s = paper.scaled()
    assert s["M1"] == pytest.approx(7.3304, abs=1e-4)
    assert s["B1"] == pytest.approx(491.14, abs=0.01)
    assert paper.k_p == pytest.approx(1e-4 / (0.15 * 3.141592653589793))
    d = paper.decomposition()
    assert d.M_E == pytest.approx(1.67435, rel=1e-4)
    assert d.M_L == pytest.approx(7.3304 + 2.17, rel=1e-5)
    assert paper.mu() == pytest.approx((7.3304 + 2.17) / 0.2914 - 1, rel=1e-4)
    assert paper.sample_time == 1e-4
    assert paper.flywheels["L2"] == {"M_f": 1.0, "x0": 13.4, "f_o": 4.0}
    assert paper.controller["delta_v"] == 5.0
    assert paper.scenario == SCENARIO_DEFAULTS and paper.options == OPTION_DEFAULTS


def test_believed_values_and_their_decomposition(paper):
    b = paper.believed
    assert b["M1"] == 14.13 and b["B2"] == 3000.0 and b["sigma1"] == 1600.0 and b["L_eff"] == 0.1
    assert b["K_prime"] == paper.slave["K_prime"]          # omitted -> identified value
    d = paper.decomposition(believed=True)
    assert d.M_E == pytest.approx(14.13 * 1.5 / (14.13 + 1.5), rel=1e-12)


@pytest.mark.parametrize("old,new,match", [
    ("a = 67.0", "a = 67.0\nbogus = 1", r"\[master\] key 'bogus' is unknown"),
    ("Kv = 7.45\n", "", r"\[controller\] key 'Kv' is missing"),
    ("Kv = 7.45", "Kv = -7.45", r"\[controller\] key 'Kv' must be > 0"),
    ("sigma0 = 0.5e5", "sigma0 = 0.0", r"\[slave\]: parameter 'sigma0' must be > 0"),
    ("K2 = 3.0e5", "K2 = -1.0", r"\[slave\]: parameter 'K2' must be >= 0"),
    ("sample_time = 1e-4", "sample_time = 10", r"top level key 'sample_time' = 10.0 s is not a controller period"),
    ("[unexplained]", "[options]\nlowpass_hz = 6000.0\n[unexplained]",
     r"\[options\] key 'lowpass_hz' = 6000.0 Hz is not below the Nyquist frequency 5000 Hz"),
    ("[unexplained]", "[options]\nslave_voltage_min = 10.0\nslave_voltage_max = -10.0\n[unexplained]",
     r"\[options\] key 'slave_voltage_min' = 10.0 must be below slave_voltage_max = -10.0"),
    ("[unexplained]", "[scenario]\nduration = -1.0\n[unexplained]", r"\[scenario\] key 'duration' must be > 0"),
    ("[unexplained]", "[scenario]\ntargets = [[0.0, 1.0]]\n[unexplained]",
     r"\[scenario\] key 'targets' must be a list of \[t_start, t_end, angle_deg\] rows"),
    ("f_o = 4.0", "f_o = \"x\"", r"\[flywheels.L2\] key 'f_o' must be a number"),
    ("[bounds]", "[bounds]\nfoo = 1", r"\[bounds\] key 'foo' is unknown"),
    ("M2 = 1.5", "M2 = 0", r"\[uncertainty\] key 'M2' must be > 0"),
    ("[unexplained]", "[scenario]\nhuman_k = 3\n[unexplained]", r"\[scenario\] key 'human_k' is unknown"),
    ("[unexplained]", "[options]\nsaturation = 1\n[unexplained]", r"\[options\] key 'saturation' must be true or false"),
    ("[unexplained]", "[runtime]\nx = 1\n[unexplained]", r"\[runtime\] key 'x' is unknown"),
])
def test_bad_values_name_the_file_and_key(tmp_path, text, old, new, match):
    assert old in text
    p = _write(tmp_path, text.replace(old, new, 1))
    with pytest.raises(DesignError, match=re.escape(str(p)) + ".*" + match):
        load_design(p)


def test_missing_section_and_bad_toml(tmp_path, text):
    start = text.index("[flywheels.E2]")
    end = text.index("[bounds]")
    p = _write(tmp_path, text[:start] + text[end:])
    with pytest.raises(DesignError, match=r"missing section \[flywheels.E2\]"):
        load_design(p)
    with pytest.raises(DesignError, match="not valid TOML"):
        load_design(_write(tmp_path, "[a\n", "bad.toml"))
    with pytest.raises(DesignError, match="does not exist"):
        load_design(tmp_path / "nope.toml")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\x00\x01sample_time = \xff\xfe")
    with pytest.raises(DesignError, match=re.escape(str(binary)) + r": not a UTF-8 text TOML file \(byte 0xff at offset 16\)"):
        load_design(binary)


def test_master_from_a_parameter_file(tmp_path, paper, text):
    save_parameters(paper.master.replace(J=0.7e-4), tmp_path / "fit.json")
    start, end = text.index("\n[master]") + 1, text.index("\n[slave]") + 1
    p = _write(tmp_path, text[:start] + '[master]\nfile = "fit.json"\n\n' + text[end:])
    d = load_design(p)
    assert d.scaled()["M1"] == pytest.approx(2 * paper.scaled()["M1"])
    p2 = _write(tmp_path, text[:start] + '[master]\nfile = "fit.json"\na = 1\n' + text[end:], "e.toml")
    with pytest.raises(DesignError, match=r"\[master\] key 'a'.*must hold nothing else"):
        load_design(p2)


def test_round_trip_and_no_corruption(tmp_path, paper):
    out = save_design(paper.replace(controller={"delta_v": 0.5}), tmp_path / "x.toml", header="hi")
    back = load_design(out)
    assert back.controller["delta_v"] == 0.5
    assert back.believed == paper.believed and back.scaled() == pytest.approx(paper.scaled())
    before = out.read_text()
    with pytest.raises(DesignError):
        paper.replace(controller={"Kv": -1.0})
    assert out.read_text() == before and out.read_text().startswith("# hi\n")


def test_sources_and_integer_defaults(tmp_path, paper, text):
    assert paper.sources == {"master": "inline", "slave": "inline"}
    save_parameters(paper.slave, tmp_path / "slave_fit.json")
    start, end = text.index("\n[slave]") + 1, text.index("\n[scaling]") + 1
    p = _write(tmp_path, text[:start] + '[slave]\nfile = "slave_fit.json"\n\n' + text[end:])
    d = load_design(p)
    assert d.sources["slave"] == str(tmp_path / "slave_fit.json")
    assert d.replace(controller={"delta_v": 0.5}).sources == d.sources
    ints = [k for k, v in SCENARIO_DEFAULTS.items() if isinstance(v, int) and not isinstance(v, bool)]
    assert ints == ["plant_substeps"]
    q = _write(tmp_path, text + "\n[scenario]\nplant_substeps = 1.5\n", "i.toml")
    with pytest.raises(DesignError, match=r"\[scenario\] key 'plant_substeps' must be an integer, got 1.5"):
        load_design(q)
    q = _write(tmp_path, text + "\n[scenario]\nplant_substeps = 0\n", "z.toml")
    with pytest.raises(DesignError, match=r"\[scenario\] key 'plant_substeps' must be an integer in \[1, "):
        load_design(q)


def test_a_slave_without_spring_is_a_valid_design(tmp_path, text):
    """K2 = 0 (a friction-driven stage): loaded, checked and simulated with finite numbers."""
    from telemicro_design.closed_loop import simulate
    from telemicro_design.passivity import check_design

    d = load_design(_write(tmp_path, text.replace("K2 = 3.0e5", "K2 = 0.0", 1)))
    assert d.slave["K2"] == 0.0
    report = check_design(d, suggest=False)
    assert all(math.isfinite(c.margin) for c in report.checks if c.id != "delta_v")
    assert report.get("slave_passivity").passed
    r = simulate(d.replace(controller={"delta_v": 0.82}), duration=0.05)
    assert all(np.all(np.isfinite(v)) for v in r.plant.values()) and r.plant["q2"].shape == (500,)
