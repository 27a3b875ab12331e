"""``bench_convergence.py --rig FILE``: a lab's own slave files as the study's truths."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from bench_convergence import main, peak_velocity, rig_truth  # noqa: E402

RIGS = sorted((ROOT / "benchmarks" / "rigs").glob("*.toml"))


def test_six_rigs_are_shipped():
    assert [p.stem for p in RIGS] == [f"rig{i}" for i in range(1, 7)]


@pytest.mark.parametrize("path", RIGS[:2], ids=lambda p: p.stem)
def test_a_rig_is_read_as_written_and_its_drop_placed_against_its_own_speeds(path):
    p, v_factor = rig_truth(str(path))
    text = path.read_text()
    assert f"M2 = {p['M2']!r}" in text and f"v_st = {p['v_st']!r}" in text
    assert math.isclose(v_factor, p["v_st"] / peak_velocity(p), rel_tol=1e-12)
    assert 0.05 < v_factor < 50.0  # the Stribeck drop near the loop's speeds, as the files say


def test_a_missing_rig_file_is_exit_2_naming_it(capsys):
    assert main(["--rig", "no_such_rig.toml", "--cases", "loop"]) == 2
    assert "no_such_rig.toml" in capsys.readouterr().err
