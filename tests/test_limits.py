"""Limits (issue 12, item 5) on the design side: every [runtime] limit finite, in range and
consistent with [options], refused by ``telemicro-design check`` (exit 2, the file, section and
key named) before anything is generated.  The run-time side (``--set``, ``--duration``) is in
tests/test_runtime.py (test_bad_numbers_are_refused_before_anything_starts)."""
from __future__ import annotations

import pytest

from telemicro_design.cli import main as design_cli

CASES = [
    ("[runtime]\nq2_max = nan\n", "[runtime] key 'q2_max' must be finite, got nan"),
    ("[runtime]\nq2_min = 1e-3\n", "[runtime] key 'q2_min' = 0.001 must be below q2_max = 0.0002"),
    ("[runtime]\nstale_cycles = 0\n", "[runtime] key 'stale_cycles' must be an integer in [1, 2147483647]"),
    ("[runtime]\nstale_cycles = 20000\n", "[runtime] key 'stale_cycles' = 20000: expected an integer number of "
                                          "cycles in [1, 10000]"),
    ("[runtime]\nstale_cycles = 1e30\n", "[runtime] key 'stale_cycles' must be an integer, got 1e+30"),
    ("[runtime]\nmissed_periods_max = 100000\n", "[runtime] key 'missed_periods_max' = 100000: expected an integer "
                                                 "number of periods in [1, 10000]"),
    ("[runtime]\nudp_port = 70000\n", "[runtime] key 'udp_port' = 70000: expected a port in [1, 65535]"),
    ("[runtime]\ntuning_energy_max = -1.0\n", "[runtime] key 'tuning_energy_max' must be >= 0"),
    ("[runtime]\ntuning_energy_max = 5.0\n", "[runtime] key 'tuning_energy_max' = 5.0: expected joules in [0.0, 1.0]"),
    ("[options]\nslave_voltage_max = 1000.0\n", "[options] key 'slave_voltage_max': the controller saturates at 1000 V, "
                                                "outside [runtime] slave_voltage_max = 150 V (the amplifier's range)"),
    ("[runtime]\nmaster_voltage_max = 12.0\n", "[options] key 'master_voltage_max': the controller saturates at 24 V, "
                                               "outside [runtime] master_voltage_max = 12 V"),
    ("[options]\nsaturation_duty_max = 2.0\n", "[options] key 'saturation_duty_max' = 2.0: expected a fraction in [0, 1]"),
]


@pytest.mark.parametrize("extra, message", CASES, ids=[c[0].split("\n")[1].split(" =")[0] for c in CASES])
def test_bad_limits_are_refused_by_the_check(root, tmp_path, capsys, extra, message):
    text = (root / "data/designs/corrected_table_iv.toml").read_text()
    section = extra.split("\n")[0]
    if section in text:  # add the key to the existing section
        text = text.replace(section + "\n", extra, 1)
    else:
        text += "\n" + extra
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert design_cli(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and message in err, err
