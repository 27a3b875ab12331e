"""Two crashes of the structure decisions and the v_st profile, found on records behind a 1 kHz sensor
low-pass (helper colour, session 13): both now a step of the fit, not a traceback."""
from __future__ import annotations

import math

import numpy as np

from telemicro_id.estimation import default_layout
from telemicro_id.parameters import paper_parameters
from telemicro_id.structure import _stribeck_flat
from telemicro_id.synth import synth_slave_step


def test_a_flat_layout_from_a_start_beyond_a_bound_moves_it_onto_the_bound():
    p = paper_parameters("slave")
    lay = default_layout("slave", p, [synth_slave_step(p, duration=0.05)], {"K2": p["K2"]}, {"M2": (0.5, 5.0)})
    low = p.replace(M2=2.17e-7, Fc=0.5 * p["Fs"])  # a candidate below M2's bound (rig 2, 1 kHz: "lies outside")
    flat = _stribeck_flat(lay, low)
    assert math.isclose(flat.reference["M2"], 0.5, rel_tol=1e-12)
    assert flat.reference["Fc"] == flat.reference["Fs"] and "v_st" in flat.fixed


def test_a_profile_step_of_a_huge_half_width_is_outside_the_bounds_not_an_overflow():
    from telemicro_id import stribeck_curve as sc

    class Res:  # only what _profile_side reads before its first refit
        layout = type("L", (), {"column_names": ["v_st"], "lower": np.array([-30.0]), "upper": np.array([30.0])})()
        s = np.array([0.0])
        params = {"v_st": 1e-4}
    pts, end = sc._profile_side(Res(), 1.0, 1e4, [], {}, "exact", 1000.0, 3.84, [])
    assert pts == [] and end is None  # math.exp(1e4) raised OverflowError here
