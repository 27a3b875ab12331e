"""Design studies (telemicro_design.studies, telemicro-design sweep): study files, the table of
gate margins and scenario metrics, the same bits on every executor, resuming, bad study files."""
import json
import math

import numpy as np
import pyarrow.parquet as pq
import pytest

from telemicro_contract.executors import DaskExecutor, LocalPool, SerialExecutor
from telemicro_design.cli import main
from telemicro_design.closed_loop import simulate
from telemicro_design.design import load_design
from telemicro_design.energy import summarize
from telemicro_design.passivity import all_checks, delta_v_max
from telemicro_design.studies import StudyError, load_study, run_sweep
from telemicro_design.studies.sweep import read_points

DESIGN = "corrected_table_iv.toml"

GRID = """
[study]
design = "{design}"
method = "grid"

[set]
"scenario.duration" = 0.5

[[axis]]
key = "controller.Kp"
values = [2e6, 5e6]

[[axis]]
key = "delta_v"
values = [0.5, 0.9]
"""


def write_study(tmp_path, data_dir, text=GRID, name="study.toml"):
    p = tmp_path / name
    p.write_text(text.format(design=data_dir / "designs" / DESIGN))
    return p


@pytest.fixture(scope="module")
def grid_runs(tmp_path_factory, data_dir, dask_client):
    """The 4-point grid on the local pool, on Dask and in this process."""
    tmp = tmp_path_factory.mktemp("grid")
    study = load_study(write_study(tmp, data_dir))
    out = {}
    for name, make in (("pool", lambda: LocalPool(2)), ("dask", lambda: DaskExecutor(dask_client)),
                       ("serial", SerialExecutor)):
        with make() as ex:
            out[name] = (run_sweep(study, tmp / name, ex), tmp / name)
    return study, out


def test_grid_is_the_product_of_the_axes(tmp_path, data_dir):
    s = load_study(write_study(tmp_path, data_dir))
    assert s.keys == ["controller.Kp", "controller.delta_v"]  # bare 'delta_v' resolved
    assert s.points == [{"controller.Kp": kp, "controller.delta_v": dv} for kp in (2e6, 5e6) for dv in (0.5, 0.9)]
    assert [d.controller["Kp"] for d in s.designs] == [2e6, 2e6, 5e6, 5e6]
    assert s.design.scenario["duration"] == 0.5


def test_latin_hypercube_and_monte_carlo_points(tmp_path, data_dir):
    lhs = write_study(tmp_path, data_dir, """
[study]
design = "{design}"
method = "lhs"
samples = 8
seed = 3
[[axis]]
key = "controller.Kv"
min = 2.0
max = 32.0
scale = "log"
[[axis]]
key = "flywheels.E1.x0"
min = 2.4
max = 4.0
""", "lhs.toml")
    s = load_study(lhs)
    kv = np.array([p["controller.Kv"] for p in s.points])
    x0 = np.array([p["flywheels.E1.x0"] for p in s.points])
    # one point in each of the 8 strata of each axis (log strata for Kv)
    assert sorted(np.floor(8 * np.log(kv / 2.0) / np.log(16.0)).astype(int)) == list(range(8))
    assert sorted(np.floor(8 * (x0 - 2.4) / 1.6).astype(int)) == list(range(8))
    assert load_study(lhs).points == s.points  # same seed, same points
    mc = write_study(tmp_path, data_dir, """
[study]
design = "{design}"
method = "monte_carlo"
samples = 400
[[axis]]
key = "uncertainty.M2"
relative = true
spread = 0.3
""", "mc.toml")
    s = load_study(mc)
    f = np.log(np.array([p["uncertainty.M2"] for p in s.points]) / 1.5)  # Table IV's believed M2 = 1.5
    assert abs(np.mean(f)) < 0.05 and abs(np.std(f) - 0.3) < 0.03
    assert [d.believed["M2"] for d in s.designs[:3]] == [p["uncertainty.M2"] for p in s.points[:3]]


def test_the_table_holds_the_gates_margins_and_the_scenarios_metrics(grid_runs):
    study, runs = grid_runs
    res, out = runs["pool"]
    assert res.ran == 4 and not res.failed and [r["point"] for r in res.rows] == [0, 1, 2, 3]
    for row, design in zip(res.rows, study.designs):
        checks = all_checks(design)
        assert row["gate_passed"] == all(c.passed for c in checks)
        for c in checks:
            assert row[f"margin.{c.parameters}.{c.id}"] == c.margin
    # delta_v (43): margin = delta_v,max(believed M_E) - delta_v; fails at 0.9 > 0.823
    d = study.designs[1]
    M_E = float(d.decomposition(True).M_E)
    assert res.rows[1]["margin.believed.delta_v"] == pytest.approx(delta_v_max(0.06, 2e6, M_E) - 0.9, rel=1e-12)
    assert [r["gate_passed"] for r in res.rows] == [True, False, True, False]
    assert res.rows[1]["gate_failed"] == "delta_v/believed"
    # metrics: those of a run of that design here
    s = summarize(simulate(study.designs[2], jit=True))
    row = res.rows[2]
    assert row["status"] == "ok"
    for k in ("position_error_rms", "position_error_max", "controller_energy_max", "saturated_fraction"):
        assert row[k] == s[k]
    assert row["flywheel_on_fraction.E1"] == s["flywheel_on_fraction"]["E1"]
    assert row["energy_audit_passed"] is True
    # the files: CSV and Parquet hold the same table, with the provenance
    t = pq.read_table(out / "results.parquet")
    assert t.num_rows == 4 and t.column("controller.Kp").to_pylist() == [2e6, 2e6, 5e6, 5e6]
    assert t.column("position_error_rms").to_pylist() == [r["position_error_rms"] for r in res.rows]
    prov = json.loads(t.schema.metadata[b"telemicro.provenance"])
    assert prov["fingerprint"] == study.fingerprint() and prov["points"] == 4
    assert prov["checks"][0] == "lugre_parameters" and prov["design_sha256"]
    lines = (out / "results.csv").read_text().splitlines()
    head = lines[0].split(",")
    assert len(lines) == 5 and head[:3] == ["point", "controller.Kp", "controller.delta_v"]
    i = head.index("position_error_rms")
    assert [float(line.split(",")[i]) for line in lines[1:]] == [r["position_error_rms"] for r in res.rows]
    assert {p.name for p in out.glob("*.png")} == {"margins.png", "tracking.png", "tradeoff.png"}
    meta = json.loads((out / "study.json").read_text())
    assert meta["runs"][-1]["executor"] == "local-pool" and meta["runs"][-1]["points_run"] == 4


def test_same_table_bit_for_bit_on_pool_dask_and_one_process(grid_runs):
    _, runs = grid_runs
    files = {n: (out / "results.csv").read_bytes() for n, (_, out) in runs.items()}
    assert files["pool"] == files["dask"] == files["serial"]
    parquet = {n: (out / "results.parquet").read_bytes() for n, (_, out) in runs.items()}
    assert parquet["pool"] == parquet["dask"] == parquet["serial"]
    assert json.loads((runs["dask"][1] / "study.json").read_text())["runs"][-1]["executor"] == "dask"


def test_resume_runs_only_the_missing_points(grid_runs, tmp_path):
    study, runs = grid_runs
    full = runs["pool"][1]
    out = tmp_path / "resumed"
    out.mkdir()
    lines = (full / "points.jsonl").read_text().splitlines()
    (out / "study.json").write_text((full / "study.json").read_text())
    # two whole lines and a third cut by a "crash"
    (out / "points.jsonl").write_text(lines[0] + "\n" + lines[2] + "\n" + lines[3][:40])
    res = run_sweep(study, out, SerialExecutor(), figures=False)
    assert res.ran == 2 and sorted(read_points(out / "points.jsonl")[0]) == [0, 1, 2, 3]
    assert (out / "results.csv").read_bytes() == (full / "results.csv").read_bytes()
    again = run_sweep(study, out, SerialExecutor(), figures=False)
    assert again.ran == 0 and len(again.rows) == 4
    assert [r["points_run"] for r in json.loads((out / "study.json").read_text())["runs"]][-2:] == [2, 0]


def test_another_study_in_the_directory_is_refused(grid_runs, tmp_path, data_dir, capsys):
    _, runs = grid_runs
    out = runs["pool"][1]
    before = (out / "results.csv").read_bytes()
    other = write_study(tmp_path, data_dir, GRID.replace("0.9]", "0.8]"), "other.toml")
    assert main(["sweep", str(other), "--out", str(out), "--no-figures"]) == 2
    assert "holds the results of another study" in capsys.readouterr().err
    assert (out / "results.csv").read_bytes() == before
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "notes.txt").write_text("mine")
    assert main(["sweep", str(other), "--out", str(junk)]) == 2
    assert "is not a sweep directory" in capsys.readouterr().err
    assert [p.name for p in junk.iterdir()] == ["notes.txt"]


def test_cli_sweep_runs_and_reports(tmp_path, data_dir, capsys):
    study = write_study(tmp_path, data_dir, GRID.replace("values = [0.5, 0.9]", "values = [0.5]")
                        .replace("[2e6, 5e6]", "[5e6]"))
    out = tmp_path / "cli"
    assert main(["sweep", str(study), "--out", str(out), "--workers", "1", "--no-figures", "--progress"]) == 0
    cap = capsys.readouterr()
    text = cap.out
    assert "1/1" in cap.err and "point" in cap.err and "<00:00" in cap.err  # tqdm's bar with its ETA
    assert "1 of 1 points in the table (1 run now, 0 resumed); 1 pass the gate" in text
    assert "best passing position error rms" in text and "controller.Kp = 5e+06" in text
    assert (out / "results.parquet").exists() and not list(out.glob("*.png"))


def test_points_over_their_timeout_fail_the_command_and_stay_out_of_the_table(tmp_path, data_dir, capsys):
    study = write_study(tmp_path, data_dir, GRID.replace('method = "grid"', 'method = "grid"\ntimeout = 0.001'))
    out = tmp_path / "slow"
    assert main(["sweep", str(study), "--out", str(out), "--workers", "1", "--no-figures"]) == 1
    err = capsys.readouterr().err
    assert "4 point(s) failed (first: timeout: stopped after 0.001 s)" in err and "rerun" in err
    assert read_points(out / "points.jsonl")[0] == {} and not (out / "results.csv").exists()


BAD = [
    ("[bogus]\nx = 1\n" + GRID, "top level key 'bogus' is unknown"),
    (GRID.replace('method = "grid"', 'method = "sobol"'), "[study] key 'method' = 'sobol' is unknown"),
    (GRID.replace('method = "grid"', 'method = "grid"\nworkers = 3'), "[study] key 'workers' is unknown"),
    (GRID.replace('design = "{design}"', 'design = "nope.toml"'), "[study] key 'design': design file"),
    (GRID.replace('key = "controller.Kp"', 'key = "controller.Kq"'), "[[axis]] 1: unknown design key 'controller.Kq'"),
    (GRID.replace('key = "controller.Kp"', 'key = "x0"'), "key 'x0' is ambiguous"),
    (GRID.replace("values = [2e6, 5e6]", "values = []"), "axis 'controller.Kp': values is empty"),
    (GRID.replace("values = [2e6, 5e6]", "values = [2e6, -5e6]"),
     "axis 'controller.Kp' value -5000000.0: ") ,
    (GRID.replace("values = [2e6, 5e6]", "values = [2e6, 5e6]\nnum = 3"), "give either values or min/max"),
    (GRID.replace("values = [2e6, 5e6]", "min = 5e6\nmax = 2e6\nnum = 2"), "min = 5e+06 must not exceed max"),
    (GRID.replace("values = [2e6, 5e6]", 'min = 0.0\nmax = 2e6\nnum = 2\nscale = "log"'), "needs min > 0"),
    (GRID.replace("values = [2e6, 5e6]", "min = 1e6\nmax = 2e6"), "needs num = N points"),
    (GRID.replace('method = "grid"', 'method = "lhs"').replace("values = [2e6, 5e6]", "min = 1e6\nmax = 2e6"),
     "[study] key 'samples' is missing"),
    (GRID.replace('key = "delta_v"', 'key = "controller.Kp"'), "axis 'controller.Kp' is given twice"),
    (GRID.replace('"scenario.duration" = 0.5', '"controller.Kp" = 1e6'), "is also in [set]"),
    (GRID.replace('"scenario.duration" = 0.5', '"scenario.duration" = -1.0'),
     "[set]: ") ,
    (GRID.split("[[axis]]")[0], "no axes: add at least one [[axis]]"),
    (GRID.replace('key = "delta_v"\nvalues = [0.5, 0.9]', 'key = "options.velocity_lowpass_hz"\nvalues = [20.0, 6000.0]'),
     "is not below the Nyquist frequency"),
    (GRID.replace('key = "delta_v"\nvalues = [0.5, 0.9]', 'key = "uncertainty.M2"\nvalues = [1.0, 0.0]'),
     "[uncertainty] key 'M2' must be > 0"),
    (GRID.replace("values = [2e6, 5e6]", 'values = ["fast"]'), "values must be numbers"),
]


@pytest.mark.parametrize("text, message", BAD, ids=[m[:40] for _, m in BAD])
def test_bad_study_files_exit_2_naming_the_key(tmp_path, data_dir, capsys, text, message):
    study = write_study(tmp_path, data_dir, text)
    out = tmp_path / "out"
    assert main(["sweep", str(study), "--out", str(out), "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("telemicro-design sweep: error: ") and str(study) in err and message in err, err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


def test_bad_values_name_the_design_validators_reason(tmp_path, data_dir):
    study = write_study(tmp_path, data_dir, GRID.replace("values = [2e6, 5e6]", "values = [2e6, -5e6]"))
    with pytest.raises(StudyError, match=r"axis 'controller.Kp' value -5000000.0: .*\[controller\] key 'Kp' must be > 0"):
        load_study(study)


def test_missing_and_non_toml_study_files(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "study file" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_bytes(b"[study\n")
    assert main(["sweep", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "not valid TOML" in capsys.readouterr().err


def test_cli_sweep_on_a_dask_scheduler(tmp_path, data_dir, dask_client, capsys, grid_runs):
    study = write_study(tmp_path, data_dir)
    out = tmp_path / "cli_dask"
    assert main(["sweep", str(study), "--out", str(out), "--scheduler", dask_client.scheduler.address,
                 "--no-figures"]) == 0
    assert "on dask with 2 worker(s)" in capsys.readouterr().out
    # the same table as the local pool's run of the same study
    assert (out / "results.csv").read_bytes() == (grid_runs[1]["pool"][1] / "results.csv").read_bytes()
    assert main(["sweep", str(study), "--out", str(tmp_path / "x"), "--scheduler", "tcp://127.0.0.1:1",
                 "--workers", "2"]) == 2
    assert "with --scheduler the Dask workers decide" in capsys.readouterr().err


FAMILY_GRID = """
[study]
design = "{design}"
method = "grid"

[set]
"scenario.duration" = 0.2

[[axis]]
key = "uncertainty.K_quad"
values = [1e-4, 1e-3]
"""


def test_a_family_members_extra_believed_values_are_study_keys(tmp_path, data_dir):
    """Issue 15: a member's own names (here the believed K_quad of data/designs/family_example.toml)
    are axes like the paper's; K_quad = 1e-3 N/V^2 turns phi over at -109.7 V inside +-150 V, so the
    believed actuator_invertible row fails there with the gate's own margin."""
    p = tmp_path / "family.toml"
    p.write_text(FAMILY_GRID.format(design=data_dir / "designs" / "family_example.toml"))
    study = load_study(p)
    assert study.keys == ["uncertainty.K_quad"] and [d.believed["K_quad"] for d in study.designs] == [1e-4, 1e-3]
    res = run_sweep(study, tmp_path / "out", SerialExecutor(), figures=False)
    assert [r["gate_passed"] for r in res.rows] == [True, False]
    assert res.rows[1]["gate_failed"] == "actuator_invertible/believed"
    for row, design in zip(res.rows, study.designs):
        for c in all_checks(design):
            assert row[f"margin.{c.parameters}.{c.id}"] == c.margin
    assert res.rows[1]["margin.believed.actuator_invertible"] < 0 < res.rows[0]["margin.believed.actuator_invertible"]


def test_a_family_key_on_the_papers_slave_is_refused_naming_it(tmp_path, data_dir):
    p = tmp_path / "paper.toml"
    p.write_text(FAMILY_GRID.format(design=data_dir / "designs" / DESIGN))
    with pytest.raises(StudyError, match=r"axis 'uncertainty.K_quad': .*\[uncertainty\] has no 'K_quad': the design's "
                                         r"slave \(.*\) is not a family member with it"):
        load_study(p)
