"""Deployment gate: the passivity and stability conditions of the paper, checked on a design.

=================  ==============================================================================
module             concept
=================  ==============================================================================
``checks``         one function per check id, the table :data:`CHECKS` (docs/passivity.md)
``report``         both parameter sets' checks, derived quantities, table and JSON
``suggestions``    the nearest passing design for failing checks
=================  ==============================================================================

The names below are the package's interface (``from telemicro_design.passivity import
check_design``).
"""
from .checks import (CHECK_IDS, CHECKS, Check, GateInputs, decay_rate_max, decay_rate_max_sdp, delta_v_max,
                     lugre_rho, lyapunov_matrices, run_checks)
from .report import Report, check_design
from .suggestions import FLYWHEEL_SAFETY, all_checks, suggest_design

__all__ = [
    "Check", "GateInputs", "CHECKS", "CHECK_IDS", "lugre_rho", "lyapunov_matrices", "delta_v_max",
    "decay_rate_max", "decay_rate_max_sdp", "run_checks",
    "Report", "check_design",
    "FLYWHEEL_SAFETY", "all_checks", "suggest_design",
]
