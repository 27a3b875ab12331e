"""benchmarks/bench_fit.py's decision on fit time against record length (issue 16, item 7): the 2 s and
30 s fits timed in interleaved rounds, the target (30 s <= 15x the 2 s time) decided on the median of the
rounds' CPU ratios, so that one noisy round cannot decide it either way."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_fit import length_ratio  # noqa: E402


def rounds(*pairs):
    """Rounds from (2 s CPU, 30 s CPU) pairs; the wall times twice the CPU times."""
    return [{"2": (2 * a, a), "30": (2 * b, b)} for a, b in pairs]


def test_one_slow_round_does_not_fail_the_target():
    rep = length_ratio(rounds((2.0, 28.0), (2.0, 29.0), (2.0, 40.0)))  # 14x, 14.5x, 20x
    assert rep["cpu"]["ratios"] == pytest.approx([14.0, 14.5, 20.0])
    assert rep["cpu"]["median"] == pytest.approx(14.5)
    assert (rep["cpu"]["min"], rep["cpu"]["max"]) == pytest.approx((14.0, 20.0))
    assert rep["met"] is True
    assert "both sides" in rep["verdict"] and "met" in rep["verdict"]
    assert rep["wall"]["median"] == pytest.approx(14.5)


def test_one_fast_round_does_not_meet_the_target():
    rep = length_ratio(rounds((2.0, 34.0), (1.5, 20.0), (2.0, 33.0)))  # 17x, 13.3x, 16.5x
    assert rep["cpu"]["median"] == pytest.approx(16.5)
    assert rep["met"] is False
    assert "NOT met" in rep["verdict"] and "both sides" in rep["verdict"]


def test_ratio_of_the_medians_and_agreeing_rounds():
    rep = length_ratio(rounds((2.0, 26.0), (2.5, 30.0), (1.8, 25.2)))  # 13x, 12x, 14x
    assert rep["cpu"]["median_2s"] == pytest.approx(2.0) and rep["cpu"]["median_30s"] == pytest.approx(26.0)
    assert rep["cpu"]["of_medians"] == pytest.approx(13.0)
    assert rep["met"] is True and "every round met" in rep["verdict"]
    rep = length_ratio(rounds((2.0, 31.0), (2.0, 32.0)))
    assert rep["met"] is False and "no round met" in rep["verdict"]
