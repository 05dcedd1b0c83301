"""The two notebooks that simulate in MuJoCo's C engine run headless (nbclient, one kernel
each) on their tiny defaults: the simulator tour (4 episodes of the 1.2 s short probe) and the
identifiability study (Mode 2, 2 stiffnesses, central differences: 4 episodes). Measured 36 s
and 39 s in a `make test` run on 2 cores shared with another job, 23 s and 22 s each in a
kernel of their own with the compiles in the cache.

Where the time goes, measured in a fresh kernel on 2 shared cores: ~20 s of XLA compiles of
the controller's inverse kinematics (`controller._solve_jit`, `_error_jit` and the jitted
`command`; the rod forces take 0.7 s), which the session's persistent compilation cache
(conftest.py, inherited by the kernels) turns into ~1 s of loading when any earlier process of
the session compiled them (any C-engine episode does); ~4 s of importing and ~3.5 s of
tracing; 1.4 s per start posture (`controller.initial_posture`, memoized per process: modes 1
and 2 share one) and ~1.5 s per episode. (Those figures are from before the controller's
kinematics got XLA:CPU's classic emitters, `mjx_dlo._xla`, which make each of its solves ~30x
cheaper: 14.5-14.8 s per notebook in a `make test` run after.) The two together in one file:
the first pays the compiles when the cache is cold, the second loads them."""

from __future__ import annotations

import pytest
from notebook_run import execute


@pytest.mark.parametrize("name", ["01_simulator_tour.ipynb", "04_identifiability.ipynb"])
def test_notebook_runs_headless(name, monkeypatch):
    execute(name, monkeypatch)
