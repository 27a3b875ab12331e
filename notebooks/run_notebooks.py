"""Write and execute the notebooks, keeping their outputs (``make notebooks``).

Each ``make_NN.py`` writes the source of ``NN_*.ipynb`` (kept as a script so it diffs cleanly);
this runs it, executes the notebook in a Jupyter kernel with the inline backend and writes it
back with its outputs and figures, so that it shows on a code host.  Its last cell prints the
key numbers that ``tests/test_notebooks.py`` re-executes and asserts against these outputs.

    .venv/bin/python notebooks/run_notebooks.py [NN ...]     # default: every notebook
"""
from __future__ import annotations

import os
import runpy
import sys
import time
from pathlib import Path

import nbformat
from nbclient import NotebookClient

HERE = Path(__file__).resolve().parent


def execute(path: Path, timeout: int = 600) -> nbformat.NotebookNode:
    """The notebook at ``path`` executed in a fresh kernel (cwd: notebooks/), outputs kept.

    Parameters
    ----------
    path : Path
        The ``.ipynb``.
    timeout : int, optional
        Seconds allowed to one cell.

    Returns
    -------
    nbformat.NotebookNode
    """
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=timeout, kernel_name="python3", record_timing=False,
                   resources={"metadata": {"path": str(path.parent)}}).execute()
    return nb


def main(argv: list[str]) -> int:
    os.environ.pop("MPLBACKEND", None)  # the kernel's inline backend: figures become outputs
    wanted = set(argv)
    for maker in sorted(HERE.glob("make_*.py")):
        nn = maker.stem.split("_")[1]
        if wanted and nn not in wanted:
            continue
        t0 = time.perf_counter()
        runpy.run_path(str(maker), run_name="__main__")
        path = next(HERE.glob(f"{nn}_*.ipynb"))
        nbformat.write(execute(path), path)
        print(f"executed {path.name} in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
