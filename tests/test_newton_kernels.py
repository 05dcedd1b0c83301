"""benchmarks/newton_kernels.py: one-line errors, and a small run on Warp's CPU device whose
structured search direction matches MuJoCo Warp's dense one."""

from __future__ import annotations

import json

import pytest

from conftest import benchmark_script


def _module():
    return benchmark_script("newton_kernels")


@pytest.mark.parametrize("argv, message", [
    (["--envs", "0"], "error: argument --envs"),
    (["--device", "tpu"], "error: argument --device: invalid choice"),
    ([], "error: newton_kernels needs a CUDA GPU, or --device cpu"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    wp = pytest.importorskip("warp")
    if not argv and wp.is_cuda_available():
        pytest.skip("a GPU is here")
    assert _module().main([str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(message)
    assert not (tmp_path / "out").exists()


def test_hessians_are_positive_definite_in_the_pattern():
    import numpy as np

    from mjx_dlo import _warp_newton as wn

    split = wn.ArrowBand(nv=20, band_dofs=14, bandwidth=2)
    h = _module().hessians(split, 24, 11, np.random.default_rng(0), distinct=3)
    assert h.shape == (11, 24, 24) and h.dtype == np.float32
    np.testing.assert_array_equal(h[3], h[0])  # tiled
    assert split.covers(np.abs(h[0, :20, :20]) > 0) and (h[0, 20:, 20:] == np.eye(4)).all()
    assert (np.linalg.eigvalsh(h[:3].astype(np.float64)) > 0).all()


def test_cpu_run_times_all_four_and_agrees_with_the_dense_solve(tmp_path):
    pytest.importorskip("warp")
    from mjx_dlo import _warp_newton as wn
    from mjx_dlo.scene import build_model

    # With the structured factorization installed, as a warp Simulator built earlier in the same
    # process leaves it (its solver context is too small for the dense factor: heap corruption).
    installed_here = wn._ORIGINAL is None
    wn.install(build_model())
    try:
        assert _module().main([str(tmp_path / "out"), "--device", "cpu", "--envs", "3", "--repeats", "2"]) == 0
    finally:
        if installed_here:
            wn.uninstall()
    r = json.loads((tmp_path / "out" / "newton_kernels.json").read_text())
    assert r["envs"] == 3 and r["split"] == {"nv": 156, "band_dofs": 147, "bandwidth": 5}
    assert len(r["ms_median"]) == 4 and all(v > 0 for v in r["ms_median"].values())
    assert r["search_max_rel_diff"] < 1e-4
    assert "| factorize + solve, structured |" in (tmp_path / "out" / "newton_kernels.md").read_text()
