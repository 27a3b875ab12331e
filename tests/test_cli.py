"""telemicro-id command line: synth, show, and exit status 2 with a named error on bad input."""
import json
import subprocess
import sys

from telemicro_id.cli import main


def test_synth_and_show_json(tmp_path, capsys):
    assert main(["synth", "slave_sine", "--frequency", "20", "--duration", "0.05", "--out", str(tmp_path)]) == 0
    f = tmp_path / "slave_sine_20Hz.csv"
    assert f.is_file()
    capsys.readouterr()
    assert main(["show", str(f), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["kind"] == "slave_sine" and rows[0]["samples"] == 500


def test_bad_file_exits_2_and_names_it(tmp_path, capsys):
    f = tmp_path / "broken.csv"
    f.write_text("time,voltage\n0,1\n")
    (tmp_path / "broken.json").write_text('{"kind": "slave_sine", "sample_time": 1e-4}')
    assert main(["show", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("telemicro-id show: error: ") and "broken.csv: missing column(s) ['position']" in err


def test_bad_parameter_file_exits_2(tmp_path, capsys):
    """A complete slave file with M2 = -1 is refused for M2 (not for something else); an
    incomplete one for the names it lacks."""
    from telemicro_id.parameters import paper_parameters
    values = {**paper_parameters("slave"), "M2": -1}
    p = tmp_path / "p.toml"
    p.write_text('model = "slave"\n[parameters]\n' + "".join(f"{k} = {v!r}\n" for k, v in values.items()))
    assert main(["synth", "slave_sine", "--slave", str(p), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"telemicro-id synth: error: parameter 'M2' in {p} must be > 0 (slave inertia, eq. (5)), got -1.0" in err
    p.write_text('model = "slave"\n[parameters]\nM2 = 2.0\n')
    assert main(["synth", "slave_sine", "--slave", str(p), "--out", str(tmp_path)]) == 2
    assert "missing slave parameter(s) ['B2', 'K2'" in capsys.readouterr().err


def test_console_script_help():
    out = subprocess.run([sys.executable, "-m", "telemicro_id.cli", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "synth" in out.stdout and "show" in out.stdout


def test_synth_does_not_overwrite_a_record_or_its_sidecar(tmp_path, capsys):
    """A record already there (measured, perhaps) and a .json beside the target are kept unless --force."""
    rec = tmp_path / "run1.csv"
    rec.write_text("time,voltage,position\n0,0,0\n")
    args = ["synth", "slave_sine", "--duration", "0.05", "--out", str(rec)]
    assert main(args) == 2
    assert f"{rec} exists" in capsys.readouterr().err and rec.read_text() == "time,voltage,position\n0,0,0\n"
    assert main(args + ["--force"]) == 0 and rec.stat().st_size > 1000 and (tmp_path / "run1.json").is_file()
    mine = tmp_path / "fit.json"
    mine.write_text('{"model": "slave"}')
    assert main(["synth", "slave_sine", "--duration", "0.05", "--out", str(tmp_path / "fit.csv")]) == 2
    assert mine.read_text() == '{"model": "slave"}' and not (tmp_path / "fit.csv").exists()


def test_synth_delay_refused_with_the_fits_words(tmp_path, capsys):
    base = ["synth", "slave_step", "--duration", "0.01", "--out", str(tmp_path / "d.csv"), "--delay"]
    for value, words in (("-1", "a delay is >= 0 samples"), ("auto", "expected a whole number"),
                         ("1000", "longer than")):
        assert main(base + [value]) == 2
        err = capsys.readouterr().err
        assert words in err and "--delay auto" not in err, err
    assert not (tmp_path / "d.csv").exists()
