"""The equation-error scan of a long record in chunks of rows (equation_error._scan): the same memory, its
derivative and Gram sums as on the whole record, so the same candidates."""
import numpy as np

import telemicro_id.equation_error as ee
from telemicro_id.estimation import default_layout
from telemicro_id.parameters import ParameterSet, paper_parameters
from telemicro_id.records import decimate
from telemicro_id.synth import synth_slave_sine

LIGHT = {"M2": 0.3, "B2": 150.0, "K2": 5e4, "K_prime": 0.2194, "sigma0": 2e5, "sigma1": 300.0, "sigma2": 2000.0,
         "Fc": 0.22, "Fs": 0.45, "v_st": 1e-4}


def test_bristle_memory_continues_from_the_row_before():
    rng = np.random.default_rng(5)
    dq = rng.normal(size=300) * 1e-6
    alphas = np.array([1e4, 1e5, 1e6])
    ratio = 1.0 + rng.random((300, 3))
    whole = ee._bristle_memory(dq, alphas, ratio)
    part = ee._bristle_memory(dq[120:], alphas, ratio[120:], whole[119])
    assert np.array_equal(part, whole[120:])


def test_chunked_scan_gives_the_candidates_of_the_whole_record(monkeypatch):
    loop = decimate(synth_slave_sine(ParameterSet("slave", LIGHT), frequency=1.0, duration=1.0, seed=41), 10)
    layout = default_layout("slave", paper_parameters("slave"), [loop], fix={"K2": LIGHT["K2"]})
    sig = [ee._signals(loop, False)]
    ref, free = layout.reference, set(layout.free)
    unknown = ["K_prime", "M2", "B2+sigma2", "Fs", "sigma1"]
    vmax = float(np.max(np.abs(sig[0]["qd"])))
    grid = [(a, rho, f * vmax) for rho in ee.EE_RHOS for f in ee.EE_VST_FACTORS for a in ee.EE_ALPHAS]
    whole = ee._scan(sig, grid, unknown, free, ref, np.ones(1))
    cands = ee.equation_error_candidates(layout, [loop], [False])
    monkeypatch.setattr(ee, "_SCAN_BLOCK", 40_000)    # 20 rows a chunk of the 1 998-point grid: 50 chunks
    chunked = ee._scan(sig, grid, unknown, free, ref, np.ones(1))
    # every grid point's equation error and coefficients (the memory's derivative across each chunk's edge)
    for a, b in zip(whole, chunked):
        assert abs(a[0] - b[0]) <= 1e-9 * a[0] and np.allclose(a[4], b[4], rtol=1e-8, atol=1e-9 * np.max(np.abs(a[4])))
    again = ee.equation_error_candidates(layout, [loop], [False])
    assert len(cands) == len(again) >= 4
    for a, b in zip(cands, again):
        assert (a.alpha, a.rho, a.v_st) == (b.alpha, b.rho, b.v_st)
        assert all(abs(a.params[n] / b.params[n] - 1) < 1e-9 for n in a.params.names if a.params[n])


def test_a_record_beyond_scan_samples_is_scanned_decimated_and_one_within_as_it_is(monkeypatch):
    """equation_error.SCAN_SAMPLES: the scan's cost stops growing with the record (the cap scaled down here to a
    1 s loop at 1 kHz); a record within it is scanned as before, the same object."""
    loop = decimate(synth_slave_sine(ParameterSet("slave", LIGHT), frequency=1.0, duration=1.0, seed=41), 10)
    layout = default_layout("slave", paper_parameters("slave"), [loop], fix={"K2": LIGHT["K2"]})
    assert len(loop) == 1000 and ee._scan_records([loop])[0] is loop     # within the cap (15 000): untouched
    monkeypatch.setattr(ee, "SCAN_SAMPLES", 400)                             # 1 000 samples: decimated by 3
    (scanned,) = ee._scan_records([loop])
    assert len(scanned) == 333 and scanned.sample_time == 3 * loop.sample_time
    capped = ee.equation_error_candidates(layout, [loop], [False])
    monkeypatch.setattr(ee, "SCAN_SAMPLES", 10 ** 9)
    assert [(c.alpha, c.rho, c.v_st, c.residual) for c in capped] == \
        [(c.alpha, c.rho, c.v_st, c.residual) for c in ee.equation_error_candidates(layout, [scanned], [False])]


def test_the_candidates_path_states_at_once_are_each_ones_alone_and_smooth_each_record_once(monkeypatch):
    """equation_error.path_states: every candidate's states along the measured path from one smoothing of
    each record and one memory pass, bit for bit as one candidate alone (the starts of the fit)."""
    loop = decimate(synth_slave_sine(ParameterSet("slave", LIGHT), frequency=1.0, duration=1.0, seed=41), 10)
    layout = default_layout("slave", paper_parameters("slave"), [loop], fix={"K2": LIGHT["K2"]})
    cands = ee.equation_error_candidates(layout, [loop], [False])
    assert len(cands) >= 4
    calls = []
    signals = ee._signals
    monkeypatch.setattr(ee, "_signals", lambda *a, **k: calls.append(a) or signals(*a, **k))
    together = ee.path_states([loop], cands)
    assert len(calls) == 1
    for c, states in zip(cands, together):
        (alone,) = c.path_states([loop])
        assert len(states) == 1 and np.array_equal(states[0], alone)
    assert len(calls) == 1 + len(cands)
