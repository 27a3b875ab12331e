"""Experiment files: loading the shipped data, and one clear error per kind of bad file."""
import json
import shutil

import numpy as np
import pytest

from telemicro_id.experiments import ExperimentError, KINDS, load_experiment, save_experiment
from telemicro_id.synth import synth_slave_sine


@pytest.fixture
def good(tmp_path):
    """A small valid slave_sine experiment written to tmp_path/good.csv (+ .json)."""
    exp = synth_slave_sine(frequency=50.0, duration=0.01, name="good")
    return save_experiment(exp, tmp_path / "good.csv")


def _rewrite(path, edit):
    lines = path.read_text().splitlines()
    path.write_text("\n".join(edit(lines)) + "\n")


def test_shipped_experiments_load(data_dir):
    files = sorted((data_dir / "experiments").glob("*.csv"))
    kinds = {load_experiment(f).kind for f in files}
    assert kinds == {"master_step", "slave_step", "slave_sine"}
    step = load_experiment(data_dir / "experiments" / "master_step_24V.csv")
    assert step.model == "master" and step.sample_time == 1e-4 and len(step) == 2000
    assert step.metadata["synthetic"] is True


def test_roundtrip_csv_and_mat(good, tmp_path):
    a = load_experiment(good)
    m = save_experiment(a, tmp_path / "copy.mat")
    b = load_experiment(m)
    assert b.kind == a.kind and b.sample_time == a.sample_time
    np.testing.assert_allclose(b.measurement, a.measurement, rtol=1e-9)
    np.testing.assert_allclose(b.voltage, a.voltage, rtol=1e-9)


def test_segment(good):
    a = load_experiment(good)
    s = a.segment(0.002, 0.006)
    assert len(s) == 40 and s.time[0] == pytest.approx(0.002)


def test_empty_file(good):
    good.write_text("")
    with pytest.raises(ExperimentError, match=r"good.csv: file is empty"):
        load_experiment(good)


def test_header_only(good):
    _rewrite(good, lambda lines: lines[:1])
    with pytest.raises(ExperimentError, match=r"good.csv: no samples after the header"):
        load_experiment(good)


def test_missing_column(good):
    _rewrite(good, lambda lines: [",".join(l.split(",")[:2]) for l in lines])
    with pytest.raises(ExperimentError, match=r"good.csv: missing column\(s\) \['position'\] for kind 'slave_sine'"):
        load_experiment(good)


def test_unknown_kind(good):
    meta = good.with_suffix(".json")
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "kind": "slave_sinus"}))
    with pytest.raises(ExperimentError, match=r"good.csv: unknown kind 'slave_sinus'.*expected one of"):
        load_experiment(good)


def test_missing_metadata(good):
    good.with_suffix(".json").unlink()
    with pytest.raises(ExperimentError, match=r"good.json: missing metadata file"):
        load_experiment(good)


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_nan_inf(good, bad):
    def edit(lines):
        cells = lines[5].split(",")
        cells[2] = bad
        lines[5] = ",".join(cells)
        return lines
    _rewrite(good, edit)
    with pytest.raises(ExperimentError, match=r"column 'position' is not finite \(NaN or inf\) at row 6"):
        load_experiment(good)


def test_not_a_number(good):
    def edit(lines):
        lines[3] = lines[3].replace(",", ",x", 1)
        return lines
    _rewrite(good, edit)
    with pytest.raises(ExperimentError, match=r"row 4, column 'voltage': .* is not a number"):
        load_experiment(good)


def test_non_increasing_time(good):
    def edit(lines):
        lines[10], lines[11] = lines[11], lines[10]
        return lines
    _rewrite(good, edit)
    with pytest.raises(ExperimentError, match=r"time is not increasing at row 12"):
        load_experiment(good)


def test_irregular_time(good):
    def edit(lines):
        del lines[20]
        return lines
    _rewrite(good, edit)
    with pytest.raises(ExperimentError, match=r"irregular time at row 21: step 0.0002 s where sample_time is 0.0001 s"):
        load_experiment(good)


def _jitter(good, amount, every=1):
    """The time column moved by +-amount [s], alternating, on every ``every``-th row (a clock read late/early)."""
    def edit(lines):
        out = lines[:1]
        for k, line in enumerate(lines[1:]):
            c = line.split(",")
            c[0] = repr(float(c[0]) + (amount * (-1) ** k if k % every == 0 else 0.0))
            out.append(",".join(c))
        return out
    _rewrite(good, edit)


def test_jittering_timestamps_are_read_on_their_regular_clock(good):
    """A hardware-clocked DAQ logged with a PC's timestamps: every sample 15 % of Ts from its slot."""
    from telemicro_id.experiments import JitterWarning

    clean = load_experiment(good)
    _jitter(good, 0.15e-4)
    with pytest.warns(JitterWarning, match=r"the time column jitters \(\d+ steps off sample_time 0.0001 s, "
                                           r"every sample within 0.15 sample times"):
        exp = load_experiment(good)
    np.testing.assert_allclose(exp.time, clean.time, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(exp.measurement, clean.measurement)


def test_jitter_beyond_a_quarter_sample_or_a_drifting_clock_is_refused(good, tmp_path):
    _jitter(good, 0.3e-4)
    with pytest.raises(ExperimentError, match=r"irregular time .* a sample 0.3 sample times from the regular clock"):
        load_experiment(good)
    # a sample_time 1 % off the logged clock: each step is off by 1 %, the slots drift a sample in 100
    exp = synth_slave_sine(frequency=50.0, duration=0.01, name="drift")
    f = save_experiment(exp, tmp_path / "drift.csv")
    side = json.loads(f.with_suffix(".json").read_text())
    f.with_suffix(".json").write_text(json.dumps(dict(side, sample_time=1.01e-4)))
    with pytest.raises(ExperimentError, match=r"irregular time at row 3: step 0.0001 s where sample_time is 0.000101 s"):
        load_experiment(f)


def test_constant_voltage_where_excitation_is_needed(good):
    def edit(lines):
        out = [lines[0]]
        for l in lines[1:]:
            c = l.split(",")
            c[1] = "3.5"
            out.append(",".join(c))
        return out
    _rewrite(good, edit)
    with pytest.raises(ExperimentError, match=r"voltage is constant \(3.5 V\) but kind 'slave_sine' needs excitation"):
        load_experiment(good)
    # a rest record may have constant voltage
    meta = good.with_suffix(".json")
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "kind": "slave_rest"}))
    assert not KINDS["slave_rest"].needs_excitation
    assert load_experiment(good).kind == "slave_rest"


def test_ragged_row(good):
    def edit(lines):
        lines[7] = lines[7] + ",1.0"
        return lines
    _rewrite(good, edit)
    with pytest.raises(ExperimentError, match=r"row 8 has 4 fields, the header has 3"):
        load_experiment(good)


def test_unknown_suffix_and_missing_file(tmp_path):
    with pytest.raises(ExperimentError, match="no such experiment file"):
        load_experiment(tmp_path / "none.csv")
    f = tmp_path / "x.txt"
    f.write_text("time,voltage\n")
    with pytest.raises(ExperimentError, match="unknown experiment file type"):
        load_experiment(f)


def test_corrupt_mat(tmp_path):
    f = tmp_path / "bad.mat"
    f.write_bytes(b"not a mat file at all")
    with pytest.raises(ExperimentError, match=r"bad.mat: cannot read as a MATLAB .mat file"):
        load_experiment(f)


def test_save_never_leaves_half_written_files(good, tmp_path):
    a = load_experiment(good)
    before = good.read_text()
    bad = type(a)(a.name, a.kind, a.time, a.voltage, a.measurement, a.sample_time,
                  metadata={"unserialisable": object()})
    with pytest.raises(TypeError):
        save_experiment(bad, good)
    assert good.read_text() == before
    assert load_experiment(good).kind == "slave_sine"


def test_a_clipped_output_is_named_and_a_rest_or_an_encoder_is_not():
    from telemicro_id.experiments import Experiment, plausibility
    from telemicro_id.synth import synth_master_step, synth_slave_step

    loop = synth_slave_sine(frequency=1.0, duration=1.0, seed=3)
    rail = float(np.percentile(loop.measurement, 90))
    clipped = Experiment("clipped", loop.kind, loop.time, loop.voltage, np.minimum(loop.measurement, rail),
                         loop.sample_time)
    found = [f for f in plausibility(clipped) if "clipped" in f]
    assert len(found) == 1 and f"largest value {rail:.6g}" in found[0] and "--segment" in found[0], found
    # the rest before a step (exactly 0 on an encoder, or noiseless) and the quantised master encoder
    for e in (synth_slave_step(noise=0), synth_slave_step(), synth_master_step(), loop):
        assert not [f for f in plausibility(e) if "clipped" in f], e.name
