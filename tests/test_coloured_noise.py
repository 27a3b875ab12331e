"""A sensor with a low-pass (anti-alias filter, a capacitive sensor's bandwidth): coloured noise.

Second differences see only such noise's high-frequency tail (2 nm through a 2nd-order 1 kHz low-pass at
10 kHz: rms 0.93 nm, read as 0.147 nm); :func:`telemicro_id.records.noise_colour` reads it from the
record's spectrum where the signal is absent (docs/identification.md, "A filtered sensor: coloured noise").
"""
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.signal import butter, lfilter

from telemicro_id.quality import fit_quality
from telemicro_id.records import noise_colour, noise_level, noise_rms, sensor_noise, smoothing_window

FS = 10e3


def _filtered(n: int, cutoff: float, seed: int) -> np.ndarray:
    b, a = butter(2, cutoff, fs=FS)
    return lfilter(b, a, 2e-9 * np.random.default_rng(seed).standard_normal(n))


def _stroke(n: int) -> np.ndarray:
    """A 10 um, 1 Hz stroke with a 5 um step at 0.3 s (an edge in the second differences)."""
    t = np.arange(n) / FS
    return 10e-6 * np.sin(2 * np.pi * t) + np.where(t >= 0.3, 5e-6, 0.0)


@pytest.mark.parametrize("cutoff", [1000.0, 2000.0])
def test_filtered_noise_on_a_stroke_reads_its_rms(cutoff):
    n = _filtered(20000, cutoff, 3)
    y = _stroke(20000) + n
    white = np.sqrt(np.mean(np.diff(n, 2) ** 2) / 6)
    assert white < 0.4 * np.std(n)                                      # what second differences read
    c = noise_colour(y)
    assert c.coloured and c.rms == pytest.approx(np.std(n), rel=0.08)
    assert noise_rms(y) == c.rms and sensor_noise(y) == c.rms
    assert noise_level(y) == np.sqrt(np.mean(np.diff(y, 2) ** 2) / 6)      # the fit's weights: unchanged
    # 1 + 2 sum rho_k of the filter's noise: 1 / sum h_k^2 (its gain at 0 is 1)
    b, a = butter(2, cutoff, fs=FS)
    h = lfilter(b, a, np.eye(1, 4000)[0])
    assert c.tau == pytest.approx(1.0 / np.sum(h ** 2), rel=0.25)
    rho1 = np.corrcoef(n[:-1], n[1:])[0, 1]
    assert c.lag1 == pytest.approx(rho1, abs=0.03)


def test_white_and_quantised_records_keep_the_second_differences():
    rng = np.random.default_rng(4)
    for seed in range(5):
        y = _stroke(4000) + 2e-9 * np.random.default_rng(seed).standard_normal(4000)
        assert not noise_colour(y).coloured
        assert noise_level(y) == np.sqrt(np.mean(np.diff(y, 2) ** 2) / 6)
    q = np.radians(0.5)                                                  # the master's encoder
    clean = 400 * q * _stroke(4000) / 10e-6
    y = q * np.round((clean + 0.3 * q * rng.standard_normal(clean.size)) / q)
    assert not noise_colour(y).coloured


def test_the_smoothing_window_is_not_shortened_by_filtered_noise():
    """With the second differences' 0.15 nm the window had to leave no more than that: 9 samples."""
    smooth = 10e-6 * np.sin(2 * np.pi * np.arange(20000) / FS)
    y = smooth + _filtered(20000, 1000.0, 5)
    y_white = smooth + 2e-9 * np.random.default_rng(5).standard_normal(20000)
    assert smoothing_window(y, 1 / FS) >= smoothing_window(y_white, 1 / FS) > 50


def test_a_fit_at_its_filtered_noise_floor_is_not_poor_and_one_above_it_is():
    """The residual at the truth is the filtered noise: mean square 1.0x the noise (against the second
    differences' variance, 40x: "poor"); its lag-1 autocorrelation 0.89 is the noise's own."""
    t = np.arange(20000) / FS
    n = _filtered(20000, 1000.0, 6)
    clean = _stroke(20000)
    e = SimpleNamespace(name="loop", measurement=clean + n, time=t, voltage=np.sin(2 * np.pi * t),
                        sample_time=1 / FS, duration=2.0, path=None)
    res = lambda fit: SimpleNamespace(experiments=[e], states=[np.vstack([fit])], offsets=[0.0],  # noqa: E731
                                      stages=[])
    at_floor = fit_quality(res(clean))
    assert not at_floor["poor"]
    assert at_floor["records"][0]["cost_ratio"] == pytest.approx(1.0, rel=0.15)
    off = fit_quality(res(clean + 5 * np.std(n) * np.sin(2 * np.pi * 7 * t)))   # a model error 3.5x the noise
    assert off["poor"] and off["records"][0]["cost_ratio"] == pytest.approx(13.5, rel=0.15)


def test_intervals_count_the_correlated_noise_as_fewer_samples():
    """Rig 3's noise-free 1 Hz loop with 2 nm through the 1 kHz low-pass added (the signal not lagged):
    every identifiable estimate within 1.96 of its std of the truth (34 of 35 over 6 seeds, docs); the
    white intervals, sqrt(tau) = 2.1x narrower, put sigma1 at 2.3 std here."""
    import math
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_convergence import identifiable_errors

    from telemicro_id.estimation import fit
    from telemicro_id.parameters import load_parameters, paper_parameters
    from telemicro_id.synth import synth_slave_sine

    p = load_parameters(Path(__file__).resolve().parents[1] / "benchmarks" / "rigs" / "rig3.toml", "slave")
    e = synth_slave_sine(p, frequency=1.0, duration=2.0, seed=0, noise=0.0)
    b, a = butter(2, 1000.0, fs=FS)
    e.measurement[:] = e.measurement + lfilter(b, a, 2e-9 * np.random.default_rng(1000).standard_normal(len(e)))
    res = fit([e], "slave", paper_parameters("slave"), fix={"K2": p["K2"]})
    tau = noise_colour(e.measurement).tau
    assert 4.0 < tau < 6.0
    errs = identifiable_errors(res, p)
    assert len(errs) >= 5 and max(x["sigmas"] for x in errs) <= 1.96
    assert max(x["sigmas"] for x in errs) * math.sqrt(tau) > 1.96      # what white intervals claim
