"""Convert the measured piezo data of Aye & Ang (ICSTSD 2018, "DiscreteBacklashOperator",
MIT licence) into telemicro experiments.

Source format: whitespace-separated ASCII without header, 200 Hz.  Column 1 is the actuator
input voltage [V]; column 5 is the capacitive sensor output, which the authors' MATLAB script
labels "Output Displacement (um)".  Its absolute level is arbitrary (raw values -123 ... -73.6):
the sensor's zero is not the stage's rest position.  We take the label at its word
(1 unit = 1 micrometre, converted to metres) and keep the raw column as ``sensor_raw``; a fit
must estimate an output offset, and the gain K_prime/K2 it finds inherits the sensor's
calibration, which the source does not state independently.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .experiments import Experiment, ExperimentError, save_experiment

__all__ = ["DBO_FILES", "DBO_SAMPLE_TIME", "load_dbo", "convert_dbo"]

DBO_SAMPLE_TIME = 5e-3
#: source file -> (experiment name, kind, description)
DBO_FILES = {
    "Model_Vi_Do.dat": ("piezo_dbo_model", "slave_sine",
                        "1 Hz sine 0..3.6 V (1.8 + 1.8 sin), ~40 cycles; the first cycle is the virgin curve"),
    "Test_Vi_Do_Di.dat": ("piezo_dbo_test", "slave_response",
                          "validation run with the authors' hysteresis compensation in the loop; "
                          "column 9 (desired input) is kept as 'reference'"),
}
_SOURCE = ("Y. N. Aye and W. T. Ang, 'A Discrete Backlash Operator for Identification and Compensation "
           "of Hysteresis and Non-linearity for Piezoelectric Micromanipulator', ICSTSD 2018; "
           "https://github.com/yan9a/DiscreteBacklashOperator commit 79fd060d, MIT licence (c) 2019 Yan Naing Aye")


def load_dbo(path: str | Path) -> Experiment:
    """Read one source ``.dat`` file as an :class:`Experiment` (position in metres).

    Parameters
    ----------
    path : str or Path
        One of the piezo-dbo ``.dat`` files (``Model_Vi_Do.dat`` or ``Test_Vi_Do_Di.dat``).
    """
    path = Path(path)
    if path.name not in DBO_FILES:
        raise ExperimentError(f"{path}: not one of the piezo-dbo files {sorted(DBO_FILES)}")
    raw = np.loadtxt(path)
    if raw.ndim != 2 or raw.shape[1] < 5:
        raise ExperimentError(f"{path}: expected at least 5 whitespace-separated columns, got shape {raw.shape}")
    name, kind, desc = DBO_FILES[path.name]
    n = raw.shape[0]
    ref = raw[:, 8] if raw.shape[1] > 8 and kind == "slave_response" else None
    meta = {
        "synthetic": False,
        "source": _SOURCE,
        "source_file": path.name,
        "description": desc,
        "position_units_note": "position = sensor_raw * 1e-6 m: the source labels its sensor column "
                               "'Output Displacement (um)'; its zero is arbitrary (fit an output offset)",
        "licence": "MIT",
    }
    return Experiment(name, kind, np.arange(n) * DBO_SAMPLE_TIME, raw[:, 0], raw[:, 4] * 1e-6,
                      DBO_SAMPLE_TIME, reference=ref, extra={"sensor_raw": raw[:, 4]}, metadata=meta)


def convert_dbo(src_dir: str | Path, out_dir: str | Path) -> list[Path]:
    """Convert both source files of ``src_dir`` into ``out_dir`` (CSV + JSON).

    Parameters
    ----------
    src_dir : str or Path
        Directory with the source ``.dat`` files.
    out_dir : str or Path
        Where the experiment files are written.
    """
    src, out = Path(src_dir), Path(out_dir)
    written = []
    for fname in DBO_FILES:
        exp = load_dbo(src / fname)
        written.append(save_experiment(exp, out / f"{exp.name}.csv"))
    return written
