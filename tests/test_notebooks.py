"""Every notebook is committed executed (outputs and figures, so it shows on a code host) and,
re-executed here, prints the same key numbers as committed -- each within the bounds below.

The last cell of each notebook prints ``key numbers: {json}`` (``key_numbers_cell`` in the
``notebooks/make_NN.py`` that writes it); ``make notebooks`` re-executes and re-commits them.
"""
import json
import math
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))

#: notebook -> key -> (low, high): what each notebook must show (the README's and docs' numbers)
EXPECTED = {
    "01_models_and_data": {
        "M1": (7.3303, 7.3305), "B1": (491.13, 491.14),                     # Table IV: 7.3304, 491.13
        "master_step_nrmse_percent": (0.0, 0.1), "slave_1Hz_nrmse_percent": (0.0, 0.1),
        "piezo_dbo_samples": (8027, 8027),
    },
    "02_identification": {
        "master_a_error_percent": (-1.0, 1.0), "master_k_error_percent": (-1.0, 1.0),
        "slave_3Hz_validation_nrmse_percent": (0.0, 0.03),                   # noise floor ~0.015 %
        "piezo_lugre_unseen_nrmse_percent": (1.9, 2.2), "piezo_linear_unseen_nrmse_percent": (2.7, 3.0),
        "harmonic_floor_ratio": (0.67, 0.71),                                # docs/real_data.md: 0.69
    },
    "03_passivity_design": {
        "paper_table_iv_passes": (False, False), "corrected_passes": (True, True),
        "grid_pass_fraction": (0.3, 0.9), "phase_margin_deg": (30.0, 60.0), "gain_margin_db": (10.0, 30.0),
        "stability_margin": (0.4, 1.0), "slave_follows_master_1Hz": (0.97, 1.03),
    },
    "04_closed_loop": {
        "robustness_stable": (200, 200), "robustness_runs": (200, 200), "energy_bound_J": (135.15, 135.17),
        "robustness_energy_max_J": (0.0, 1e-2), "contact_force_max_N": (0.4, 0.6),
        "position_error_rms_um.paper_table_iv": (0.25, 0.35),                # README: 0.31 um
        "position_error_rms_um.paper_shape_flywheels_off": (1.4, 1.9),       # 1.65 um
    },
    "05_codegen_runtime": {
        "free_clock_cycles": (150000, 150000), "log_dropped": (0, 0), "c_vs_python_max_relative": (0.0, 1e-9),
        "fit_nrmse_percent": (0.0, 0.05),
    },
    "06_design_study": {
        "grid_points": (9, 9), "grid_passed": (1, 9), "mc_points": (8, 8), "mc_passed": (0, 8),
        "optimised_passes": (True, True), "optimisation_improvement": (1.0, 1e3),   # docs/studies.md: 9.7x at 15 s
    },
}


def key_numbers(nb) -> dict:
    """The notebook's ``key numbers:`` line, flattened (``a.b`` for nested keys).

    A cell's stdout outputs are joined first: the kernel may send one print in several chunks (seen
    once: "key numbers:" in one output, its JSON in the next)."""
    for cell in reversed(nb.cells):
        text = "".join(o.get("text", "") for o in cell.get("outputs", [])
                       if o.get("output_type") == "stream" and o.get("name") == "stdout")
        if "key numbers:" not in text:
            continue
        raw = json.loads(text.split("key numbers:", 1)[1].strip().splitlines()[0])
        flat = {}
        for k, v in raw.items():
            if isinstance(v, dict):
                flat.update({f"{k}.{kk}": vv for kk, vv in v.items()})
            else:
                flat[k] = v
        return flat
    return {}


def _same(a, b) -> bool:
    if isinstance(a, bool) or isinstance(b, bool) or isinstance(a, int) and isinstance(b, int):
        return a == b
    return math.isclose(a, b, rel_tol=1e-3, abs_tol=1e-12)


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_notebook_shows_and_reexecutes_to_its_key_numbers(path, tmp_path, monkeypatch):
    committed = nbformat.read(path, as_version=4)
    shown = key_numbers(committed)
    figures = sum("image/png" in o.get("data", {}) for c in committed.cells for o in c.get("outputs", []))
    errors = [o for c in committed.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert shown and figures >= 1 and not errors, f"{path.name}: commit it executed (make notebooks)"
    monkeypatch.setenv("TELEMICRO_NB_OUT", str(tmp_path))
    fresh_nb = nbformat.read(path, as_version=4)
    NotebookClient(fresh_nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    fresh = key_numbers(fresh_nb)
    expected = EXPECTED.get(path.stem, {})
    assert expected, f"{path.name}: add its key numbers to EXPECTED"
    for key, (lo, hi) in expected.items():
        assert key in fresh, f"{path.name}: no key number {key}"
        assert lo <= fresh[key] <= hi, f"{path.name}: {key} = {fresh[key]}, expected {lo} ... {hi}"
    stale = {k: (shown.get(k), v) for k, v in fresh.items() if k not in shown or not _same(shown[k], v)}
    assert not stale, f"{path.name}: committed outputs are stale (committed, now): {stale}; run make notebooks"


def test_there_are_notebooks():
    assert {"01", "02", "03", "04", "05"} <= {p.stem[:2] for p in NOTEBOOKS}
