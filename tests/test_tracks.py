"""`eval.py RUN --tracks FILE` (mjx_dlo/tracks.py): recorded node tracks of a real cable.

Tracks are sampled from the smooth synthetic cable (tests/fields.py) at other frame rates and
node counts, with noise; resampled to the model's 25 nodes at 10 Hz they must give the
features (and, through a tiny trained 1D CNN, the E) of the model's own sampling.
"""

from __future__ import annotations

import json
import os

import jax
import numpy as np
import pytest

import eval as eval_cli
from fields import positions
from mjx_dlo import tracks
from mjx_dlo.config import CABLE, PROBE, SCENE

PHI = 0.5
T_MODEL = np.arange(PROBE.steps) / SCENE.control_hz
S_MODEL = np.asarray(CABLE.tracked_vertices, float) / CABLE.segments


def _tracks(rate: float, n: int, noise_mm: float = 0.0, seed: int = 0, phi: float = PHI, t_start: float = 3.2):
    """(t, points) of the synthetic cable: `n` points, `rate` Hz, 8.5 s from an arbitrary clock."""
    t = np.arange(0.0, 8.5, 1.0 / rate)
    s = np.linspace(0.0, 1.0, n)
    p = positions(s, t, phi)
    if noise_mm:
        p = p + noise_mm * 1e-3 * np.asarray(jax.random.normal(jax.random.key(seed), p.shape), np.float64)
    return t + t_start, p


def _reference(phi: float = PHI) -> np.ndarray:
    p = positions(S_MODEL, T_MODEL, phi)
    return (p - p[:1]).reshape(PROBE.steps, -1)


@pytest.mark.parametrize("rate,n", [(10.0, 25), (30.0, 12), (7.0, 60), (100.0, 5)])
def test_resampled_tracks_give_the_models_features(rate, n):
    t, p = tracks.clean(*_tracks(rate, n))[:2]
    x = tracks.features(t, p)
    assert x.shape == (81, 75) and x.dtype == np.float32
    ref = _reference()
    err = np.abs(x - ref).max()
    # Exact at the model's own sampling; otherwise within a few percent of the 30 mm drag (five
    # points along a cable bent over 0.2 m are few).
    tol = 1e-6 if (rate, n) == (10.0, 25) else {12: 1.5e-3, 60: 1e-3, 5: 6e-3}[n]
    assert err < tol, (rate, n, err)


def test_noise_level_is_estimated_from_the_tracks():
    t, p = _tracks(30.0, 25, noise_mm=1.0)
    assert tracks.noise_level(t, p) == pytest.approx(1e-3, rel=0.25)


def test_short_gaps_and_nan_frames_are_interpolated():
    t, p = _tracks(30.0, 25)
    p[100:110] = np.nan  # 0.33 s of occlusion mid-drag: dropped, bridged by the spline
    tc, pc, info = tracks.clean(t, p)
    assert info["frames_dropped"] == 10 and info["largest_gap_s"] == pytest.approx(11 / 30)
    assert np.abs(tracks.features(tc, pc) - _reference()).max() < 1e-3


def _write(tmp_path, t, p, name="tracks.npz"):
    path = str(tmp_path / name)
    (tracks.write_csv if name.endswith(".csv") else tracks.write_npz)(path, t, p)
    return path


def _fails(capsys, argv, match):
    assert eval_cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and match in err, err


def test_bad_tracks_get_one_line_and_exit_2(tmp_path, capsys):
    run = str(tmp_path)  # never reached: the tracks are checked first
    t, p = _tracks(30.0, 25)
    _fails(capsys, [run, "--tracks", _write(tmp_path, t, p * 31.25, "big.npz")], "coordinates must be metres")
    _fails(capsys, [run, "--tracks", _write(tmp_path, t, p * 1000, "mm.npz")], "coordinates must be metres")
    _fails(capsys, [run, "--tracks", _write(tmp_path, t, p[:, :4], "four.npz")], "at least 5")
    _fails(capsys, [run, "--tracks", _write(tmp_path, t, p[..., :2], "flat.npz")], "(T, N, 3)")
    gap = np.concatenate([np.arange(0, 90), np.arange(120, len(t))])
    _fails(capsys, [run, "--tracks", _write(tmp_path, t[gap], p[gap], "gap.npz")], "a gap of 1.03 s")
    _fails(capsys, [run, "--tracks", _write(tmp_path, t[:150], p[:150], "short.npz")], "the probe lasts 8 s")
    nan0 = p.copy()
    nan0[0, 3] = np.nan
    _fails(capsys, [run, "--tracks", _write(tmp_path, t, nan0, "nan0.npz")], "first frame")
    bad_t = t.copy()
    bad_t[5] = np.nan
    _fails(capsys, [run, "--tracks", _write(tmp_path, bad_t, p, "badt.npz")], "timestamp")
    _fails(capsys, [run, "--tracks", _write(tmp_path, t, p[:, ::-1], "rev.npz")], "-y end")
    np.savez(str(tmp_path / "wrong.npz"), time=t, nodes=p)
    _fails(capsys, [run, "--tracks", str(tmp_path / "wrong.npz")], "needs arrays `t`")
    (tmp_path / "x.csv").write_text("time,a,b\n1,2,3\n")
    _fails(capsys, [run, "--tracks", str(tmp_path / "x.csv")], "header must name t, point, x, y, z")
    _fails(capsys, [run, "--tracks", str(tmp_path / "none.npz")], "is not a file")


def test_runs_without_a_scripted_mode_estimator_are_refused(tmp_path, capsys):
    root = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks", "results")
    path = _write(tmp_path, *_tracks(10.0, 25))
    _fails(capsys, [os.path.join(root, "active_h200_2026-12-13"), "--tracks", path], "is an active run")
    _fails(capsys, [os.path.join(root, "modes_h100_2026-12-13"), "--tracks", path], "holds no trained estimator")
    _fails(capsys, [str(tmp_path), "--tracks", path], "is not a modes, compare-modes")


def test_csv_and_npz_read_the_same(tmp_path):
    t, p = _tracks(12.0, 9)
    a, b = tracks.load(_write(tmp_path, t, p, "a.npz")), tracks.load(_write(tmp_path, t, p, "a.csv"))
    np.testing.assert_allclose(a[0], b[0], atol=1e-6)
    np.testing.assert_allclose(a[1], b[1], atol=1e-6)


@pytest.mark.slow  # trains a tiny 1D CNN (conftest.field_run, ~50 s on 2 contended cores)
def test_e_from_tracks_agrees_across_rates_node_counts_and_noise(field_run, tmp_path, capsys):
    run = field_run
    results = {}
    cases = ((10.0, 25, 0.0), (30.0, 12, 0.0), (7.0, 60, 0.0), (30.0, 12, 0.3), (7.0, 60, 0.3))
    for rate, n, noise in cases:
        name = f"r{rate:g}-n{n}-s{noise:g}"
        path = _write(tmp_path, *_tracks(rate, n, noise), f"{name}.csv" if n == 12 else f"{name}.npz")
        out = str(tmp_path / f"{name}.json")
        assert eval_cli.main([run, "--tracks", path, "--bootstrap", "16", "--seed", "1", "--out", out]) == 0
        line = capsys.readouterr().out.strip().splitlines()[-1]
        assert line.startswith("E = ") and "68% interval" in line and "Mode 2" in line
        with open(out) as f:
            results[(rate, n, noise)] = json.load(f)
    ref = results[(10.0, 25, 0.0)]
    # The model's own sampling through the tracks path = the estimator on the dataset layout.
    from mjx_dlo import supervised

    loaded = supervised.load_run(os.path.join(run, "mode2"))
    direct = float(supervised.predict(loaded["model"], loaded["variables"], loaded["norm"],
                                      _reference()[None].astype(np.float32))[0])
    assert ref["phi"] == pytest.approx(direct, abs=1e-4)
    for key, r in results.items():
        # Clean tracks at other rates and node counts: the same phi (measured: within 1e-3).
        # Noisy ones: within twice the noise part of the interval the command states (the
        # 4-epoch estimator is noise-sensitive: measured std 0.08-0.09 at 0.3 mm).
        tol = 0.005 if key[2] == 0 else 2 * r["phi_std_noise"]
        assert abs(r["phi"] - ref["phi"]) < tol, (key, r["phi"], ref["phi"], tol)
        lo, hi = r["stiffness_interval_pa"]
        assert lo < r["stiffness_pa"] < hi and r["phi_std"] >= r["phi_rmse_model"] > 0
        if key[2]:
            assert r["noise_m"] == pytest.approx(key[2] * 1e-3, rel=0.3) and r["phi_std_noise"] > 0
    # A compare-modes run with one estimator needs no --mode; another mode is refused in one line.
    _fails(capsys, [run, "--tracks", _write(tmp_path, *_tracks(10.0, 25)), "--mode", "3"], "no Mode 3 estimator")
