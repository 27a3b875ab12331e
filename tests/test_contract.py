"""The bottom-floor contract: one validator, the slave's conditions, frozen tables checked once at
import, and the C header generated from them."""
import math

import pytest

from telemicro_contract import conditions, formats, packets, runtime, sections, signals
from telemicro_contract.errors import InputError
from telemicro_contract.parameters import SLAVE_COMBINATIONS, SLAVE_FORCE_SCALE, SLAVE_SPEC, SLAVE_SUM
from telemicro_contract.settings import Setting
from telemicro_contract.values import COUNT_MAX, check_number
from telemicro_id.parameters import paper_parameters


@pytest.mark.parametrize("value,bound,message", [
    (-1.0, "positive", r"x must be > 0 \(what\), got -1.0"),
    (0.0, "positive", r"x must be > 0"),
    (-1e-9, "nonnegative", r"x must be >= 0"),
    (float("nan"), "finite", r"x must be finite, got nan: give a finite value in N"),
    ("3", "finite", r"x must be a number \[N\], got '3'"),
    (True, "finite", r"x must be a number \[N\], got True"),
    (1.5, "count", r"x must be an integer in \[1, 2147483647\]"),
    (1e30, "count", r"x must be an integer in \[1, 2147483647\]"),
    (0, "count", r"x must be an integer in \[1, "),
])
def test_one_validator_names_the_value_and_the_bound(value, bound, message):
    with pytest.raises(InputError, match=message):
        check_number(value, bound, "x", "what", "N")


def test_validator_accepts_what_the_bounds_allow():
    assert check_number(0.0, "nonnegative", "x") == 0.0 and check_number(3, "positive", "x") == 3.0
    assert check_number(COUNT_MAX, "count", "x") == COUNT_MAX and check_number(2.0, "count", "x") == 2


def test_slave_conditions_of_the_paper():
    """Tables II-III: (6) holds with margin Fs - Fc = 3 N; sigma1 (Fs - Fc)/Fc = 342.857 N s/m, so
    rho = 20000 - 342.857 = 19657.14 and B2 + sigma2 = 21078.67 N s/m."""
    p = paper_parameters("slave")
    c6, c10, c14 = conditions.slave_conditions(p)
    assert [c.id for c in (c6, c10, c14)] == list(conditions.SLAVE_CONDITION_IDS)
    assert (c6.passed, c6.margin, c6.equation) == (True, 3.0, "(6)")
    assert c10.rhs == pytest.approx(342.857142857) and c10.margin == pytest.approx(19657.142857)
    assert c10.margin == pytest.approx(conditions.lugre_rho(800.0, 2e4, 7.0, 10.0))
    assert c14.lhs == pytest.approx(21078.67) and c14.equation == "(10), (14)" and c14.passed
    fc_above = conditions.slave_conditions({**p, "Fc": 12.0})
    assert not fc_above[0].passed and fc_above[0].margin == -2.0
    assert fc_above[1].rhs == pytest.approx(-800.0 * 2 / 12) and fc_above[1].passed  # Fs < Fc: no demand
    thin = conditions.slave_conditions({**p, "sigma2": 100.0, "B2": 100.0})
    assert not thin[1].passed and thin[1].margin == pytest.approx(100.0 - 342.857142857)
    assert not thin[2].passed and thin[2].margin == pytest.approx(200.0 - 342.857142857)
    nan = conditions.slave_conditions({**p, "sigma0": float("nan")})[0]
    assert not nan.passed and "sigma0 = nan must be > 0" in nan.message


def test_identifiable_combinations_and_bounds():
    assert SLAVE_SUM == ("B2", "sigma2") and SLAVE_COMBINATIONS[0].name == "B2+sigma2"
    assert set(SLAVE_FORCE_SCALE) == set(SLAVE_SPEC) - {"v_st"}
    assert SLAVE_SPEC["K2"].bound == "nonnegative" and SLAVE_SPEC["M2"].bound == "positive"


def test_tables_are_frozen_and_checked_at_import():
    with pytest.raises(TypeError):
        SLAVE_SPEC["M2"] = None
    with pytest.raises(TypeError):
        runtime.RUNTIME_DEFAULTS["q2_max"] = 1.0
    with pytest.raises(ValueError, match="inconsistent packet layout"):
        packets.PacketLayout(b"TMTU", 1, 864, 32, 64, 16, 47, 832, 16)
    with pytest.raises(ValueError, match="default of bad must be > 0"):
        Setting("bad", -1.0, bound="positive")


def test_defaults_agree_across_sections():
    """The voltage ranges are one pair of numbers: the controller's saturation ([options]) and the
    runtime's clamp ([runtime]) both default to them."""
    lo, hi = signals.SLAVE_VOLTAGE_RANGE
    assert (sections.OPTIONS["slave_voltage_min"].default, sections.OPTIONS["slave_voltage_max"].default) == (lo, hi)
    assert (runtime.LIMITS["slave_voltage_min"].default, runtime.LIMITS["slave_voltage_max"].default) == (lo, hi)
    assert sections.OPTIONS["master_voltage_max"].default == runtime.LIMITS["master_voltage_max"].default == 24.0
    assert runtime.LIMIT_KEYS[0] == f"{signals.MEAS_NAMES[0]}_min" and runtime.LIMIT_KEYS[-3:] == (
        "stale_cycles", "missed_periods_max", "tuning_energy_max")
    assert sections.BELIEVED_BOUNDS["K2"] == "nonnegative" and sections.BELIEVED_BOUNDS["M1"] == "positive"


def test_log_format_is_an_experiment():
    names = [c.name for c in formats.LOG_COLUMNS]
    spec = formats.KINDS[formats.LOG_KIND]
    assert names[:6] == ["time", "period", "theta", spec.measurement, "F1", formats.FORCE]
    assert formats.VOLTAGE in names and formats.log_units()["position"] == "m"


def test_generated_header_holds_the_contract():
    from telemicro_runtime.contract_c import contract_header
    from telemicro_runtime.tuning import PACKET_SIZE, STATUS

    h = contract_header()
    assert '#define TM_MEAS_NAMES {"theta", "q2", "F1", "F2"}' in h
    assert "COL_COMPUTE = 14, COL_STATE = 15" in h and '#define TM_LOG_KIND "slave_response"' in h
    assert f"#define TM_TUNE_SIZE {PACKET_SIZE}" in h and "TM_TUNE_BUSY, TM_TUNE_DESIGN, TM_TUNE_ENERGY, TM_TUNE_N_REASONS" in h
    assert h.count('"') >= 2 * (len(STATUS) + len(formats.LOG_COLUMNS)) and STATUS[-1] == "adds energy"
    assert math.isclose(sections.DEFAULT_SAMPLE_TIME, 1e-4)
