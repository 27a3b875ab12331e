"""The binary bound to its gate (issue 12, item 1): what ``generate`` seals is checked by
``build``, by ``run`` and by the binary itself.

Reproduces the issue's failures first: a generated file edited after the gate (voltage
limits, delta_v) and rebuilt with ``make`` used to run with exit 0 and ``forced: false``;
flipping ``tm_forced`` hid a ``--force`` build; a changed parameter file kept the design hash.
"""
from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from telemicro_design.design import load_design
from telemicro_runtime.build import build
from telemicro_runtime.cli import main as cli_main
from telemicro_runtime.codegen import generate
from telemicro_runtime.run import run, run_command
from telemicro_runtime.seal import IntegrityError, design_digest, verify_directory

from test_codegen import generate_standin

ROOT = Path(__file__).resolve().parents[1]
PASSING = ROOT / "data" / "designs" / "corrected_table_iv.toml"
pytestmark = pytest.mark.skipif(shutil.which("make") is None or shutil.which("sha256sum") is None,
                                reason="needs make and sha256sum")


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    out = tmp_path_factory.mktemp("seal") / "gen"
    generate_standin(out)
    build(out)
    return out


@pytest.fixture()
def built(pristine, tmp_path):
    """A fresh copy of a generated and built directory (times kept, so make rebuilds only what a
    test edits); each test may change it."""
    out = tmp_path / "gen"
    shutil.copytree(pristine, out, copy_function=shutil.copy2)
    return out


def rt(directory, *args):
    return subprocess.run([str(directory / "telemicro_rt"), "--clock", "free", "--no-rt", "--duration", "0.01", *args],
                          capture_output=True, text=True)


def make(directory):
    return subprocess.run(["make", "-C", str(directory)], capture_output=True, text=True)


def test_every_generated_file_is_in_the_manifest_and_sha256sums(built):
    man = json.loads((built / "manifest.json").read_text())
    on_disk = {str(p.relative_to(built)) for p in built.rglob("*") if p.is_file() and "build" not in p.parts}
    built_products = {"telemicro_rt", "tm_bench", "libtelemicro_gen.so", "manifest.json", "SHA256SUMS"}
    assert set(man["files"]) == on_disk - built_products
    assert {"tm_design.c", "controller_step.c", "Makefile", "runtime/tm_main.c", "runtime/tm_seal.c"} <= set(man["files"])
    p = subprocess.run(["sha256sum", "--quiet", "-c", "SHA256SUMS"], cwd=built, capture_output=True, text=True)
    assert p.returncode == 0, p.stdout
    # the binary's own hash of its tables (tm_seal.c) is the one Python sealed (seal.tables_digest)
    s = run(built, clock="free", realtime=False, duration=0.01)
    assert s["tables_sha256"] == man["tables_sha256"] and re.fullmatch(r"[0-9a-f]{64}", s["tables_sha256"])


@pytest.mark.parametrize("edit", [
    ("slave_voltage_max", lambda t: t.replace("{-24.0, -150.0}, {24.0, 150.0}", "{-24.0, -1000.0}, {24.0, 1000.0}")),
    ("a parameter", lambda t: t.replace("tm_controller_par[TM_ALLOC(TM_N_PAR)] = {0.0001,",
                                         "tm_controller_par[TM_ALLOC(TM_N_PAR)] = {5.0,")),
])
def test_tm_design_c_edited_and_rebuilt_with_make_is_refused(built, tmp_path, capsys, edit):
    """The issue's case: limits edited into tm_design.c, `make`, run -> used to run (exit 0)."""
    design_c = built / "tm_design.c"
    text = design_c.read_text()
    edited = edit[1](text)
    assert edited != text, "the edit did not apply"
    design_c.write_text(edited)
    p = make(built)
    assert p.returncode == 0 and "generated file(s) changed since generate: tm_design.c" in p.stderr
    # the binary itself
    p = rt(built)
    assert p.returncode == 2 and p.stdout == ""
    assert p.stderr.startswith("telemicro_rt: integrity: generated file(s) changed since generate: tm_design.c ")
    # the launcher, before it starts anything, and build
    with pytest.raises(IntegrityError, match=r"tm_design.c: changed since generate \(sha256 differs from .*manifest.json"):
        run_command(built)
    assert cli_main(["run", str(built), "--clock", "free", "--no-rt", "--duration", "0.01",
                     "--log", str(tmp_path / "x.csv")]) == 2
    assert "tm_design.c: changed since generate" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()
    assert cli_main(["build", str(built)]) == 2
    assert "tm_design.c: changed since generate" in capsys.readouterr().err


def test_tables_edited_with_their_sums_are_still_refused_by_the_binary(built):
    """Even with SHA256SUMS rewritten to match, the tables compiled in are not the sealed ones."""
    design_c = built / "tm_design.c"
    design_c.write_text(design_c.read_text().replace("{-24.0, -150.0}, {24.0, 150.0}", "{-24.0, -1000.0}, {24.0, 1000.0}"))
    sums = built / "SHA256SUMS"
    new = subprocess.run(["sha256sum", "tm_design.c"], cwd=built, capture_output=True, text=True).stdout
    sums.write_text(re.sub(r"^[0-9a-f]{64}  tm_design\.c\n", new, sums.read_text(), flags=re.M))
    assert make(built).returncode == 0
    p = rt(built)
    assert p.returncode == 2
    assert re.match(r"telemicro_rt: integrity: tm_design.c was changed after generate: its constant tables hash to "
                    r"[0-9a-f]{16}\.\.\., the gate sealed [0-9a-f]{16}\.\.\.", p.stderr), p.stderr


def test_an_edited_generated_controller_is_refused(built):
    c = built / "controller_step.c"
    c.write_text(c.read_text() + "\n/* tuned by hand */\n")
    assert make(built).returncode == 0
    p = rt(built)
    assert p.returncode == 2 and "changed since generate: controller_step.c" in p.stderr


def test_a_binary_from_another_generation_is_refused_by_the_launcher(built, tmp_path):
    other = tmp_path / "other"
    generate_standin(other, duration=2.0)  # other tables: another default duration
    build(other)
    shutil.copy2(other / "telemicro_rt", built / "telemicro_rt")
    with pytest.raises(IntegrityError, match=r"this binary's tables .* are not the ones of manifest.json"):
        run(built, clock="free", realtime=False, duration=0.01)


def test_design_hash_covers_the_toml_every_parameter_file_and_force(tmp_path):
    """The issue: design_sha256 hashed only the TOML; a changed parameter file kept the hash."""
    slave = tmp_path / "slave.json"
    shutil.copy2(ROOT / "data" / "parameters" / "slave.json", slave)
    toml = tmp_path / "design.toml"
    toml.write_text(re.sub(r"\[slave\].*?(?=\n\[)", '[slave]\nfile = "slave.json"\n', PASSING.read_text(), flags=re.S))
    design = load_design(toml)
    h, inputs = design_digest(design, forced=False)
    assert set(inputs) == {"design", "slave"} and inputs["slave"]["path"] == str(slave.resolve())
    assert design_digest(design, forced=True)[0] != h
    data = json.loads(slave.read_text())
    data["parameters"]["M2"]["value"] *= 1.001
    slave.write_text(json.dumps(data))
    assert design_digest(load_design(toml), forced=False)[0] != h
    # the same files elsewhere: the same hash (content, not location)
    moved = tmp_path / "moved"
    moved.mkdir()
    for f in (toml, slave):
        shutil.copy2(f, moved / f.name)
    assert design_digest(load_design(moved / "design.toml"), False)[0] == design_digest(load_design(toml), False)[0]


def test_run_refuses_a_design_file_changed_after_generate(tmp_path):
    toml = tmp_path / "design.toml"
    shutil.copy2(PASSING, toml)
    res = generate(toml, tmp_path / "gen", plant=False)
    man = res.manifest
    assert man["design_sha256"] == design_digest(load_design(toml), False)[0]
    assert man["inputs"]["design"]["sha256"] == __import__("hashlib").sha256(toml.read_bytes()).hexdigest()
    assert verify_directory(tmp_path / "gen")["tables_sha256"] == man["tables_sha256"]
    toml.write_text(toml.read_text().replace("delta_v = 0.82", "delta_v = 0.5"))
    with pytest.raises(IntegrityError, match=rf"{re.escape(str(toml.resolve()))}: the design file changed since "
                                              r".* was generated"):
        run_command(tmp_path / "gen")
