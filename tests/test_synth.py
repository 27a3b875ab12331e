"""The rig simulator: sensors as specified, the P loop of §3.4.1, and the shipped data reproducible."""
import math

import numpy as np
import pytest

from telemicro_id.experiments import load_experiment
from telemicro_id.models import slave_model
from telemicro_id.parameters import paper_parameters
from telemicro_id.synth import (ENCODER_RESOLUTION, STEP_FEEDBACK_GAIN, synth_master_step,
                                synth_paper_set, synth_slave_sine, synth_slave_step)


def test_master_encoder_is_quantised_to_half_a_degree():
    e = synth_master_step(duration=0.05)
    counts = e.measurement / ENCODER_RESOLUTION
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-9)
    assert ENCODER_RESOLUTION == pytest.approx(math.radians(0.5))
    assert set(np.unique(e.voltage)) == {0.0, 24.0}


def test_slave_noise_level_and_seed():
    p = paper_parameters("slave")
    e = synth_slave_sine(p, frequency=5.0, duration=0.4, seed=3)
    clean = slave_model().outputs_of(slave_model().simulate(p, e.voltage), p)[:, 0]
    resid = e.measurement - clean
    assert np.std(resid) == pytest.approx(2e-9, rel=0.05)
    again = synth_slave_sine(p, frequency=5.0, duration=0.4, seed=3)
    np.testing.assert_array_equal(again.measurement, e.measurement)


def test_slave_step_logs_the_applied_voltage_of_the_p_loop():
    e = synth_slave_step(duration=0.05)
    np.testing.assert_allclose(e.voltage, 1.031 * (e.reference - STEP_FEEDBACK_GAIN * e.measurement),
                               rtol=1e-12, atol=1e-12)
    # closed loop settles near K'*P*52/(K2 + sigma0 + K'*P*c) (bristles stick: z ~ q)
    p = paper_parameters("slave")
    assert e.voltage.max() == pytest.approx(1.031 * 52, rel=1e-3)
    assert 0 < e.measurement[-1] < p["K_prime"] * 1.031 * 52 / p["K2"]


def test_lowpass_option_smooths_noise():
    raw = synth_slave_sine(frequency=5.0, duration=0.2, noise=5e-9, seed=1)
    filt = synth_slave_sine(frequency=5.0, duration=0.2, noise=5e-9, seed=1, cutoff=500.0)
    assert np.std(np.diff(filt.measurement, 2)) < 0.3 * np.std(np.diff(raw.measurement, 2))
    assert filt.metadata["lowpass_hz"] == 500.0


def test_shipped_data_is_what_the_documented_command_makes(tmp_path, data_dir):
    # data/README.md: `telemicro-id synth paper-set --out data/experiments`
    files = synth_paper_set(tmp_path)
    assert len(files) == 6
    for f in files:
        new, shipped = load_experiment(f), load_experiment(data_dir / "experiments" / f.name)
        np.testing.assert_allclose(new.measurement, shipped.measurement, rtol=1e-9, atol=1e-18)
        np.testing.assert_allclose(new.voltage, shipped.voltage, rtol=1e-9, atol=1e-12)
