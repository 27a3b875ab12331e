import json
import math

import pytest

from telemicro_id.parameters import (
    ParameterError, ParameterSet, load_parameters, master_physical, paper_parameters,
    position_scale, save_parameters,
)


def test_table_iv_scaled_master_from_table_i():
    p = paper_parameters("master")
    phys = master_physical(p)
    assert phys["k_p"] == pytest.approx(1e-4 / (0.15 * math.pi), rel=1e-12)
    assert phys["M1"] == pytest.approx(7.3304, abs=5e-5)
    assert phys["B1"] == pytest.approx(491.13, abs=0.01)
    assert phys["B"] == pytest.approx(67 * 0.35e-4, rel=1e-12)
    assert phys["K"] == pytest.approx(0.0227, abs=1e-4)  # Table I prints K = 0.0227


def test_printed_b_theta_does_not_give_table_iv_b1():
    # docs/model_notes.md: Table IV's B1 = 491.13 follows from B = a*J, not from the printed 0.0023.
    p = paper_parameters("master")
    b1_from_printed = 0.0023 / (position_scale(p["L_eff"]) * p["L_eff"] ** 2)
    assert b1_from_printed == pytest.approx(481.7, abs=0.05)


def test_paper_slave_preset_values():
    s = paper_parameters("slave")
    assert s.names == ["M2", "B2", "K2", "K_prime", "sigma0", "sigma1", "sigma2", "Fc", "Fs", "v_st"]
    assert (s["M2"], s["K2"], s["sigma0"], s["Fs"], s["v_st"]) == (2.17, 3e5, 5e4, 10.0, 45.0)
    # Table II's zeta = 0.8301 does not follow from its M2, B2, omega_n.
    assert s["B2"] / (2 * s["M2"] * 497.087) == pytest.approx(0.50, abs=0.005)


@pytest.mark.parametrize("name,value,match", [
    ("M2", -1.0, r"parameter 'M2' must be > 0"),
    ("K2", -1.0, r"parameter 'K2' must be >= 0 \(slave stiffness, eq. \(5\)\), got -1.0"),
    ("K_prime", 0.0, r"parameter 'K_prime' must be > 0"),
    ("B2", -3.0, r"parameter 'B2' must be >= 0"),
    ("sigma1", float("nan"), r"parameter 'sigma1' must be finite"),
    ("Fs", float("inf"), r"parameter 'Fs' must be finite"),
    ("v_st", "fast", r"parameter 'v_st' must be a number"),
])
def test_nonphysical_values_are_refused_by_name(name, value, match):
    with pytest.raises(ParameterError, match=match):
        paper_parameters("slave").replace(**{name: value})


def test_a_stage_without_spring_is_valid():
    """K2 = 0 (friction-driven stage, issue 16): nonnegative, not positive."""
    assert paper_parameters("slave").replace(K2=0.0)["K2"] == 0.0


def test_file_units_status_and_combinations(tmp_path):
    """A fit file's units are checked; its status and identifiable combinations are kept."""
    import json
    f = tmp_path / "fit.json"
    body = {"model": "slave", "parameters": {n: {"value": v, "unit": u} for (n, v), u in
                                             zip(paper_parameters("slave").items(), paper_parameters("slave").units().values())},
            "identifiability": {"combinations": [{"name": "B2+sigma2", "value": 1.0}]}}
    body["parameters"]["B2"]["status"] = "only B2+sigma2 is identifiable (21000 ± 30)"
    f.write_text(json.dumps(body))
    p = load_parameters(f)
    assert p.combinations == ("B2+sigma2",) and p.only_combined("sigma2") and not p.only_combined("K2")
    assert p.status == {"B2": "only B2+sigma2 is identifiable (21000 ± 30)"}
    assert p.replace(K2=1.0).combinations == p.combinations and "B2" not in p.replace(B2=1.0).status
    body["parameters"]["K2"]["unit"] = "N/um"
    f.write_text(json.dumps(body))
    with pytest.raises(ParameterError, match=r"fit.json: parameter 'K2' is given in 'N/um', expected 'N/m'"):
        load_parameters(f)
    f.write_bytes(b'{"model": "slave", "parameters": {"M2": 2\xe9}}')
    with pytest.raises(ParameterError, match=r"fit.json: not a UTF-8 text parameter file \(byte 0xe9 at offset 41\)"):
        load_parameters(f)


def test_unknown_and_missing_names():
    vals = dict(paper_parameters("master"))
    with pytest.raises(ParameterError, match=r"unknown master parameter\(s\) \['J_theta'\]"):
        ParameterSet("master", {**vals, "J_theta": 1.0})
    del vals["a"]
    with pytest.raises(ParameterError, match=r"missing master parameter\(s\) \['a'\]"):
        ParameterSet("master", vals)
    with pytest.raises(ParameterError, match="unknown model 'piezo'"):
        ParameterSet("piezo", vals)


@pytest.mark.parametrize("suffix", [".toml", ".json"])
def test_save_load_roundtrip(tmp_path, suffix):
    p = paper_parameters("slave").replace(sigma0=1.234567890123e5)
    f = save_parameters(p, tmp_path / f"p{suffix}", extra={"note": "test"})
    q = load_parameters(f, "slave")
    assert dict(q) == dict(p)
    assert not list(tmp_path.glob("*.tmp"))


def test_load_plain_value_table_and_errors(tmp_path):
    f = tmp_path / "p.json"
    f.write_text(json.dumps({"model": "master", "parameters": {"a": 60, "k": 600, "J": 3e-5, "L_eff": 0.1}}))
    assert load_parameters(f)["k"] == 600
    with pytest.raises(ParameterError, match=r"holds a 'master' parameter set, expected 'slave'"):
        load_parameters(f, "slave")
    f.write_text(json.dumps({"model": "master", "parameters": {"a": -60, "k": 600, "J": 3e-5, "L_eff": 0.1}}))
    with pytest.raises(ParameterError, match=r"parameter 'a' in .*p.json must be > 0"):
        load_parameters(f)
    f.write_text("{not json")
    with pytest.raises(ParameterError, match=r"p.json: not valid JSON"):
        load_parameters(f)
    with pytest.raises(ParameterError, match="does not exist"):
        load_parameters(tmp_path / "nope.toml")


def test_failed_save_keeps_the_good_file(tmp_path):
    p = paper_parameters("master")
    f = save_parameters(p, tmp_path / "p.json")
    good = f.read_text()
    with pytest.raises(TypeError):
        save_parameters(p, f, extra={"bad": object()})
    assert f.read_text() == good
