"""telemicro_design: controller designs, the passivity gate and the closed loop of section 9.

The everyday API (loaded on first use)::

    from telemicro_design import load_design, check_design, simulate, linearize_loop
    d = load_design("data/designs/corrected_table_iv.toml")
    report = check_design(d)               # every passivity/stability check
    run = simulate(d, duration=2.0)        # the controller on the true plant
    G = linearize_loop(d)                  # the sampled loop at rest, a control.StateSpace
"""
from telemicro_contract import __version__, lazy_api

_API = {
    "load_design": "design", "save_design": "design", "Design": "design", "DesignError": "design",
    "check_design": "passivity",
    "simulate": "closed_loop", "save_run": "closed_loop", "plot_run": "closed_loop",
    "linearize_loop": "closed_loop", "loop_gain": "closed_loop", "loop_margins": "closed_loop",
}

__all__ = ["__version__", *_API]


__getattr__, __dir__ = lazy_api(__name__, _API)
