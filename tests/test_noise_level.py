"""records.sensor_noise: the sensor's noise, not a step's edge, in the poor-fit test (issue 16, item 3)."""
import numpy as np
import pytest
from scipy.stats import median_abs_deviation

from telemicro_id.records import noise_level, sensor_noise

FS = 10e3


def _steps(n: int) -> np.ndarray:
    """A smooth 50 um, 1 Hz stroke with three 5 um jumps and a reset to 0 (edges: a few second
    differences, each thousands of noise levels)."""
    t = np.arange(n) / FS
    y = 50e-6 * np.sin(2 * np.pi * t)
    for k in (n // 5, n // 2, 4 * n // 5):
        y[k:] += 5e-6
    y[9 * n // 10:] = 0.0
    return y


def test_white_noise_on_steps_reads_the_noise_not_the_edges():
    rng = np.random.default_rng(4)
    clean = _steps(4000)
    e = 2e-9 * rng.standard_normal(clean.size)
    assert noise_level(clean + e) > 100 * 2e-9                          # the edges dominate it
    assert sensor_noise(clean + e) == pytest.approx(np.std(e), rel=0.03)
    assert sensor_noise(e) == pytest.approx(noise_level(e), rel=1e-5)   # pure noise: nothing left out


def test_quantised_sensor_with_edges_reads_its_quantisation_error():
    q = np.radians(0.5)                                                  # the master's encoder
    rng = np.random.default_rng(5)
    clean = 400 * q * _steps(4000) / 50e-6                               # ~400 counts: moves fast
    y = q * np.round((clean + 0.3 * q * rng.standard_normal(clean.size)) / q)  # noise below one count
    assert sensor_noise(y) == pytest.approx(np.std(y - clean), rel=0.1)
    slow = q * np.round(np.linspace(0.0, 20.0, 4000))                    # 0.005 counts a sample
    slow[2000:] += 50 * q                                                # and one jump
    assert median_abs_deviation(np.diff(slow, 2)) == 0.0                 # a MAD would read 0
    # the count changes are the sensor's resolution, kept: the clipped rms without the jump
    d = np.diff(slow, 2)
    assert sensor_noise(slow) == pytest.approx(np.sqrt(np.mean(d[np.abs(d) <= 2 * q] ** 2) / 6), rel=1e-12)
    assert sensor_noise(slow) > 0.01 * q


def test_poor_fit_test_compares_a_step_with_its_sensor_noise():
    """A step fit 4x off its 2 nm noise is poor (issue 16, item 3); against the edge-inflated 6.6 nm
    of the old estimate on study truth 4's 0.2 s step it read 1.5x, "at its noise"."""
    import sys
    from pathlib import Path
    from types import SimpleNamespace

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from bench_convergence import stribeck_truth

    from telemicro_id.quality import fit_quality
    from telemicro_id.synth import synth_slave_step

    rng = np.random.default_rng(0)
    truth = [stribeck_truth(rng) for _ in range(5)][4][0]
    e = synth_slave_step(truth, duration=0.2, seed=141)
    clean = synth_slave_step(truth, duration=0.2, seed=141, noise=0.0).measurement
    misfit = 8e-9 * np.sqrt(2) * np.sin(2 * np.pi * 25 * e.time)           # 8 nm rms model error
    q = fit_quality(SimpleNamespace(experiments=[e], states=[np.vstack([clean + misfit])], offsets=[0.0],
                                    stages=[]))
    r, n = e.measurement - clean - misfit, e.measurement - clean
    assert q["poor"] and q["records"][0]["cost_ratio"] == pytest.approx(np.var(r) / np.var(n), rel=0.15)
