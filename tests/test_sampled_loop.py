"""The gate's checks on the loop that runs at Ts (issue 12, item 4): the linearised sampled
loop's spectral radius and the actuators' saturation in the simulated nominal scenario.

Reproduces the issue's failure first: Kp = 1e308 passed all 22 checks of the paper's conditions,
and the loop then chattered at +-150 V every cycle.
"""
from __future__ import annotations

import math

import pytest

from telemicro_design.cli import main as design_cli
from telemicro_design.design import load_design, save_design
from telemicro_design.passivity import check_design, run_checks
from telemicro_design.sampled_loop import check_actuator_saturation, check_sampled_stability, spectral_radius


@pytest.fixture(scope="module")
def corrected(root):
    return load_design(root / "data/designs/corrected_table_iv.toml")


def test_the_deployed_design_is_stable_and_off_its_limits_at_ts(corrected):
    st = check_sampled_stability(corrected)
    # the slowest mode off the unit circle, just inside it; the neutral ones (flywheels) at 1
    assert st.passed and st.lhs == pytest.approx(0.9999983, abs=1e-7) and st.relation == "<" and st.rhs == 1.0
    assert "rho = 1 (5 eigenvalue(s) on the unit circle" in st.message
    sat = check_actuator_saturation(corrected)
    assert sat.passed and 0 < sat.lhs < 1e-3 and sat.rhs == 0.05  # 55 of 150 000 samples, at the start


@pytest.mark.parametrize("kp, reason", [
    (1e308, r"is not finite: the controller's gains overflow"),
    (1e9, r"rho = 1\.2555"),
    (2.5e6, r"rho = 1\.0001"),  # too soft a shape spring for the sampled loop, too
])
def test_gains_that_pass_the_paper_but_not_the_sampled_loop_are_refused(corrected, kp, reason):
    d = corrected.replace(controller={"Kp": kp})
    assert all(c.passed for b in (False, True) for c in run_checks(d, b))  # the paper's 22 hold
    r = check_design(d, suggest=False)
    assert not r.passed and r.get("sampled_stability").passed is False
    import re
    assert re.search(reason, r.get("sampled_stability").message), r.get("sampled_stability").message
    if kp >= 1e9:
        sat = r.get("actuator_saturation")
        assert not sat.passed and sat.lhs > 0.5  # on the limits most of the scenario
    assert check_design(d, suggest=False, sampled=False).passed  # the paper's conditions alone


def test_kp_1e308_is_refused_by_telemicro_design_check(corrected, tmp_path, capsys):
    path = save_design(corrected.replace(controller={"Kp": 1e308}), tmp_path / "kp.toml")
    assert design_cli(["check", str(path)]) == 1
    out = capsys.readouterr().out
    assert "FAILED: 2 of 24 checks do not hold" in out
    assert "FAILED sampled_stability (identified): the linearised sampled loop at Ts = 0.0001 s is not finite" in out
    assert "FAILED actuator_saturation (identified): in the nominal scenario (150000 samples) a voltage is at its limit " \
           "in 100 % of the samples" in out


def test_spectral_radius_counts_the_neutral_modes():
    import numpy as np
    rho, off, on = spectral_radius(np.diag([1.0, 1.0, 0.5, -0.9]))
    assert (rho, off, on) == (1.0, 0.9, 2)
    assert spectral_radius(np.array([[math.inf]]))[0] == math.inf
