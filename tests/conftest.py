"""Shared, session-scoped simulators and episodes: each JAX compile and each physics run
happens once per test session (compiles are what CPU test time is made of)."""

from __future__ import annotations

import atexit
import dataclasses
import os
import shutil
import tempfile

os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=true")
# One persistent compilation cache per test session, shared with the subprocesses that tests
# start (CLI runs, the two-device check, the notebooks' kernels): a computation compiled by one
# simulator, trainer or process is loaded, not compiled again, by the next (measured: a 14 s
# compile loads in 0.5 s; the C engine's controller, ~20 s of compiles, in ~1 s).
# Fresh per session, so a run's time never depends on an earlier one's leftovers.
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="mjx_dlo_jax_cache_")
    atexit.register(shutil.rmtree, os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5")
# Likewise for whole C-engine episodes: `make test` runs two pytest-xdist workers, each with its
# own session fixtures, and an 8 s episode costs ~10-25 s of CPU; the workers share them here.
if "MJX_DLO_TEST_EPISODES" not in os.environ:
    os.environ["MJX_DLO_TEST_EPISODES"] = tempfile.mkdtemp(prefix="mjx_dlo_test_episodes_")
    atexit.register(shutil.rmtree, os.environ["MJX_DLO_TEST_EPISODES"], ignore_errors=True)

import numpy as np
import pytest

from mjx_dlo.config import SHORT_PROBE  # noqa: F401  (the tests import it from here)

E_LO, E_HI = 1.0e4, 1.0e6

MJX_PROBE = dataclasses.replace(SHORT_PROBE, duration=0.8, t_descend=(0.0, 0.1), t_close=(0.1, 0.3),
                                t_lift=(0.3, 0.4), t_drag=(0.4, 0.8))
"""SHORT_PROBE's phases in 0.8 s, for MJX's JAX implementation on the CPU (test_mjx.py), whose
full-scene step is the suite's longest item: 8 control intervals instead of 12. In the C engine
the grasp holds (slip 0.13-0.15 mm, fingers closed from the third record) and E = 1e4 and 1e6
end 11.5 mm apart."""

@pytest.fixture
def x64():
    """The test runs with 64-bit floats (JAX's default is 32), switched back after it."""
    import jax

    with jax.enable_x64(True):
        yield


@pytest.fixture(scope="session")
def native():
    from mjx_dlo.native import NativeSimulator

    return NativeSimulator()


@pytest.fixture(scope="session")
def native_episodes(native):
    """Full 8 s scripted episodes in C MuJoCo: {(mode, E): episode}, kept in memory and in the
    session's episode directory (shared by the xdist workers; each file written whole)."""
    cache = {}

    def get(mode: int, stiffness: float):
        if (mode, stiffness) not in cache:
            path = os.path.join(os.environ["MJX_DLO_TEST_EPISODES"], f"mode{mode}_{stiffness!r}.npz")
            if os.path.exists(path):
                with np.load(path) as f:
                    cache[(mode, stiffness)] = {k: f[k] for k in f.files}
            else:
                cache[(mode, stiffness)] = native.run(mode, stiffness)
                tmp = f"{path}.{os.getpid()}.tmp.npz"
                np.savez(tmp, **cache[(mode, stiffness)])
                os.replace(tmp, path)
        return cache[(mode, stiffness)]

    return get


@pytest.fixture(scope="session")
def short_plan():
    """Mode 2 on MJX_PROBE."""
    from mjx_dlo import probes

    return probes.plan(2, probe=MJX_PROBE)


@pytest.fixture(scope="session")
def mjx_short(short_plan):
    """MJX (impl jax) on MJX_PROBE, a batch of [E_LO, E_HI]."""
    from mjx_dlo.sim import Simulator

    sim = Simulator(impl="jax", probe=MJX_PROBE)
    return sim, sim.rollout(np.array([E_LO, E_HI]), **short_plan)


def benchmark_script(name: str):
    """benchmarks/NAME.py imported as a module (the scripts are not a package)."""
    import importlib.util

    path = os.path.join(os.path.dirname(__file__), "..", "benchmarks", f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# -- datasets without physics (for the data pipeline and the estimator) --------------------
def synthetic_rollout(mode: int, broken: dict | None = None):
    """A stand-in for the simulator: features a smooth, learnable function of log E (not
    physics), with the grasped node following the TCP exactly. `broken` maps a stiffness
    test (E -> bool) to 'nan' or 'slip' to inject faults."""
    from mjx_dlo import probes
    from mjx_dlo.config import PROBE

    m = probes.mode(mode)  # a number, or a designed `probes.Mode`
    grasp = 3 * (m.grasp_vertex // 2)
    scale = 1.0 + 0.2 * (m.number if isinstance(m.number, int) else 4)

    def run(stiffness):
        n, steps = len(stiffness), PROBE.steps
        t = np.linspace(0.0, 1.0, steps)[None, :, None]
        phi = (np.log10(stiffness)[:, None, None] - 4.0) / 2.0
        along = np.linspace(-1.0, 1.0, 75)[None, None, :]
        features = 0.01 * t * np.cos(3.0 * along * (1.0 + phi)) * scale
        state = np.zeros((n, steps, 22))
        state[:, :, 14:17] = features[:, :, grasp:grasp + 3]
        for test, kind in (broken or {}).items():
            hit = np.array([test(e) for e in stiffness])
            if kind == "nan":
                features[hit, 40] = np.nan
            else:
                state[hit, 40:, 14] += 0.02  # the TCP runs 2 cm away from the grasped node
        return {"features": features.astype(np.float32), "state": state.astype(np.float32),
                "action": np.zeros((n, steps, 4), np.float32), "nodes0": np.zeros((n, 25, 3), np.float32)}

    return run


@pytest.fixture(scope="session")
def synthetic_data(tmp_path_factory):
    """{mode: dataset dir} of 60 synthetic episodes each (impl labelled 'jax', as on CPU)."""
    from mjx_dlo import data

    root = tmp_path_factory.mktemp("synthetic")
    dirs = {}
    for mode in (1, 2, 3):
        dirs[mode] = str(root / f"mode{mode}")
        data.generate(dirs[mode], data.Generation(mode=mode, impl="jax"), 60, envs=32, quiet=True,
                      rollout=synthetic_rollout(mode))
    return dirs


# -- a smooth synthetic cable (tests/fields.py): tracks at any rate and node count ----------
FIELD_CONFIG = dict(epochs=4, patience=4, batch_size=8, lr=3e-3, chunk=4)
"""Four epochs: ~50 s on a contended 2-core CPU (XLA:CPU loop bodies are slow), enough for an
estimator whose output moves with phi (test MAE ~0.04)."""


@pytest.fixture(scope="session")
def field_run(tmp_path_factory):
    """A compare-modes run (one tiny 1D CNN, Mode 2) on the smooth synthetic cable, 60
    episodes: what the report and the tracks tests point at."""
    from fields import rollout

    from mjx_dlo import compare, data, supervised

    root = tmp_path_factory.mktemp("field")
    (root / "data").mkdir()
    for mode in (2,):
        data.generate(str(root / "data" / f"mode{mode}"), data.Generation(mode=mode, impl="jax"), 60, envs=60,
                      quiet=True, rollout=rollout(mode))
    out = str(root / "cmp")
    compare.compare_modes(out, 60, supervised.TrainConfig(**FIELD_CONFIG), impl="jax", data_root=str(root / "data"),
                          quiet=True, modes=(2,))
    return out


# Longest files first: `make test`'s two xdist workers take whole files in collection order, and
# a file with minutes of setup (MJX's compile of the full scene) taken last is the run's tail.
# Only with --no-loadscope-reorder (the Makefile passes it): by default pytest-xdist >= 3.5
# reorders whole files by their number of tests, which put test_mjx.py (one test, the longest
# file) last. The rest keep their alphabetical order, which ends in short files; the notebooks
# (test_notebooks.py, test_notebooks_sim.py) sit in the middle, where the C engine's compiles are
# already in the session's cache.
_FIRST = ("test_mjx.py", "test_active.py", "test_preset.py", "test_training.py")


def pytest_collection_modifyitems(items):
    def rank(item):
        name = os.path.basename(str(item.fspath))
        return _FIRST.index(name) if name in _FIRST else len(_FIRST)

    items.sort(key=rank)  # stable: each file keeps its own order
