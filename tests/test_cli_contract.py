"""One CLI contract across the three tools (issue 12 item 8): bad input exits 2 with one line on
stderr that names the file or field and the fix, never a traceback; an existing result is never
silently replaced; nothing is left written when a later step of the same command fails.

Table-driven: one row per failure, each run as a user would (the console command, a subprocess),
except the two file-system rows that have to make the operating system refuse a write: a
read-only directory (as root, which this CI is, permissions do not bind, so there the refusal the
kernel gives a normal user, EACCES, is raised for that directory only) and a full disk (a file-size
limit, RLIMIT_FSIZE, makes the kernel refuse the write with EFBIG in a subprocess).
"""
import errno
import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from telemicro_contract.cli import run_command
from telemicro_contract.errors import InputError, OutputError, SolverError
from telemicro_contract.io import Outputs, atomic_write

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
STEP = ROOT / "data" / "experiments" / "master_step_24V.csv"
DESIGN = ROOT / "data" / "designs" / "corrected_table_iv.toml"


def _tool(name):
    exe = BIN / name
    return str(exe) if exe.is_file() else shutil.which(name)


def _csv(tmp, name, data: bytes):
    p = tmp / f"{name}.csv"
    p.write_bytes(data)
    (tmp / f"{name}.json").write_text('{"kind": "master_step", "sample_time": 1e-4}')
    return p


def _design(tmp, old, new, name="d.toml"):
    text = DESIGN.read_text()
    assert old in text
    p = tmp / name
    p.write_text(text.replace(old, new, 1))
    return p


def _setup_non_utf8(tmp):
    return [_tool("telemicro-id"), "show", str(_csv(tmp, "latin1", "time,voltage,angle\n0,1,0\n1e-4,2,\xb0\n".encode("latin-1")))]


def _setup_huge_field(tmp):
    body = b"time,voltage,angle\n0,1,0\n1e-4," + b"7" * (50 * 2**20) + b",0\n"
    return [_tool("telemicro-id"), "show", str(_csv(tmp, "huge", body))]


def _setup_binary_toml(tmp):
    p = tmp / "binary.toml"
    p.write_bytes(bytes(range(256)) * 4)
    return [_tool("telemicro-design"), "check", str(p)]


def _setup_sample_time(tmp):
    return [_tool("telemicro-design"), "check", str(_design(tmp, "sample_time = 1e-4", "sample_time = 10"))]


def _setup_sample_time_runtime(tmp):
    return [_tool("telemicro-runtime"), "generate", str(_design(tmp, "sample_time = 1e-4", "sample_time = 10")),
            "--out", str(tmp / "gen")]


def _setup_fit_existing(tmp):
    out = tmp / "master.json"
    out.write_text('{"an": "earlier result"}\n')
    return [_tool("telemicro-id"), "fit", str(STEP), "--model", "master", "--fix", "J=0.35e-4", "--fix", "L_eff=0.15",
            "--quiet", "--out", str(out)]


def _setup_suggest_existing(tmp):
    out = tmp / "suggested.toml"
    out.write_text("# an earlier suggestion\n")
    return [_tool("telemicro-design"), "check", str(ROOT / "data" / "designs" / "paper_table_iv.toml"),
            "--suggest", str(out)]


#: id -> (setup(tmp) -> argv, expected exit, text the one line must hold, files that must keep their content)
CASES = {
    "non-UTF-8 CSV": (_setup_non_utf8, 2, r"latin1.csv: not a UTF-8 text CSV file (byte 0xb0 at offset 32): save it as UTF-8", ()),
    "50 MB field": (_setup_huge_field, 2, "huge.csv: column 'voltage' is not finite (NaN or inf) at row 3", ()),
    "binary TOML": (_setup_binary_toml, 2, "binary.toml: not a UTF-8 text TOML file (byte 0x80 at offset 128): save it as UTF-8", ()),
    "sample_time = 10 (check)": (_setup_sample_time, 2, "d.toml: top level key 'sample_time' = 10.0 s is not a controller "
                                 "period: expected 0 < Ts < 1 s", ()),
    "sample_time = 10 (generate)": (_setup_sample_time_runtime, 2, "top level key 'sample_time' = 10.0 s is not a controller period", ()),
    "fit --out existing.json": (_setup_fit_existing, 2, "master.json exists (an earlier result): pass --force to replace it, "
                                "or choose another name", ("master.json",)),
    "check --suggest existing.toml": (_setup_suggest_existing, 2, "suggested.toml exists (an earlier result): pass --force",
                                      ("suggested.toml",)),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_exits_2_with_one_line(case, tmp_path):
    setup, code, text, kept = CASES[case]
    argv = setup(tmp_path)
    before = {k: (tmp_path / k).read_bytes() for k in kept}
    proc = subprocess.run(argv, capture_output=True, text=True, cwd=tmp_path, timeout=120)
    err = proc.stderr.strip()
    assert proc.returncode == code, err
    assert "Traceback" not in proc.stderr and len(err.splitlines()) == 1, err
    assert ": error: " in err and text in err, err
    for k, content in before.items():
        assert (tmp_path / k).read_bytes() == content
    assert not [p for p in tmp_path.rglob(".*.tmp*")], "a temporary file was left behind"


def test_fit_with_force_replaces_and_a_failing_plot_leaves_nothing(tmp_path, capsys, monkeypatch):
    """--force replaces the earlier result; when the figure fails after the fit (here the disk
    fills while it is written), neither the JSON nor the figure is left (the earlier result stays);
    a figure format matplotlib cannot write is refused before the fit."""
    import telemicro_id.fitplots
    from telemicro_id.cli import main

    out = tmp_path / "master.json"
    out.write_text('{"an": "earlier result"}\n')
    args = ["fit", str(STEP), "--model", "master", "--fix", "J=0.35e-4", "--fix", "L_eff=0.15", "--quiet",
            "--out", str(out)]
    assert main(args + ["--plot", str(tmp_path / "fig.unknownformat"), "--force"]) == 2
    err = capsys.readouterr().err
    assert "--plot" in err and "fig.unknownformat: matplotlib cannot write '.unknownformat'" in err, err

    def save_fills_the_disk(fig, path):
        Path(path).write_bytes(b"\x89PNG partial")
        raise OSError(errno.ENOSPC, "No space left on device", str(path))
    monkeypatch.setattr(telemicro_id.fitplots, "save_figure", save_fills_the_disk)
    assert main(args + ["--plot", str(tmp_path / "fig.png"), "--force"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and f"{tmp_path / 'fig.png'}: cannot write (No space left on device)" in err, err
    assert out.read_text() == '{"an": "earlier result"}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["master.json"]
    monkeypatch.undo()
    assert main(args + ["--plot", str(tmp_path / "fig.png"), "--force"]) == 0
    assert json.loads(out.read_text())["model"] == "master" and (tmp_path / "fig.png").stat().st_size > 1000


def _deny_writes_in(directory, monkeypatch):
    """Make the kernel's answer for a read-only directory hold as root too: EACCES on creating a
    file there, through any of Python's ways of opening one."""
    import builtins
    import io

    def inside(path):
        return isinstance(path, (str, os.PathLike)) and os.path.dirname(os.path.abspath(path)) == str(directory)

    def deny(path):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))

    real_os, real_io = os.open, io.open

    def fake_os(path, flags, *a, **k):
        return deny(path) if inside(path) and flags & os.O_CREAT else real_os(path, flags, *a, **k)

    def fake_io(file, mode="r", *a, **k):
        return deny(file) if inside(file) and set(mode) & set("wxa") else real_io(file, mode, *a, **k)
    monkeypatch.setattr(os, "open", fake_os)
    monkeypatch.setattr(io, "open", fake_io)
    monkeypatch.setattr(builtins, "open", fake_io)


def test_read_only_output_directory_exits_2(tmp_path, monkeypatch, capsys):
    from telemicro_design.cli import main

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    if os.geteuid() == 0:
        _deny_writes_in(ro, monkeypatch)
    try:
        rc = main(["check", str(ROOT / "data" / "designs" / "paper_table_iv.toml"), "--suggest", str(ro / "s.toml")])
    finally:
        ro.chmod(0o755)
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert f"{ro / 's.toml'}: cannot write (Permission denied): it is not accessible: choose a writable directory" in err
    assert list(ro.iterdir()) == []


def test_full_output_directory_exits_2_and_leaves_nothing(tmp_path):
    """A write the kernel refuses for lack of room (EFBIG under a 512-byte file-size limit): exit 2,
    the file named, nothing half-written left."""
    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (512, 512))

    out = tmp_path / "s.toml"
    proc = subprocess.run([_tool("telemicro-design"), "check", str(ROOT / "data" / "designs" / "paper_table_iv.toml"),
                           "--suggest", str(out)], capture_output=True, text=True, preexec_fn=limit, timeout=120)
    err = proc.stderr.strip()
    assert proc.returncode == 2 and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert f"{out}: cannot write (File too large): free space on that disk or write somewhere else" in err
    assert list(tmp_path.iterdir()) == []


def test_outputs_commit_together_or_not_at_all(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.png"
    with pytest.raises(RuntimeError):
        with Outputs([a, b]) as outs:
            outs.path(a).write_text("1")
            raise RuntimeError("the second step fails")
    assert list(tmp_path.iterdir()) == []
    with Outputs([a, b]) as outs:
        outs.path(a).write_text("1")
        outs.path(b).write_text("2")
    assert (a.read_text(), b.read_text()) == ("1", "2")
    with pytest.raises(OutputError, match=r"a.json exists \(an earlier result\): pass --force"):
        Outputs([a])
    Outputs([a, None], force=True)
    atomic_write(a, "3")
    assert a.read_text() == "3" and sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.png"]


def test_an_output_in_a_missing_folder_is_refused_before_the_work(tmp_path):
    """``Outputs`` checks the folders when it is made, as it checks an earlier result: ``fit --out`` into a
    mistyped folder failed only after the whole fit (20 s on a 0.2 s step)."""
    with pytest.raises(OutputError, match=r"its directory .*nowhere does not exist: create it"):
        Outputs([tmp_path / "nowhere" / "fit.json"])
    proc = subprocess.run([_tool("telemicro-id"), "fit", str(ROOT / "data" / "experiments" / "slave_sine_1Hz.csv"),
                           "--out", str(tmp_path / "nowhere" / "fit.json")], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "does not exist: create it or give another path" in proc.stderr
    assert "solver:" not in proc.stdout + proc.stderr and list(tmp_path.iterdir()) == []


def test_run_command_maps_the_error_kinds(capsys):
    def raises(exc):
        raise exc
    assert run_command("p", "c", raises, InputError("f.csv: bad\nsecond line")) == 2
    assert capsys.readouterr().err == "p c: error: f.csv: bad; second line\n"
    assert run_command("p", "c", raises, SolverError("no convergence")) == 1
    assert run_command("p", "c", raises, FileNotFoundError(errno.ENOENT, "No such file or directory", "x.toml")) == 2
    assert "x.toml: cannot access (No such file or directory): the file or its directory does not exist" in capsys.readouterr().err
    with pytest.raises(ZeroDivisionError):  # a bug is not bad input: it is not hidden
        run_command("p", "c", lambda: 1 / 0)


def test_every_error_class_derives_from_the_two_bases():
    import importlib
    import inspect
    import pkgutil

    from telemicro_contract.errors import TelemicroError, TelemicroWarning

    found = []
    for pkg in ("telemicro_contract", "telemicro_id", "telemicro_design", "telemicro_runtime"):
        mod = importlib.import_module(pkg)
        for info in pkgutil.walk_packages(mod.__path__, pkg + "."):
            m = importlib.import_module(info.name)
            for name, obj in vars(m).items():
                if inspect.isclass(obj) and issubclass(obj, Exception) and obj.__module__ == m.__name__:
                    found.append(obj)
                    assert (issubclass(obj, (InputError, SolverError)) or obj is TelemicroError
                            or issubclass(obj, TelemicroWarning)), obj
    assert len(found) >= 17
