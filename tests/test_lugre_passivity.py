"""Item 6: LuGre passivity found numerically (CasADi + IPOPT), on both sides of the boundary (10)."""
import numpy as np
import pytest

from telemicro_design.lugre_passivity import dissipation_rate, max_energy_extraction
from telemicro_id.parameters import paper_parameters

# Test family: Fs - Fc = Fc, so rho = sigma2 - sigma1 and the boundary (10) is sigma2 = sigma1 = 800
BASE = dict(sigma0=5e4, sigma1=800.0, Fc=5.0, Fs=10.0, v_st=0.01)
UNIT = BASE["Fs"] ** 2 / BASE["sigma0"]  # 2e-3 J, the bristle energy scale


def _fam(sigma2):
    return {**BASE, "sigma2": sigma2}


def test_extraction_grows_with_amplitude_and_horizon_when_rho_negative():
    p = _fam(0.0)  # rho = -800
    small = max_energy_extraction(p, v_max=0.25, horizon=0.25)
    fast = max_energy_extraction(p, v_max=0.5, horizon=0.25)
    long = max_energy_extraction(p, v_max=0.5, horizon=0.5)
    assert small.rho == pytest.approx(-800.0)
    assert small.energy > 5 * UNIT
    assert fast.energy > 2 * small.energy
    assert long.energy > 2 * fast.energy
    for r in (small, fast, long):
        assert r.energy_fine > 0.9 * r.energy      # not an artefact of the grid
        assert r.energy >= r.energy_start          # never worse than the pumping start
        assert r.t[-1] <= r.horizon * (1 + 1e-12) and r.v.max() <= r.v_max * (1 + 1e-12)
        assert r.z[0] == 0.0 and np.abs(BASE["sigma0"] * r.z).max() <= BASE["Fs"]
        # the energy is the integral of F_H q' along the returned trajectory
        assert -np.sum(r.F * r.v * np.diff(r.t)) == pytest.approx(r.energy, rel=1e-9)


def test_just_below_the_boundary_needs_a_larger_input():
    p = _fam(400.0)  # rho = -400
    assert max_energy_extraction(p, v_max=0.5, horizon=0.25).energy <= 0.0
    big = max_energy_extraction(p, v_max=2.0, horizon=0.25)
    assert big.energy > 1 * UNIT and big.energy_fine > 0


@pytest.mark.parametrize("sigma2,v_max,horizon", [(808.0, 2.0, 0.25), (808.0, 0.5, 0.5),
                                                   (2e4, 2.0, 0.25)])
def test_no_extraction_when_rho_nonnegative(sigma2, v_max, horizon):
    r = max_energy_extraction(_fam(sigma2), v_max=v_max, horizon=horizon)
    assert r.rho >= 0
    assert r.energy <= 0.0 and r.energy_fine <= 0.0


def test_paper_slave_extracts_nothing():
    p = paper_parameters("slave")  # rho = 1.966e4 N s/m, v_st = 45 m/s
    r = max_energy_extraction(p, v_max=4 * p["v_st"], horizon=1e-3)
    assert r.rho == pytest.approx(19657.14, abs=0.01)
    assert r.energy <= 0.0


def test_dissipation_inequality_sampled():
    v = np.linspace(-2.0, 2.0, 81)
    z = np.linspace(-1.0, 1.0, 41) * BASE["Fs"] / BASE["sigma0"]
    V, Z = np.meshgrid(v, z)
    assert dissipation_rate(_fam(800.0), V, Z).min() >= -1e-9       # rho = 0: passive
    assert dissipation_rate(_fam(2e4), V, Z).min() >= -1e-9
    assert dissipation_rate(_fam(400.0), V, Z).min() < -1.0         # rho < 0: some states extract


def test_bad_arguments():
    with pytest.raises(ValueError, match="need v_max > 0"):
        max_energy_extraction(_fam(0.0), v_max=0.0, horizon=1.0)
    with pytest.raises(ValueError, match=r"LuGre parameters \['sigma2'\] missing"):
        max_energy_extraction(BASE, v_max=1.0, horizon=1.0)


@pytest.mark.parametrize("sigma2", [757.0, 400.0, 0.0])   # rho = -43, -400, -800
def test_cross_check_finds_every_negative_rho_at_its_defaults(sigma2):
    """Issue 15: at the defaults it reported "none" for rho = -43, -100, -400 (one v_max = 20 v_st);
    the ladder of amplitudes from the least dissipation finds a certified extraction."""
    from telemicro_design.lugre_passivity import cross_check

    c = cross_check(_fam(sigma2))
    assert c["rho"] == pytest.approx(sigma2 - 800.0)
    assert c["verdict"] == "extracts" and c["extracts"]
    assert c["energy"] > 1e-3 * UNIT and c["energy_fine"] > 0
    assert c["v_negative"] is not None and c["v_max"] >= c["v_negative"]


def test_cross_check_says_inconclusive_not_none_when_its_budget_is_short():
    from telemicro_design.lugre_passivity import cross_check

    c = cross_check(_fam(757.0), amplitudes=(4.0,))   # rho = -43: needs ~1000x v_negative
    assert c["verdict"] == "inconclusive" and not c["extracts"] and len(c["tried"]) == 1
    ok = cross_check(_fam(808.0))                      # rho = +8: no state ever dissipates < 0
    assert ok["verdict"] == "none" and ok["v_negative"] is None


def _two(sigma2, a=0.4):
    """Two elements of one presliding length: the family's N = 2 that is the single element."""
    p = _fam(sigma2)
    q = {**p, **{k: (1 - a) * p[k] for k in ("sigma0", "sigma1", "Fc", "Fs")}}
    return {**q, "sigma0_2": a * p["sigma0"], "sigma1_2": a * p["sigma1"], "Fc_2": a * p["Fc"], "Fs_2": a * p["Fs"]}


def test_n_elements_extraction_and_dissipation():
    from telemicro_design.lugre_passivity import least_dissipation

    v = np.logspace(-3, 3, 25)
    # the rate is separable over the elements; split elements of one length sum to the single one
    assert least_dissipation(_two(400.0), v) == pytest.approx(least_dissipation(_fam(400.0), v), rel=1e-9, abs=1e-9)
    one, two = max_energy_extraction(_fam(0.0), 0.5, 0.25), max_energy_extraction(_two(0.0), 0.5, 0.25)
    assert two.z.shape == (2, len(two.v) + 1)
    assert two.energy == pytest.approx(one.energy, rel=0.05) and two.energy > 5 * UNIT
    # element 2 alone is a LuGre element without viscous term: with a second, short element the
    # shared sigma2 must cover both needs; 2e4 does, nothing is extracted
    p = {**_fam(2e4), "sigma0_2": 5e5, "sigma1_2": 100.0, "Fc_2": 1.0, "Fs_2": 2.0}
    assert max_energy_extraction(p, 2.0, 0.25).energy <= 0.0
    assert least_dissipation(p, v).min() >= -1e-9
