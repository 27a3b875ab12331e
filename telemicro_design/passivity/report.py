"""The gate's report: both parameter sets' checks, the derived quantities and the suggestions.

:func:`check_design` is what ``telemicro-design check`` runs; :class:`Report` formats it as the
table of the command line or as JSON.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from ..decomposition import shape_damping_as_printed
from ..design import Design
from .checks import CHECK_IDS, Check
from .suggestions import all_checks, suggest_design

__all__ = ["Report", "check_design"]


@dataclass(frozen=True)
class Report:
    """The checks of a design with both parameter sets, and the suggestions for failing ones.

    Attributes
    ----------
    design : Design
    checks : list of Check
        Identified-parameter checks first, then the believed-parameter ones.
    suggestions : dict
        ``"DOTTED.KEY" -> {"current", "suggested", "check", "reason"}`` (empty when all pass);
        see :func:`suggest_design`.
    corrected : Design or None
        The design with the suggestions applied (None when nothing to change).
    derived : dict
        Scaling (8), decomposition (15)-(19) and mu per parameter set.
    """

    design: Design
    checks: list
    suggestions: dict = field(default_factory=dict)
    corrected: Design | None = None
    derived: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        """True when every check holds with both parameter sets."""
        return all(c.passed for c in self.checks)

    def failed(self) -> list:
        """The failing checks."""
        return [c for c in self.checks if not c.passed]

    def get(self, cid: str, parameters: str = "identified") -> Check:
        """The check ``cid`` of the given parameter set.

        Parameters
        ----------
        cid : str
            One of :data:`CHECK_IDS`.
        parameters : {'identified', 'believed'}, optional
            Which parameter set.
        """
        for c in self.checks:
            if c.id == cid and c.parameters == parameters:
                return c
        raise KeyError(f"no check {cid!r} with {parameters} parameters; ids are {list(CHECK_IDS)}")

    def to_dict(self) -> dict:
        """``{"passed", "design", "checks": [...], "suggestions": {...}, "derived": {...}}``."""
        return {"passed": self.passed,
                "design": str(self.design.path) if self.design.path else None,
                "checks": [c.to_dict() for c in self.checks],
                "suggestions": self.suggestions,
                "derived": self.derived}

    def format_table(self) -> str:
        """Readable table: check, equation, parameters, lhs, relation, rhs, margin, pass."""
        head = f"{'check':28} {'eq.':10} {'params':10} {'lhs':>12}    {'rhs':>12} {'margin':>12}  pass"
        lines = [f"design: {self.design.path or '<design>'}"]
        for label in ("identified", "believed"):
            d = self.derived.get(label)
            if d:
                lines.append(f"  {label:10}  M1 = {d['M1']:.5g}  B1 = {d['B1']:.5g}  M_L = {d['M_L']:.5g}  "
                             f"B_L = {d['B_L']:.5g}  M_E = {d['M_E']:.5g}  B_E = {d['B_E']:.5g}  "
                             f"B_LE = {d['B_LE']:.5g}  mu = {d['mu']:.5g}")
        for note in self.derived.get("notes", []):
            lines.append(f"  note: {note}")
        lines += [head, "-" * len(head)]
        for c in self.checks:
            lines.append(f"{c.id:28} {c.equation:10} {c.parameters:10} {c.lhs:12.5g} {c.relation:>2} "
                         f"{c.rhs:12.5g} {c.margin:12.5g}  {'yes' if c.passed else 'NO'}")
        lines.append("")
        for c in self.failed():
            lines.append(f"FAILED {c.id} ({c.parameters}): {c.message}")
        if self.suggestions:
            lines.append("")
            lines.append("suggestions (nearest passing values):")
            for key, s in self.suggestions.items():
                cur = "" if s.get("current") is None else f"{s['current']:g} -> "
                sug = "(no automatic fix)" if s.get("suggested") is None else f"{s['suggested']:g}"
                lines.append(f"  {key}: {cur}{sug}  [{s['check']}] {s['reason']}")
        lines.append("")
        n = len(self.failed())
        lines.append("PASSED: every check holds with identified and believed parameters" if not n
                     else f"FAILED: {n} of {len(self.checks)} checks do not hold")
        return "\n".join(lines)


def _derived(design: Design) -> dict:
    out = {"scaling": design.scaled(), "sources": dict(design.sources)}
    p = design.identified()
    printed = shape_damping_as_printed(p["M1"], p["B1"], p["M2"], p["B2"], design.k_f)
    derived_BE = float(design.decomposition().B_E)
    notes = []
    if abs(printed - derived_BE) > 1e-6 * abs(derived_BE):
        notes.append(f"B_E as printed in (19), B1 B2/(B1 + k_f B2) = {printed:.5g}, differs from the "
                     f"derived S^-T diag(B1/k_f, B2) S^-1 value {derived_BE:.5g} N s/m (used)")
    out["notes"] = notes
    for label, bel in (("identified", False), ("believed", True)):
        d = design.decomposition(bel)
        out[label] = {"M1": design.parameters(bel)["M1"], "B1": design.parameters(bel)["B1"],
                      "M_L": d.M_L, "B_L": d.B_L, "M_E": d.M_E, "B_E": d.B_E, "B_LE": d.B_LE,
                      "S": d.S, "mu": design.mu(bel)}
    return out


def check_design(design: Design, suggest: bool = True, sampled: bool = True) -> Report:
    """Run every check with the identified and the believed parameters, then the sampled loop's.

    Parameters
    ----------
    design : Design
    suggest : bool
        Also compute the nearest passing design for failing checks (:func:`suggest_design`).
    sampled : bool
        Also check the loop the rig runs at Ts (:mod:`telemicro_design.sampled_loop`: spectral
        radius of the linearised sampled loop, actuator saturation in the simulated nominal
        scenario, ~1 s); the deployment gate always does.  False: the paper's conditions only
        (the 22 entries of :data:`CHECKS`), e.g. for sweeps.

    Returns
    -------
    Report
    """
    from ..sampled_loop import sampled_checks

    checks = all_checks(design) + (sampled_checks(design) if sampled else [])
    suggestions, corrected = {}, None
    if suggest and not all(c.passed for c in checks):
        corrected, suggestions, ok = suggest_design(design)
        if not ok:
            suggestions["_note"] = {"current": None, "suggested": None, "check": "-",
                                    "reason": "the corrected design still fails some check"}
    return Report(design, checks, suggestions, corrected, _derived(design))
