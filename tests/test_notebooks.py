"""The notebooks in notebooks/ run headless (nbclient, one kernel each) on tiny data, so that
none goes stale: the simulator tour and the identifiability study on the 1.2 s short probe
(marked slow), the mode comparison and active training on the committed GPU results
(benchmarks/results).
Outputs are never written back (the notebooks are committed without them)."""

from __future__ import annotations

import os

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOKS = sorted(f for f in os.listdir(os.path.join(ROOT, "notebooks")) if f.endswith(".ipynb"))


def test_there_are_four_notebooks_without_outputs():
    import nbformat

    assert len(NOTEBOOKS) == 4
    for name in NOTEBOOKS:
        nb = nbformat.read(os.path.join(ROOT, "notebooks", name), as_version=4)
        assert all(not c.get("outputs") and not c.get("execution_count") for c in nb.cells if c.cell_type == "code")


PHYSICS = {"01_simulator_tour.ipynb", "04_identifiability.ipynb"}
"""These two simulate in MuJoCo's C engine (short probe): measured 98 s and 49 s on 2 contended
cores, mostly the C engine's jitted rod forces compiling in a fresh kernel, so they are slow
(make test-all); the other two read the committed GPU results (measured 9 s and 28 s)."""


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in PHYSICS else n for n in NOTEBOOKS])
def test_notebook_runs_headless(name, monkeypatch):
    import nbformat
    from nbclient import NotebookClient

    monkeypatch.setenv("MPLBACKEND", "Agg")
    for var in ("MJX_DLO_TOUR_PROBE", "MJX_DLO_MODES_RUN", "MJX_DLO_ACTIVE_RUN", "MJX_DLO_IDENT_RUN"):
        monkeypatch.delenv(var, raising=False)  # the tiny defaults
    path = os.path.join(ROOT, "notebooks", name)
    nb = nbformat.read(path, as_version=4)
    NotebookClient(nb, timeout=120, kernel_name="python3", resources={"metadata": {"path": os.path.dirname(path)}}).execute()
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert not errors
