"""``telemicro-id compare``: models side by side (telemicro_id.compare), the same numbers as validate."""
import json

import pytest

from telemicro_id.cli import main

REC = "data/piezo-dbo/piezo_dbo_model.csv"
FILES = ["data/parameters/piezo_dbo_linear.json", "data/parameters/piezo_dbo_lugre.json",
         "data/parameters/piezo_dbo_family.json"]


def _run(args, capsys):
    rc = main(args)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_compare_equals_validate_and_ranks_the_family_member_first(tmp_path, capsys):
    rc, out, err = _run(["compare", *FILES, REC, "--score", "20:40", "--json"], capsys)
    assert rc == 0, err
    rows = json.loads(out)
    for f, r in zip(FILES, rows):
        rc, vout, _ = _run(["validate", f, REC, "--score", "20:40", "--json"], capsys)
        v = json.loads(vout)[0]
        assert r["nrmse"] == pytest.approx(v["nrmse"], rel=1e-12) and r["fit_percent"] == pytest.approx(v["fit_percent"])
    nr = [r["nrmse"] for r in rows]
    assert nr[2] < 0.5 * nr[0]  # issue 15 item 5: the family member <= 0.5 x the best linear model (0.29)
    assert nr[2] == pytest.approx(0.00831, abs=2e-4) and nr[1] == pytest.approx(0.0200, abs=3e-4)
    assert [r["k"] for r in rows] == [3, 5, 7]
    assert rows[2]["bic"] < rows[1]["bic"] < rows[0]["bic"]


def test_compare_table_floors_and_figure(tmp_path, capsys):
    png = tmp_path / "c.png"
    rc, out, err = _run(["compare", *FILES[1:], REC, "--score", "20:40", "--plot", str(png)], capsys)
    assert rc == 0, err
    assert "piezo_dbo_family.json" in out and "odd harmonics 1...39 (any paper slave (5)-(6)): 1.966 %" in out
    assert png.stat().st_size > 10_000
    rc, out, err = _run(["compare", *FILES[1:], REC, "--plot", str(png)], capsys)
    assert rc == 2 and "exists" in err and png.stat().st_size > 10_000  # not overwritten without --force


@pytest.mark.parametrize("args, needle", [
    ([REC], "compare needs parameter files"),
    (FILES[:1], "compare needs parameter files"),
    ([FILES[0], REC, "--score", "x"], "--score 'x': expected START:STOP"),
    ([FILES[0], REC, "--score", "50:60"], "holds no sample"),
    (["missing.json", REC], "missing.json does not exist"),
    ([FILES[0], REC, "--plot", "out.xyz"], "matplotlib cannot write"),
])
def test_compare_bad_input_exits_2(args, needle, capsys):
    rc, out, err = _run(["compare", *args], capsys)
    assert rc == 2 and needle in err, err
