"""The notebooks in notebooks/ run headless (nbclient, one kernel each) on tiny data, so that
none goes stale. This file: the two that read the committed GPU results (benchmarks/results),
the mode comparison and active training (measured 7 s and 15 s in a `make test` run on 2
shared cores); the two that simulate in the C engine are in tests/test_notebooks_sim.py (a
file of their own, so that `make test`'s two workers, which take whole files, can run the
halves side by side)."""

from __future__ import annotations

import os

import pytest
from notebook_run import NOTEBOOKS, ROOT, execute

SIMULATING = {"01_simulator_tour.ipynb", "04_identifiability.ipynb"}
"""Executed by tests/test_notebooks_sim.py."""


def test_there_are_four_notebooks_without_outputs():
    import nbformat

    assert len(NOTEBOOKS) == 4 and SIMULATING <= set(NOTEBOOKS)
    for name in NOTEBOOKS:
        nb = nbformat.read(os.path.join(ROOT, "notebooks", name), as_version=4)
        assert all(not c.get("outputs") and not c.get("execution_count") for c in nb.cells if c.cell_type == "code")


@pytest.mark.parametrize("name", [n for n in NOTEBOOKS if n not in SIMULATING])
def test_notebook_runs_headless(name, monkeypatch):
    execute(name, monkeypatch)
