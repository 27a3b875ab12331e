"""The convergence bench's split of its silent failures (``benchmarks/bench_convergence.py
--reference``): a case is beyond its records only when the fit from the truth on the same records
also validates above the 1.2x target, the fit from the paper's values is within 1.2x of that, and
nothing it calls identifiable is more than 3 sigma off.  The rows are the wider set's (seed 7,
Fc/Fs 0.9, 1 s loop) as measured on main a6bcd53 (truth 5: val/floor 1.56, from the truth 1.65,
worst identifiable 0.2 sigma)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_convergence import _carried, record_limited  # noqa: E402


def row(ratio, reference, worst):
    return {"ratio": ratio, "reference_ratio": reference, "worst_sigma": worst}


def test_a_record_that_does_not_carry_the_target_is_told_apart():
    assert record_limited(row(1.56, 1.65, 0.2))
    assert "beyond the records" in _carried(row(1.56, 1.65, 0.2))


def test_a_silent_failure_where_the_records_carry_the_target_stays_one():
    assert not record_limited(row(3.0, 1.01, 0.5))      # the truth reaches the floor: the fit does not
    assert not record_limited(row(2.5, 1.65, 0.5))      # beyond 1.2x of what the records carry
    assert not record_limited(row(1.56, 1.65, 4.0))     # a wrong "identifiable" is never excused
    assert not record_limited({"ratio": 1.56, "worst_sigma": 0.2})  # no fit from the truth: nothing known
    assert _carried({"ratio": 1.56, "worst_sigma": 0.2}) == ""
