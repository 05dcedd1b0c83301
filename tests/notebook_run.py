"""Executes one notebook of notebooks/ headless (nbclient, a fresh kernel of its own) on its
tiny defaults, for tests/test_notebooks.py and tests/test_notebooks_sim.py. The kernel inherits
the test session's environment, so the session's persistent JAX compilation cache
(conftest.py) serves it too. Outputs are never written back (the notebooks are committed
without them)."""

from __future__ import annotations

import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(f for f in os.listdir(os.path.join(ROOT, "notebooks")) if f.endswith(".ipynb"))
PARAMETERS = ("MJX_DLO_TOUR_PROBE", "MJX_DLO_MODES_RUN", "MJX_DLO_ACTIVE_RUN", "MJX_DLO_IDENT_RUN")


def execute(name: str, monkeypatch) -> None:
    import nbformat
    from nbclient import NotebookClient

    monkeypatch.setenv("MPLBACKEND", "Agg")
    for var in PARAMETERS:
        monkeypatch.delenv(var, raising=False)  # the tiny defaults
    path = os.path.join(ROOT, "notebooks", name)
    nb = nbformat.read(path, as_version=4)
    # timeout is per cell: the longest (a C-engine study with a cold compile cache) took ~40 s
    # on 2 shared cores.
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": os.path.dirname(path)}}).execute()
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors, [f"{e['ename']}: {e['evalue']}" for e in errors]
