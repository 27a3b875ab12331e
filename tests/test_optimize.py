"""telemicro-design optimize: the result passes the gate and tracks no worse; bad requests exit 2."""
import pytest

from telemicro_design.cli import main
from telemicro_design.design import load_design, save_design
from telemicro_design.passivity import check_design
from telemicro_design.studies.optimize import OptimizeError, optimize_design


@pytest.fixture(scope="module")
def short_table_iv(tmp_path_factory, data_dir):
    """Table IV as printed (fails delta_v (43)) with a 0.5 s scenario."""
    d = load_design(data_dir / "designs" / "paper_table_iv.toml").replace(scenario={"duration": 0.5})
    p = tmp_path_factory.mktemp("opt") / "table_iv_short.toml"
    save_design(d, p)
    return p


def test_optimum_passes_the_gate_and_tracks_better(short_table_iv, tmp_path, capsys):
    start = load_design(short_table_iv)
    assert not check_design(start, suggest=False).passed
    out = tmp_path / "best.toml"
    assert main(["optimize", str(short_table_iv), "--vary", "Kp,delta_v", "--out", str(out),
                 "--max-evals", "14"]) == 0
    text = capsys.readouterr().out
    assert "fails the gate" in text and "gate: passes every check" in text
    best = load_design(out)
    assert check_design(best, suggest=False).passed
    assert main(["check", str(out)]) == 0
    head = out.read_text().splitlines()[:4]
    assert head[0].startswith("# written by telemicro-design optimize")
    before, after = (float(x) for x in head[1].split(": ")[1].split(" (")[0].split(" -> "))
    assert after < before
    assert best.controller["delta_v"] < 0.823 and best.controller["Kp"] != start.controller["Kp"]
    # everything else is the start's
    assert best.controller["epsilon"] == start.controller["epsilon"] and best.flywheels == start.flywheels


def test_robust_keeps_every_check_with_every_sample(short_table_iv):
    start = load_design(short_table_iv).replace(controller={"delta_v": 0.8})
    res = optimize_design(start, ["Kv", "delta_v"], robust=2, spread=0.2, max_evals=8)
    assert res.evaluations >= 6 and res.start_passes and res.objective <= res.start_objective
    from telemicro_design.closed_loop import believed_samples

    for b in believed_samples(start, 2, spread=0.2, seed=0):
        assert check_design(res.design.replace(believed=b), suggest=False).passed


@pytest.mark.parametrize("args, message", [
    (["--vary", "Kq"], "unknown design key 'Kq'"),
    (["--vary", "x0"], "key 'x0' is ambiguous"),
    (["--vary", "K_L_des"], "the start value 0.0 is not a positive number"),
    (["--vary", "Kp,Kp"], "names a key twice"),
    (["--vary", "Kp", "--objective", "speed"], "--objective 'speed' is unknown"),
    (["--vary", "Kp", "--objective", "force_error_rms"], "the scenario has no contact"),
    (["--vary", "Kp", "--range", "1"], "--range 1.0: must be a finite factor > 1"),
    (["--vary", "Kp,Kv", "--max-evals", "3"], "needs at least 6 evaluations"),
    (["--vary", "Kp", "--duration", "-1"], "--duration -1.0: must be > 0 s"),
])
def test_bad_requests_exit_2(short_table_iv, tmp_path, capsys, args, message):
    out = tmp_path / "o.toml"
    assert main(["optimize", str(short_table_iv), "--out", str(out), *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("telemicro-design optimize: error: ") and message in err, err
    assert not out.exists()


def test_existing_output_is_not_replaced(short_table_iv, tmp_path, capsys):
    out = tmp_path / "o.toml"
    out.write_text("mine")
    assert main(["optimize", str(short_table_iv), "--vary", "Kp", "--out", str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err and out.read_text() == "mine"


def test_unknown_objective_raises_before_any_run(short_table_iv):
    with pytest.raises(OptimizeError, match="choose one of"):
        optimize_design(load_design(short_table_iv), ["Kp"], objective="nope")


def test_several_starts_run_as_tasks_and_the_best_passing_wins(short_table_iv):
    from telemicro_contract.executors import SerialExecutor

    start = load_design(short_table_iv).replace(controller={"delta_v": 0.8})
    with SerialExecutor() as ex:  # any executor: the starts are its tasks (pools: tests/test_executors.py)
        res = optimize_design(start, ["Kp", "Kv"], starts=3, max_evals=8, executor=ex)
    assert {h["start"] for h in res.history} == {0, 1, 2}
    best = min(h["objective"] for h in res.history if h["feasible"])
    assert res.objective == best <= res.start_objective
    assert check_design(res.design, suggest=False).passed
