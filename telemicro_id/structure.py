"""What the records decide: which parameters a fit moves, and the numbers behind each decision.

Three kinds of decision, each printed by ``telemicro-id fit`` as a note:

* **structural** (:func:`held_by_structure`): what no v -> q (or v -> theta) record can
  determine whatever its excitation -- the master's J and L_eff with F1 = 0, the common force
  scale of eqs. (5)-(6) when no force-scale parameter is known, the split of B2 + sigma2;
* **excitation** (:func:`unexcited`): at the start values, the Gauss-Newton covariance of
  the output-error fit with each record's noise level predicts how well each free column
  would be determined; a column the records cannot pin down within a factor
  ``exp(UNSEEN_STD)`` is held before solving (a step alone does not excite the LuGre loop);
* **statistical** (:func:`f_test`): a group of parameters (the Stribeck curve Fc/Fs, v_st;
  the inertia M2) is fitted only when freeing it lowers the misfit by more than noise would:
  an F-test of the two fits' costs at level ``F_TEST_LEVEL``, with the effective number of
  samples of coloured residuals (lag-1 autocorrelation rho: N (1 - rho)/(1 + rho)), so that
  a misfit the model structure cannot remove does not pass for information.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from scipy.stats import f as f_dist

from .layout import SLAVE_FORCE_SCALE
from .parameters import ParameterError, ParameterSet

__all__ = ["UNSEEN_STD", "F_TEST_LEVEL", "STRIBECK_GROUP", "Decision",
           "held_by_structure", "unexcited", "effective_samples",
           "f_test"]

#: A free column whose predicted standard deviation (log scale) exceeds this is not excited by
#: the records: the data could not tell it within a factor e^3 = 20.
UNSEEN_STD = 3.0
#: Level of the F-test that decides whether a group of parameters is fitted.
F_TEST_LEVEL = 1e-3
#: The name of the Stribeck group (Fc/Fs, v_st) in the structure decisions.
STRIBECK_GROUP = "Stribeck curve (Fc/Fs, v_st)"


@dataclass(frozen=True)
class Decision:
    """One decision about the structure of a fit.

    Attributes
    ----------
    what : str
        The parameter or group, e.g. ``"Stribeck curve (Fc/Fs, v_st)"``.
    fitted : bool
        True when the records decided to fit it, False when it is held.
    detail : str
        The numbers behind the decision.
    """

    what: str
    fitted: bool
    detail: str

    def note(self) -> str:
        return f"{self.what}: {'fitted' if self.fitted else 'held'} -- {self.detail}"


def held_by_structure(model: str, init: ParameterSet, fix: Mapping[str, float], free: Sequence[str] | None,
                      priors: Mapping[str, tuple], notes: list) -> tuple[dict, list]:
    """The parameters no record of this kind can determine: ``(fix, tie)`` with the reasons in ``notes``.

    Master: J and L_eff (a voltage -> angle record with F1 = 0 does not see them; J from the
    datasheet).  Slave: K2 when no force-scale parameter is given (held, or with a prior):
    eqs. (5)-(6) map p and c*p onto the same v -> q2; B2 and sigma2 tied (only their sum acts).

    Parameters
    ----------
    model : {"master", "slave"}
    init : ParameterSet
        Start values (the held ones are taken from it).
    fix : mapping
        Parameters the user holds [units of the parameters].
    free : sequence of str or None
        Parameters the user wants fitted (None: all).
    priors : mapping
        ``name -> (mean, std)``; a prior on a force-scale parameter sets the scale.
    notes : list
        Gets one sentence per decision.
    """
    fix = dict(fix)
    tie: list = []
    if model == "master":
        if free is None:
            for n in ("J", "L_eff"):
                if n not in fix:
                    fix[n] = init[n]
            notes.append("J and L_eff held (a voltage -> angle record with F1 = 0 does not see them; "
                         "J from the datasheet): B = a*J, K = k*J, M1, B1 follow")
        return fix, tie
    scale_known = any(fix.get(n, 0.0) > 0 for n in SLAVE_FORCE_SCALE) or any(n in priors for n in SLAVE_FORCE_SCALE)
    if not scale_known and (free is None or "K2" in free):
        if fix.get("K2", init["K2"]) <= 0:
            raise ParameterError("no force scale: K2 = 0 (a stage without a spring) fixes none; "
                                 "give one force-scale parameter, e.g. --fix M2=VALUE or --prior M2=MEAN:STD")
        fix["K2"] = init["K2"]
        notes.append(f"K2 held at {init['K2']:.6g} N/m: with no force-scale parameter given, "
                     "M2, B2, K2, K_prime and the LuGre forces are identifiable only up to a "
                     "common factor -- give the datasheet stiffness (--fix K2=VALUE)")
    if "B2" not in fix and "sigma2" not in fix:
        tie.append(("B2", "sigma2"))
        notes.append("B2 and sigma2 fitted as their sum B2+sigma2 (they multiply the same q2dot "
                     "in eqs. (5)-(6)); the split is kept as in the start values")
    return fix, tie


def unexcited(layout, records, offsets, protect: Sequence[str] = ()) -> list[tuple[str, float]]:
    """Free columns the records do not excite at ``layout.reference``, worst first.

    Repeatedly drops the column of largest predicted standard deviation (log scale) while it is
    above :data:`UNSEEN_STD`; returns ``[(column name, predicted std), ...]``.

    Parameters
    ----------
    layout : ParameterLayout
        The free columns and the start.
    records : list of Record
        The records along the start's trajectories.
    offsets : sequence of bool
        Output offsets estimated.
    protect : sequence of str, optional
        Columns decided elsewhere (never dropped here).
    """
    from .identifiability import predicted_std

    out = []
    lay = layout
    while lay.nf:
        std = predicted_std(lay, records, offsets)
        cand = [(float(sd), c.name) for sd, c in zip(std, lay.columns) if c.name not in protect]
        if not cand:
            break
        sd, name = max(cand)
        if not sd > UNSEEN_STD:
            break
        out.append((name, sd))
        lay = lay.restrict(lay.column(name).moves)
    return out


def effective_samples(residuals: Sequence[np.ndarray]) -> float:
    """Independent samples in coloured residuals: sum_e N_e (1 - rho_e)/(1 + rho_e), rho_e >= 0 the
    lag-1 autocorrelation of record e's residual (an AR(1) approximation).

    Parameters
    ----------
    residuals : sequence of numpy.ndarray
        One residual per record [unit of the output].
    """
    n = 0.0
    for r in residuals:
        r = np.asarray(r, float) - np.mean(r)
        den = float(r @ r)
        rho = float(r[:-1] @ r[1:]) / den if den > 0 and len(r) > 2 else 0.0
        rho = min(max(rho, 0.0), 0.9999)
        n += len(r) * (1.0 - rho) / (1.0 + rho)
    return max(n, 1.0)


def f_test(cost_null: float, cost_alt: float, k: int, n_eff: float) -> tuple[float, float, bool]:
    """F-test of a nested pair of fits: ``(F, threshold, alternative significant)``.

    ``cost_*``: the data part of the NLP cost, sum (r/s)^2 / (2 N), at the null (fewer
    parameters) and alternative fit; ``k`` parameters more in the alternative; ``n_eff``
    effective samples (:func:`effective_samples`).  F = n_eff (c0 - c1)/(k c1) against the
    F(k, n_eff) quantile at 1 - :data:`F_TEST_LEVEL`.

    Parameters
    ----------
    cost_null, cost_alt : float
        Misfits of the smaller and the larger fit.
    k : int
        Parameters more in the larger one.
    n_eff : float
        Effective samples.
    """
    if not (math.isfinite(cost_alt) and cost_alt > 0):
        return math.nan, math.nan, False
    if not math.isfinite(cost_null):
        return math.inf, math.nan, True
    F = n_eff * (cost_null - cost_alt) / (k * cost_alt)
    thr = float(f_dist.ppf(1.0 - F_TEST_LEVEL, k, max(n_eff - k, 1.0)))
    return float(F), thr, bool(F > thr)
