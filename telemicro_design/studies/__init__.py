"""Design studies at scale: sweeps over design keys and believed parameters, and constrained
design optimisation, on any executor of :mod:`telemicro_contract.executors` (docs/studies.md).

=================  ==============================================================================
module             concept
=================  ==============================================================================
``keys``           design keys by dotted name (``controller.Kp``), read and changed through the
                   design loader's validator
``study``          study files: base design, fixed changes, axes (grid, Latin hypercube, Monte
                   Carlo), every point validated
``sweep``          one point = the gate's checks with margins + the scenario's metrics; the table
                   (CSV, Parquet, provenance), resumable
``figures``        margins over the axes, tracking, trade-off front
``optimize``       the best tracking design with every gate check kept (COBYQA)
=================  ==============================================================================
"""
from .keys import DESIGN_KEYS, key_value, resolve_key, with_values
from .study import METHODS, Axis, Study, StudyError, load_study, study_from_dict
from .sweep import SweepResult, columns, evaluate_point, run_sweep

__all__ = ["DESIGN_KEYS", "key_value", "resolve_key", "with_values",
           "METHODS", "Axis", "Study", "StudyError", "load_study", "study_from_dict",
           "SweepResult", "columns", "evaluate_point", "run_sweep"]
