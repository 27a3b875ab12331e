"""The Stribeck screen (structure._stribeck_excited) does not hold a drop flat because its candidates
lie beyond the recorded speeds: there eq. (6) shows only (Fs - Fc)/v_st^2, whatever the records see."""
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_convergence import records, stribeck_truth  # noqa: E402

from telemicro_id.estimation import _offsets, default_abs_eps, default_layout  # noqa: E402
from telemicro_id.records import decimate, decimation_factor  # noqa: E402
from telemicro_id.starts import _starts  # noqa: E402
from telemicro_id.structure import STRIBECK_GROUP, _record_velocities, _stribeck_excited  # noqa: E402


def test_candidates_beyond_the_recorded_speeds_do_not_hold_a_seen_drop_flat():
    # study truth 9 (Fc/Fs = 0.63, v_st = 0.39 mm/s inside the recorded 0.74 mm/s), a 1 s loop and its 0.2 s step
    rng = np.random.default_rng(0)
    truth = [stribeck_truth(rng) for _ in range(10)][9][0]
    recs = records(truth, "loop+step", 1.0, 0.2, 190)
    coarse = [decimate(e, decimation_factor(e, 1e-3)) for e in recs]
    offs = _offsets(recs, "auto", [])
    lay = default_layout("slave", truth, recs, {"K2": truth["K2"]}, notes=[])
    starts = _starts(lay, coarse, offs, "auto")
    vmax = _record_velocities(coarse)[1]
    drops = [s for s in starts if s.states is not None and not s.flat]
    assert drops and all(s.params["v_st"] > 3 * vmax for s in drops)  # every candidate's drop beyond them
    decisions = []
    _stribeck_excited(lay, starts, coarse, offs, min(default_abs_eps(e) for e in recs), "auto", "auto", decisions)
    assert [d for d in decisions if d.what == STRIBECK_GROUP] == []  # the truth's drop is seen: not held
