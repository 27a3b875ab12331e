"""A lab engineer's own files: a logger's names and units, MATLAB structs, iddata, v7.3 -- and the
unit mistakes that must stop before a fit."""
import json
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.io import savemat

from telemicro_id.experiments import ExperimentError, PlausibilityWarning, load_experiment, save_experiment

TOOL = [sys.executable, "-m", "telemicro_id.cli"]
T = np.arange(0.0, 0.5, 1e-3)                     # 1 kHz, 0.5 s
V = 10.0 * np.sin(2 * np.pi * 4.0 * T)             # V
X_UM = 50.0 + 40.0 * np.sin(2 * np.pi * 4.0 * T - 0.3)  # position in um
LOGGER = {"time": "t_ms", "voltage": "u_piezo_V", "position": "x_um"}


def _logger_csv(tmp, sidecar=None, name="log", bom=False):
    path = tmp / f"{name}.csv"
    rows = np.column_stack([T * 1e3, V, X_UM, 25.0 + 0 * T])
    text = "t_ms,u_piezo_V,x_um,temp_C\n" + "\n".join(",".join(f"{v:.10g}" for v in r) for r in rows) + "\n"
    path.write_bytes((b"\xef\xbb\xbf" if bom else b"") + text.encode())
    if sidecar is not None:
        path.with_suffix(".json").write_text(json.dumps(sidecar))
    return path


def _run(*args, cwd=None):
    return subprocess.run([*TOOL, *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=120)


def test_logger_file_with_columns_and_units_is_read_in_si(tmp_path):
    f = _logger_csv(tmp_path, {"kind": "slave_sine", "columns": LOGGER,
                               "units": {"time": "ms", "position": "um", "temp_C": "degC"}}, bom=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PlausibilityWarning)
        e = load_experiment(f)
    assert e.sample_time == pytest.approx(1e-3, rel=1e-9) and e.duration == pytest.approx(0.5)
    np.testing.assert_allclose(e.measurement, X_UM * 1e-6, rtol=1e-9)
    np.testing.assert_allclose(e.voltage, V, rtol=1e-9, atol=1e-12)
    assert list(e.extra) == ["temp_C"] and e.extra_units == {"temp_C": "degC"} and e.implausible == ()
    assert e.sources["position"].column == "x_um" and e.sources["position"].factor == 1e-6
    # written back, it is an ordinary SI experiment under our names
    again = load_experiment(save_experiment(e, tmp_path / "si.csv"))
    np.testing.assert_allclose(again.measurement, e.measurement, rtol=1e-9)
    meta = json.loads((tmp_path / "si.json").read_text())
    assert "columns" not in meta and meta["units"]["position"] == "m" and meta["units"]["time"] == "s"


def test_the_same_as_command_line_options_and_show_prints_si(tmp_path):
    f = _logger_csv(tmp_path, {"kind": "slave_sine"})
    opts = ["--column", "time=t_ms", "--column", "voltage=u_piezo_V", "--column", "position=x_um",
            "--unit", "time=ms", "--unit", "position=µm"]
    p = _run("show", f, *opts)
    assert p.returncode == 0 and p.stderr == "", p.stderr
    assert "position   <- 'x_um' [µm] x 1e-06 (--unit)" in p.stdout
    assert "500 samples at 1 kHz (Ts 1 ms), 0.5 s" in p.stdout
    assert "position 10 µm ... 90 µm" in p.stdout, p.stdout
    rows = json.loads(_run("show", f, *opts, "--json").stdout)
    assert rows[0]["columns"]["time"] == {"column": "t_ms", "unit": "ms", "factor_to_si": 1e-3, "unit_from": "option"}
    assert rows[0]["position_range"] == pytest.approx([10e-6, 90e-6], rel=1e-3)


def test_units_left_out_are_stopped_before_a_fit(tmp_path):
    """The issue's case: ms and um left as they are -- the time unit is caught by sample_time, the
    stroke by plausibility: show warns, fit and validate refuse (exit 2) without fitting."""
    f = _logger_csv(tmp_path, {"kind": "slave_sine", "sample_time": 1e-3, "columns": LOGGER})
    p = _run("show", f)
    assert p.returncode == 2 and p.stderr.count("\n") == 1
    assert ("the time column 't_ms' steps by 1 s (read in s) but sample_time is 0.001 s, a factor 1000: is the "
            "time column in ms? give \"units\": {\"time\": \"ms\"} or --unit time=ms") in p.stderr
    p = _run("show", f, "--unit", "time=ms")
    assert p.returncode == 0
    assert "warning: " in p.stderr and "position spans 80 m peak to peak, beyond a piezo stage's stroke (1 mm" in p.stderr
    assert "column 'x_um' read in m (no unit given: SI assumed), but its name says um" in p.stderr
    out = tmp_path / "p.json"
    p = _run("fit", f, "--unit", "time=ms", "--out", out)
    assert p.returncode == 2 and not out.exists()
    last = p.stderr.strip().splitlines()[-1]
    assert last.startswith("telemicro-id fit: error: ") and "pass --accept-implausible" in last, last
    params = Path(__file__).resolve().parents[1] / "data" / "parameters" / "slave.json"
    p = _run("validate", params, f, "--unit", "time=ms")
    assert p.returncode == 2 and "NRMSE" not in p.stdout
    p = _run("validate", params, f, "--unit", "time=ms", "--unit", "position=um", "--json")
    assert p.returncode == 0 and json.loads(p.stdout)[0]["samples"] == 500


def test_no_sidecar_sample_time_a_slow_time_axis_is_implausible(tmp_path):
    f = _logger_csv(tmp_path, {"kind": "slave_sine", "columns": LOGGER, "units": {"position": "um"}})
    with pytest.warns(PlausibilityWarning) as caught:
        e = load_experiment(f)
    assert e.sample_time == pytest.approx(1.0) and len(e.implausible) == 2 == len(caught)
    assert "column 't_ms' read in s (no unit given: SI assumed), but its name says ms" in str(caught[0].message)
    assert ("sample time 1 s (1 Hz) is too slow to show the stage's dynamics (>= 100 Hz expected): column 't_ms' "
            "read in s (no unit given: SI assumed); milliseconds? give \"units\": {\"time\": \"ms\"}") in str(caught[1].message)


BAD = {
    "unknown unit": ({"units": {"position": "inch"}}, [],
                     "log.json: units key 'position': unknown unit 'inch'; allowed position: m/mm/um/µm/μm/nm"),
    "unit of another quantity": ({"units": {"time": "V"}}, [],
                                 "units key 'time': 'V' is a unit of voltage, not of time; allowed time: s/ms/us"),
    "mapping to a missing column": ({"columns": {**LOGGER, "position": "x_nm"}}, [],
                                    "log.json: columns key 'position': the file has no column 'x_nm'; its columns "
                                    "are ['t_ms', 'u_piezo_V', 'x_um', 'temp_C']"),
    "mapping of a name we do not know": ({"columns": {**LOGGER, "pos": "x_um"}}, [],
                                         "columns key 'pos': not one of our columns; map one of ['time', 'voltage', "
                                         "'angle', 'position', 'force', 'reference']"),
    "conflicting units, sidecar and option": ({"units": {"position": "um", "time": "ms"}}, ["--unit", "position=mm"],
                                              "conflicting units for 'position': log.json: units key 'position' says "
                                              "'um', --unit 'position' says 'mm': give one"),
    "conflicting units, two keys": ({"units": {"position": "um", "x_um": "nm"}}, [],
                                    "conflicting units for 'position': log.json: units key 'position' says 'um', "
                                    "log.json: units key 'x_um' says 'nm'"),
    "conflicting columns": ({}, ["--column", "position=temp_C"],
                            "conflicting columns for 'position': log.json: columns key 'position' says 'x_um', "
                            "--column 'position' says 'temp_C'"),
    "units not a mapping": ({"units": ["um"]}, [], "log.json: 'units' must map names to strings"),
    "option without =": ({}, ["--unit", "position"], "--unit 'position': expected NAME=VALUE, e.g. --unit position=um"),
    "conflicting kinds": ({}, ["--kind", "slave_step"], "conflicting kinds: the metadata says 'slave_sine', --kind "
                                                       "says 'slave_step': give one"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_mapping_exits_2_naming_the_key(case, tmp_path):
    extra, opts, text = BAD[case]
    sidecar = {"kind": "slave_sine", "columns": LOGGER, "units": {"time": "ms"}, **extra}
    f = _logger_csv(tmp_path, sidecar)
    before = f.read_bytes()
    p = _run("show", f, *opts)
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert text in p.stderr.replace(f"{tmp_path}/", ""), p.stderr
    assert f.read_bytes() == before


def test_a_cut_last_row_is_dropped_with_a_warning(tmp_path):
    f = _logger_csv(tmp_path, {"kind": "slave_sine", "columns": LOGGER, "units": {"time": "ms", "position": "um"}})
    f.write_text(f.read_text() + "500,1.2")  # a writer killed mid-row
    with pytest.warns(UserWarning, match=r"log.csv: the last row \(502\) is cut \(2 of 4 fields, no end of line\)"):
        e = load_experiment(f)
    assert len(e) == 500


def test_the_fast_reader_names_the_bad_cell(tmp_path):
    f = _logger_csv(tmp_path, {"kind": "slave_sine", "columns": LOGGER})
    lines = f.read_text().splitlines()
    lines[40] = lines[40].replace(",", ",,", 1)
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(ExperimentError, match=r"log.csv: row 41 has 5 fields, the header has 4"):
        load_experiment(f)
    lines[40] = "0.039,1.0,abc,25"
    f.write_text("\n".join(lines) + "\n")
    with pytest.raises(ExperimentError, match=r"log.csv: row 41, column 'x_um': 'abc' is not a number"):
        load_experiment(f)


# ------------------------------------------------------------------------------------------- MATLAB

def test_matlab_struct_saved_the_usual_way(tmp_path):
    """``exp.time = ...; exp.kind = 'slave_sine'; save x.mat exp`` -- one struct variable."""
    f = tmp_path / "x.mat"
    savemat(f, {"exp": {"t": T * 1e3, "voltage": V, "q_um": X_UM, "kind": "slave_sine",
                        "columns": {"time": "t", "position": "q_um"}, "units": {"time": "ms", "position": "um"}}})
    e = load_experiment(f)
    assert e.kind == "slave_sine" and e.sample_time == pytest.approx(1e-3)
    np.testing.assert_allclose(e.measurement, X_UM * 1e-6, rtol=1e-12)


def test_iddata_style_y_u_ts(tmp_path):
    f = tmp_path / "id.mat"
    savemat(f, {"y": X_UM.reshape(-1, 1), "u": V.reshape(-1, 1), "Ts": 1.0, "TimeUnit": "milliseconds",
                "OutputUnit": "um", "InputUnit": "V"})
    e = load_experiment(f)  # the output's unit says it is the slave
    assert e.kind == "slave_response" and e.sample_time == pytest.approx(1e-3) and len(e) == len(T)
    np.testing.assert_allclose(e.measurement, X_UM * 1e-6, rtol=1e-12)
    np.testing.assert_allclose(e.time, T, atol=1e-12)
    bare = tmp_path / "bare.mat"
    savemat(bare, {"y": X_UM * 1e-6, "u": V, "Ts": 1e-3})
    with pytest.raises(ExperimentError, match=r"bare.mat: an iddata-style file \(y, u, Ts\) does not say which "
                                              r"model it is: give its kind .* or with --kind"):
        load_experiment(bare)
    assert load_experiment(bare, kind="slave_sine").measurement[0] == pytest.approx(X_UM[0] * 1e-6)
    p = _run("show", bare, "--kind", "slave_sine")
    assert p.returncode == 0 and "position   <- 'y' [m]" in p.stdout, p.stderr


def test_iddata_struct_from_matlab_struct_of_an_iddata(tmp_path):
    """``s = struct(data)`` of an iddata: OutputData, InputData, Ts, Tstart."""
    f = tmp_path / "s.mat"
    savemat(f, {"s": {"OutputData": np.degrees(T), "InputData": V, "Ts": 1e-3, "Tstart": 2.0,
                      "OutputUnit": "deg", "kind": "master_response"}})
    e = load_experiment(f)
    assert e.kind == "master_response" and e.time[0] == pytest.approx(2.0)
    np.testing.assert_allclose(e.measurement, T, rtol=1e-12)


def _h5_char(f, name, text):
    d = f.create_dataset(name, data=np.array([[ord(c)] for c in text], dtype=np.uint16))
    d.attrs["MATLAB_class"] = np.bytes_(b"char")
    d.attrs["MATLAB_int_decode"] = np.int32(2)


def _h5_double(f, name, values):
    d = f.create_dataset(name, data=np.atleast_2d(np.asarray(values, float)))  # 1 x N row (MATLAB N x 1, transposed)
    d.attrs["MATLAB_class"] = np.bytes_(b"double")


def _v73(path, build):
    """A MATLAB v7.3 file as MATLAB writes it: HDF5 after a 512-byte header, MATLAB_class attributes."""
    h5py = pytest.importorskip("h5py")
    with h5py.File(path, "w", userblock_size=512) as f:
        build(f)
    with open(path, "r+b") as fh:
        fh.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Mon Jan  1 00:00:00 2029 HDF5 schema 1.00 .")


def test_v73_variables_and_struct(tmp_path):
    def flat(f):
        _h5_double(f, "time", T)
        _h5_double(f, "voltage", V)
        _h5_double(f, "position", X_UM * 1e-6)
        _h5_char(f, "kind", "slave_sine")
        _h5_double(f, "sample_time", [[1e-3]])
    e = load_experiment(_v73(tmp_path / "flat.mat", flat) or tmp_path / "flat.mat")
    assert e.kind == "slave_sine" and len(e) == len(T)
    np.testing.assert_allclose(e.measurement, X_UM * 1e-6, rtol=1e-12)

    def struct(f):
        g = f.create_group("exp")
        g.attrs["MATLAB_class"] = np.bytes_(b"struct")
        _h5_double(g, "t_ms", T * 1e3)
        _h5_double(g, "voltage", V)
        _h5_double(g, "x_um", X_UM)
        _h5_char(g, "kind", "slave_sine")
        u = g.create_group("units")
        u.attrs["MATLAB_class"] = np.bytes_(b"struct")
        _h5_char(u, "t_ms", "ms")
        _h5_char(u, "x_um", "um")
        c = g.create_group("columns")
        c.attrs["MATLAB_class"] = np.bytes_(b"struct")
        _h5_char(c, "time", "t_ms")
        _h5_char(c, "position", "x_um")
    _v73(tmp_path / "struct.mat", struct)
    e = load_experiment(tmp_path / "struct.mat")
    assert e.sample_time == pytest.approx(1e-3)
    np.testing.assert_allclose(e.measurement, X_UM * 1e-6, rtol=1e-12)


def test_unreadable_matlab_content_is_named(tmp_path):
    f = tmp_path / "m.mat"
    savemat(f, {"time": T, "voltage": np.column_stack([V, V]), "position": X_UM, "kind": "slave_sine"})
    with pytest.raises(ExperimentError, match=r"m.mat: variable 'voltage' is a 500x2 matrix: save each signal"):
        load_experiment(f)
    (tmp_path / "two.mat").unlink(missing_ok=True)
    savemat(tmp_path / "two.mat", {"a": {"time": T}, "b": {"time": T}})
    with pytest.raises(ExperimentError, match=r"two.mat: holds several structs \['a', 'b'\]"):
        load_experiment(tmp_path / "two.mat")
    (tmp_path / "bad73.mat").write_bytes(b"\0" * 512 + b"\x89HDF\r\n\x1a\n" + b"\0" * 64)
    with pytest.raises(ExperimentError, match=r"bad73.mat: cannot read as a MATLAB v7.3 \(HDF5\) .mat file"):
        load_experiment(tmp_path / "bad73.mat")


# ------------------------------------------------------------------------------ the API and the CLI

def test_fit_infers_the_model_logs_progress_and_quiet_silences_it(tmp_path, data_dir):
    step = data_dir / "experiments" / "master_step_24V.csv"
    base = ["fit", step, "--fix", "J=0.35e-4", "--fix", "L_eff=0.15"]
    p = _run(*base, "--out", tmp_path / "m.json")
    assert p.returncode == 0, p.stderr
    assert json.loads((tmp_path / "m.json").read_text())["model"] == "master"
    assert "[fit] iter   0  cost" in p.stderr  # progress: the estimation's log records on stderr
    q = _run(*base, "--out", tmp_path / "q.json", "--quiet")
    assert q.returncode == 0 and q.stderr == "", q.stderr
    mixed = _run("fit", step, data_dir / "experiments" / "slave_sine_1Hz.csv", "--out", tmp_path / "x.json")
    assert mixed.returncode == 2 and "the files belong to different models" in mixed.stderr
    assert "master_step_24V.csv: master_step -> master" in mixed.stderr and not (tmp_path / "x.json").exists()


def test_python_api_returns_figures_and_leaves_the_backend(data_dir, caplog):
    import logging

    import matplotlib
    from matplotlib.figure import Figure

    import telemicro_id
    from telemicro_id import fit, plot_fit, validate

    backend = matplotlib.get_backend()
    with caplog.at_level(logging.INFO, logger="telemicro_id"):
        res = fit(data_dir / "experiments" / "master_step_24V.csv", fix={"J": 0.35e-4, "L_eff": 0.15})
    assert any("iter" in r.getMessage() for r in caplog.records if r.name == "telemicro_id.estimation")
    assert res.params["a"] == pytest.approx(67.0, rel=0.01)  # Table I: a = 67
    fig = plot_fit(res)
    assert isinstance(fig, Figure) and matplotlib.get_backend() == backend
    assert fig.axes[0].get_ylabel() == "angle [rad]" and fig.axes[0].get_xlabel() == "time [s]"
    rows = validate(res.params, data_dir / "experiments" / "master_step_24V.csv")
    assert rows[0]["nrmse"] < 0.01
    assert telemicro_id.__version__ == "0.1.0" and "linearize" in dir(telemicro_id)
