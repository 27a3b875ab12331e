"""telemicro_id: the master (eqs. (2)-(4)) and LuGre slave (eqs. (5)-(6)) models, logged experiments
and their identification.

The everyday API, importable from the package (loaded on first use, so ``import telemicro_id``
stays light)::

    from telemicro_id import load_experiment, fit, validate, linearize
    exp = load_experiment("run.csv", units={"position": "um"})
    res = fit([exp], fix={"K2": 3e5})            # the model from the experiments' kind
    G = linearize(res.params, "presliding")      # a control.StateSpace

Progress goes to :mod:`logging` (logger ``telemicro_id``): ``logging.basicConfig(level="INFO")``
shows it.
"""
from telemicro_contract import __version__, lazy_api

#: name -> module of the lazily imported API
_API = {
    "load_experiment": "experiments", "save_experiment": "experiments", "Experiment": "experiments",
    "ExperimentError": "experiments", "PlausibilityWarning": "experiments",
    "fit": "api", "validate": "api",
    "linearize": "linearization",
    "ParameterSet": "parameters", "load_parameters": "parameters", "save_parameters": "parameters",
    "paper_parameters": "parameters",
    "simulate_experiment": "simulate", "nrmse": "simulate",
    "plot_fit": "fitplots",
    "FitResult": "estimation", "FitError": "estimation",
}

__all__ = ["__version__", *_API]


__getattr__, __dir__ = lazy_api(__name__, _API)
