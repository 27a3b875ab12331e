"""The closed loop of section 9: true plant, operator, wall and the sampled controller.

=================  ==============================================================================
module             concept
=================  ==============================================================================
``plant``          the true plant with the operator and the wall (one RODAS3 sample)
``simulation``     one sample of controller then plant; a run of the scenario (:func:`simulate`)
``report``         the files of a run: time series, figures like Figs 6-11, summary.json
``robustness``     many runs with different believed parameters, metrics only
``linearization``  the sampled loop linearised at rest: Bode, Nyquist, margins (python-control)
=================  ==============================================================================

The names below are the package's interface (``from telemicro_design.closed_loop import
simulate``).
"""
from .plant import PLANT_STATE_NAMES, plant_function, plant_initial_state, plant_measure
from .report import FIGURES, RUN_FILES, SCENARIOS, plot_run, save_run
from .robustness import METRIC_NAMES, batch_metrics, believed_samples, metrics_step, robustness_study
from .linearization import linearize_loop, loop_gain, loop_margins
from .simulation import CHUNK, ScenarioError, SimulationResult, closed_loop_step, simulate

__all__ = [
    "PLANT_STATE_NAMES", "plant_function", "plant_initial_state", "plant_measure",
    "ScenarioError", "CHUNK", "SimulationResult", "closed_loop_step", "simulate",
    "SCENARIOS", "FIGURES", "RUN_FILES", "plot_run", "save_run",
    "METRIC_NAMES", "metrics_step", "believed_samples", "batch_metrics", "robustness_study",
    "linearize_loop", "loop_gain", "loop_margins",
]
