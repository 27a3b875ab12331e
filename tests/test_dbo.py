"""The measured piezo-dbo data set converted into experiment files."""
from pathlib import Path

import numpy as np
import pytest

from telemicro_id.dbo import DBO_SAMPLE_TIME, convert_dbo, load_dbo
from telemicro_id.experiments import ExperimentError, load_experiment

SRC = Path(__file__).resolve().parents[2] / "shared" / "datasets" / "piezo-dbo"


def test_shipped_conversion_loads_with_units(data_dir):
    e = load_experiment(data_dir / "piezo-dbo" / "piezo_dbo_model.csv")
    assert e.kind == "slave_sine" and e.sample_time == DBO_SAMPLE_TIME and len(e) == 8027
    np.testing.assert_allclose(e.measurement, e.extra["sensor_raw"] * 1e-6, rtol=1e-9)
    assert e.voltage.min() == pytest.approx(0.0, abs=1e-3) and e.voltage.max() == pytest.approx(3.6, abs=1e-3)
    assert "Output Displacement (um)" in e.metadata["position_units_note"]
    t = load_experiment(data_dir / "piezo-dbo" / "piezo_dbo_test.csv")
    assert t.kind == "slave_response" and len(t) == 14155 and t.reference is not None
    assert (data_dir / "piezo-dbo" / "LICENSE").read_text().startswith("MIT License")


@pytest.mark.skipif(not SRC.is_dir(), reason="shared/datasets not beside the checkout")
def test_conversion_reproduces_shipped_files(tmp_path, data_dir):
    convert_dbo(SRC, tmp_path)
    for name in ("piezo_dbo_model", "piezo_dbo_test"):
        a = load_experiment(tmp_path / f"{name}.csv")
        b = load_experiment(data_dir / "piezo-dbo" / f"{name}.csv")
        np.testing.assert_allclose(a.measurement, b.measurement, rtol=1e-9)
        raw = np.loadtxt(SRC / a.metadata["source_file"])
        np.testing.assert_allclose(a.voltage, raw[:, 0], rtol=1e-9)


def test_unknown_source_file(tmp_path):
    f = tmp_path / "other.dat"
    f.write_text("1 2 3\n")
    with pytest.raises(ExperimentError, match="not one of the piezo-dbo files"):
        load_dbo(f)
