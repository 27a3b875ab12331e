"""``telemicro-design check``: table, JSON, exit status, --suggest."""
import json

import pytest

from telemicro_design.cli import build_parser, main
from telemicro_design.design import load_design


def _run(capsys, *args):
    rc = main(list(args))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_paper_design_fails_with_exit_1_and_a_table(capsys, root):
    rc, out, _ = _run(capsys, "check", str(root / "data/designs/paper_table_iv.toml"))
    assert rc == 1
    assert "delta_v" in out and "(43)" in out and "0.91497" in out and "NO" in out
    assert "controller.delta_v: 5 -> 0.823" in out
    assert "FAILED: 2 of 24 checks do not hold" in out


def test_json_report(capsys, root):
    rc, out, _ = _run(capsys, "check", str(root / "data/designs/paper_shape_flywheels_off.toml"), "--json")
    assert rc == 1
    d = json.loads(out)
    assert d["passed"] is False
    failed = {(c["id"], c["parameters"]) for c in d["checks"] if not c["passed"]}
    assert ("flywheel_E1", "identified") in failed and ("flywheel_E2", "believed") in failed
    assert [c["parameters"] for c in d["checks"]].index("believed") == 11
    e1 = next(c for c in d["checks"] if c["id"] == "flywheel_E1")
    assert (e1["lhs"], e1["rhs"], e1["equation"]) == (pytest.approx(2.88), pytest.approx(450.0), "(42)")
    assert d["suggestions"]["flywheels.E1.x0"]["suggested"] == pytest.approx(32.9)


def test_corrected_design_exit_0(capsys, root):
    rc, out, _ = _run(capsys, "check", str(root / "data/designs/corrected_table_iv.toml"))
    assert rc == 0 and "PASSED" in out


def test_suggest_writes_a_passing_design(capsys, root, tmp_path):
    out_file = tmp_path / "fixed.toml"
    rc, out, _ = _run(capsys, "check", str(root / "data/designs/paper_shape_flywheels_off.toml"),
                      "--suggest", str(out_file))
    assert rc == 1 and f"wrote {out_file}" in out
    fixed = load_design(out_file)
    assert fixed.controller["delta_v"] == 0.823 and fixed.flywheels["E2"]["x0"] == pytest.approx(38.4)
    assert "changes: controller.delta_v: 5.0 -> 0.823" in out_file.read_text()
    rc, _, _ = _run(capsys, "check", str(out_file))
    assert rc == 0


def test_bad_input_exit_2(capsys, tmp_path, root):
    rc, _, err = _run(capsys, "check", str(tmp_path / "missing.toml"))
    assert rc == 2 and "does not exist" in err
    bad = tmp_path / "bad.toml"
    bad.write_text((root / "data/designs/paper_table_iv.toml").read_text().replace("Kv = 7.45", "Kv = 0"))
    rc, _, err = _run(capsys, "check", str(bad))
    assert rc == 2 and "[controller] key 'Kv' must be > 0" in err
    with pytest.raises(SystemExit) as e:
        main(["check"])
    assert e.value.code == 2


def test_parser_has_subcommands():
    ap = build_parser()
    ns = ap.parse_args(["check", "x.toml", "--json"])
    assert ns.command == "check" and ns.json and callable(ns.func)


def test_cross_check_option(capsys, root, tmp_path):
    rc, out, _ = _run(capsys, "check", str(root / "data/designs/corrected_table_iv.toml"), "--cross-check")
    assert rc == 0
    assert "LuGre cross-check (identified): rho = 19657.1 N s/m" in out and "-> none" in out
    # sigma2 = 0 in both sets: (10) fails and the search finds a pump
    text = (root / "data/designs/corrected_table_iv.toml").read_text()
    bad = tmp_path / "s2.toml"
    bad.write_text(text.replace("sigma2 = 2.0e4", "sigma2 = 0.0").replace("sigma2 = 4.0e4", "sigma2 = 0.0"))
    rc, out, _ = _run(capsys, "check", str(bad), "--cross-check", "--json")
    d = json.loads(out)
    assert rc == 1 and d["passed"] is False
    cc = d["cross_check"]["identified"]
    assert cc["rho"] == pytest.approx(-342.857, abs=1e-3) and cc["extracts"] and cc["energy"] > 1.0
    assert cc["lugre_passivity_holds"] is False


def test_unwritable_suggest_path_is_bad_input(capsys, root, tmp_path):
    rc, _, err = _run(capsys, "check", str(root / "data/designs/paper_table_iv.toml"),
                      "--suggest", str(tmp_path / "no" / "such" / "dir" / "x.toml"))
    assert rc == 2 and "no/such/dir does not exist: create it or give another path" in err
