"""telemicro-id fit / validate: the JSON contract, the table, progress, non-convergence."""
import json

import pytest

from telemicro_id.cli import main

TRUTH = 'model = "master"\n[parameters]\na = 20.0\nk = 2500.0\nJ = 0.35e-4\nL_eff = 0.15\n'


@pytest.fixture(scope="module")
def step(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    (d / "truth.toml").write_text(TRUTH)
    assert main(["synth", "master_step", "--master", str(d / "truth.toml"), "--out", str(d)]) == 0
    return d / "master_step_24V.csv"


def test_fit_writes_the_documented_json_and_prints_a_table(step, tmp_path, capsys):
    out = tmp_path / "P.json"
    assert main(["fit", str(step), "--model", "master", "--out", str(out), "--plot", str(tmp_path / "f.png")]) == 0
    cap = capsys.readouterr()
    assert "iter" in cap.err  # progress while it solves
    assert "parameter" in cap.out and "identifiable" in cap.out and "fixed" in cap.out
    doc = json.loads(out.read_text())
    assert doc["model"] == "master"
    assert set(doc["parameters"]["a"]) >= {"value", "std", "unit", "fixed"}
    assert doc["parameters"]["a"]["unit"] == "1/s" and doc["parameters"]["J"]["fixed"] is True
    assert doc["parameters"]["a"]["value"] == pytest.approx(20.0, rel=0.01)
    assert doc["experiments"][0]["file"] == str(step) and doc["experiments"][0]["nrmse"] < 0.01
    assert doc["solver"]["status"] == "Solve_Succeeded" and doc["solver"]["iterations"] > 0
    assert "identifiability" in doc and doc["derived"]["M1"] > 0
    assert (tmp_path / "f.png").stat().st_size > 10_000


def test_validate_accepts_a_values_only_file(step, tmp_path, capsys):
    p = tmp_path / "values.json"
    p.write_text(json.dumps({"model": "master", "parameters": {
        "a": {"value": 20.0}, "k": {"value": 2500.0}, "J": {"value": 0.35e-4}, "L_eff": {"value": 0.15}}}))
    assert main(["validate", str(p), str(step), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert rows[0]["nrmse"] < 0.002 and rows[0]["fit_percent"] > 99.8
    # --init takes the same file
    assert main(["fit", str(step), "--model", "master", "--init", str(p), "--out", str(tmp_path / "q.json"),
                 "--quiet"]) == 0


def test_non_convergence_exits_1_and_keeps_the_good_file(step, tmp_path, capsys):
    good = tmp_path / "P.json"
    good.write_text('{"model": "master", "parameters": {}}\n')
    before = good.read_text()
    assert main(["fit", str(step), "--model", "master", "--max-iter", "2", "--out", str(good), "--quiet",
                 "--force"]) == 1
    err = capsys.readouterr().err
    assert "did not converge" in err and "Maximum_Iterations_Exceeded" in err and "best point found" in err
    assert good.read_text() == before
    failed = json.loads((tmp_path / "P.failed.json").read_text())
    assert failed["solver"]["success"] is False and "a" in failed["parameters"]


def test_wrong_model_is_refused_with_exit_2(step, tmp_path, capsys):
    assert main(["fit", str(step), "--model", "slave", "--out", str(tmp_path / "x.json")]) == 2
    assert "belongs to the master model" in capsys.readouterr().err
    assert main(["fit", str(step), "--model", "master", "--fix", "a", "--out", str(tmp_path / "x.json")]) == 2
    assert "expected NAME=VALUE" in capsys.readouterr().err


def test_starts_flag_is_checked(step, tmp_path, capsys):
    assert main(["fit", str(step), "--model", "master", "--starts", "0", "--out", str(tmp_path / "x.json")]) == 2
    assert "at least 1 start" in capsys.readouterr().err
    assert main(["fit", str(step), "--model", "master", "--starts", "3", "--out", str(tmp_path / "x.json")]) == 2
    assert "needs --model slave" in capsys.readouterr().err


def test_starts_runs_a_global_phase_around_the_data_based_fit(data_dir, tmp_path, capsys):
    """--starts 3 on 2 s of the loop: the data-based fit, then 2 starts spread around its answer
    (factor 3), each bounded in iterations and time on a process pool; one line per start, how many
    converged, deterministic."""
    out = tmp_path / "ms.json"
    f = str(data_dir / "experiments" / "slave_sine_1Hz.csv")
    rc = main(["fit", f, "--segment", "0:2", "--starts", "3", "--start-timeout", "60", "--fix", "K2=3e5",
               "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    assert "start 1/3: the data-based fit" in cap.err and "start 2/3:" in cap.err and "start 3/3:" in cap.err
    (note,) = [n for n in json.loads(out.read_text())["notes"] if n.startswith("multi-start:")]
    converged = int(note.split("multi-start: ")[1].split(" of ")[0])
    assert 1 <= converged <= 2 and "of 2 spread starts converged" in note
    doc = json.loads(out.read_text())
    assert doc["experiments"][0]["nrmse"] < 1e-3      # the record's noise floor: 0.05 %
    lines = [ln for ln in cap.err.splitlines() if ln.startswith("start 2/3:")]
    rc = main(["fit", f, "--segment", "0:2", "--starts", "3", "--fix", "K2=3e5", "--out", str(out), "--force"])
    again = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("start 2/3:")]
    strip = lambda ln: ln.rsplit(",", 1)[0]  # noqa: E731 - the seconds differ
    assert rc == 0 and [strip(x) for x in again] == [strip(x) for x in lines]


def test_rescale_input_is_checked(data_dir, tmp_path, capsys):
    f = str(data_dir / "piezo-dbo" / "piezo_dbo_model.csv")
    assert main(["fit", f, "--model", "slave", "--segment", "0:1", "--rescale", "K2", "--out",
                 str(tmp_path / "x.json"), "--quiet"]) == 2
    assert "expected NAME=VALUE" in capsys.readouterr().err
    assert main(["fit", f, "--model", "slave", "--rescale", "v_st=1", "--out", str(tmp_path / "x.json")]) == 2
    assert "force-scale parameter" in capsys.readouterr().err


def test_start_flag_chooses_between_the_data_based_and_the_given_start(data_dir, tmp_path, capsys):
    """--start auto starts from the equation-error estimates along the measured path (and the given
    start when it simulates as well); init only from --init, on its simulation; equation-error only
    from the data; a wrong value is refused by argparse (exit 2)."""
    f = str(data_dir / "experiments" / "slave_sine_1Hz.csv")
    said = {}
    for mode in ("auto", "init", "equation-error"):
        out = tmp_path / f"{mode}.json"
        assert main(["fit", f, "--start", mode, "--quiet", "--fix", "K2=3e5", "--out", str(out)]) == 0
        doc = json.loads(out.read_text())
        said[mode] = " ".join(doc["notes"])
        assert doc["experiments"][0]["nrmse"] < 1e-3  # measured 0.0485 %, the record's noise floor
    assert "equation-error estimates along the measured path" in said["auto"]
    assert "started from the given start, on its simulation (--start init)" in said["init"]
    assert "equation-error estimates along the measured path" in said["equation-error"]
    assert "the given start is tried too" not in said["equation-error"]
    with pytest.raises(SystemExit) as exc:
        main(["fit", f, "--model", "slave", "--start", "bogus", "--out", str(tmp_path / "x.json")])
    assert exc.value.code == 2


def test_out_onto_a_records_sidecar_is_refused_even_with_force(step, capsys):
    sidecar = step.with_suffix(".json")
    before = sidecar.read_text()
    assert main(["fit", str(step), "--model", "master", "--out", str(sidecar), "--force"]) == 2
    err = capsys.readouterr().err
    assert f"--out {sidecar}: that is the sidecar of {step}" in err and "master_step_24V_fit.json" in err
    assert sidecar.read_text() == before
