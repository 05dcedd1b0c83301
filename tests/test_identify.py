"""Model-based identification: the spline / search / interval arithmetic on trajectory
families with a known answer (no physics), one C-engine case on the short probe (a held-out
stiffness between grid points), the identify and robustness commands on a synthetic dataset
with a planted library, occlusion, and bad input."""

from __future__ import annotations

import json
import math
import os

import jax
import numpy as np
import pytest
from conftest import SHORT_PROBE, synthetic_rollout

from mjx_dlo import cli, data, probes
from mjx_dlo import identifiability as ident
from mjx_dlo import identify as idf
from mjx_dlo.config import CABLE, IDENTIFICATION, PROBE, stiffness_from_phi
from mjx_dlo.errors import DataError

CHI = math.sqrt(IDENTIFICATION.chi2_1dof)


def cubic_family(key: jax.Array, steps: int = 13, dim: int = 75):
    """Y(phi) = a + b phi + c phi^2 + d phi^3 (steps, dim): a not-a-knot cubic spline through
    4 or more grid points reproduces it exactly, so the model is exact between the points."""
    ka, kb, kc, kd = jax.random.split(key, 4)
    a, b, c, d = (np.asarray(jax.random.normal(k, (steps, dim))) * s
                  for k, s in ((ka, 0.01), (kb, 0.002), (kc, 0.001), (kd, 0.0005)))
    return lambda phi: a + b * phi + c * phi**2 + d * phi**3


def library_of(f, points: int) -> idf.Library:
    grid = np.linspace(0.0, 1.0, points)
    return idf.Library(grid, np.stack([f(p) for p in grid]))


# -- the arithmetic ------------------------------------------------------------------------
def test_on_a_linear_family_the_estimate_and_interval_are_least_squares_in_closed_form():
    ka, kb, kn = jax.random.split(jax.random.key(0), 3)
    a = np.asarray(jax.random.normal(ka, (13, 75))) * 0.01
    b = np.asarray(jax.random.normal(kb, (13, 75))) * 0.002
    lib = library_of(lambda p: a + b * p, 6)
    sigma, phi = 1e-3, 0.437
    y = a + b * phi + sigma * np.asarray(jax.random.normal(kn, a.shape))
    e = idf.estimate(lib, y, sigma)
    ls = float(((y - a) * b).sum() / (b * b).sum())
    half = CHI * sigma / np.linalg.norm(b)
    assert e["phi_hat"] == pytest.approx(ls, abs=1e-6)
    # SSE is exactly quadratic here: profile = Laplace = ls +- 1.96 sigma / |b|.
    np.testing.assert_allclose(e["interval"], [ls - half, ls + half], atol=1e-6)
    np.testing.assert_allclose(e["laplace_interval"], [ls - half, ls + half], atol=1e-6)
    assert e["interval_method"] == "profile" and e["clipped"] == [False, False]
    assert e["crb_phi"] == pytest.approx(sigma / np.linalg.norm(b), rel=1e-6)
    assert e["stiffness_hat_pa"] == pytest.approx(stiffness_from_phi(e["phi_hat"]))


def test_profile_interval_covers_95_percent_on_a_nonlinear_family():
    f = cubic_family(jax.random.key(1))
    lib = library_of(f, 5)
    sigma, draws = 2e-3, 300
    phis = np.asarray(jax.random.uniform(jax.random.key(2), (draws,), minval=0.1, maxval=0.9))
    noise = sigma * np.asarray(jax.random.normal(jax.random.key(3), (draws, 13, 75)))
    est = [idf.estimate(lib, f(p) + n, sigma) for p, n in zip(phis, noise, strict=True)]
    errors = np.array([e["phi_hat"] for e in est]) - phis
    covered = np.mean([e["interval"][0] <= p <= e["interval"][1] for e, p in zip(est, phis, strict=True)])
    # Binomial sd at n = 300 is 0.013: 0.95 +- 3 sd.
    assert 0.91 <= covered <= 0.99, covered
    crb = np.mean([e["crb_phi"] for e in est])
    assert abs(errors.mean()) < 4 * crb / math.sqrt(draws)  # unbiased
    assert errors.std() == pytest.approx(crb, rel=0.15)  # efficient: the bound is attained
    s = idf.summary([e | {"phi_true": float(p)} for e, p in zip(est, phis, strict=True)])
    assert s["coverage"] == pytest.approx(covered) and s["mae_phi"] == pytest.approx(np.abs(errors).mean())
    assert s["mean_interval_width"] == pytest.approx(2 * CHI * crb, rel=0.1)


def test_noise_free_recovery_between_grid_points_and_sigma_from_the_residual():
    along = np.linspace(-1.0, 1.0, 75)[None, :]
    t = np.linspace(0.0, 1.0, 13)[:, None]
    f = lambda p: 0.01 * t * np.cos(3.0 * along * (1.0 + p))  # noqa: E731  (not polynomial)
    lib = library_of(f, 11)
    for phi in (0.0, 0.137, 0.55, 0.981, 1.0):
        e = idf.estimate(lib, f(phi))
        assert abs(e["phi_hat"] - phi) < 2e-4, (phi, e["phi_hat"])
        assert not e["sigma_given"] and e["sigma_m"] >= IDENTIFICATION.sigma_floor
        assert e["interval"][0] <= e["phi_hat"] <= e["interval"][1]
    # A minimum on the bound: the interval is clipped there, and says so.
    assert idf.estimate(lib, f(0.0))["clipped"][0]


def test_missing_nodes_are_left_out_of_the_residual():
    f = cubic_family(jax.random.key(4))
    lib = library_of(f, 6)
    y = f(0.3).copy()
    hidden = [0, 7, 24]
    w = idf.node_mask(hidden, 13)
    corrupted = y.reshape(13, 25, 3).copy()
    corrupted[:, hidden] += 0.5  # whatever a tracker reports for an occluded node
    e = idf.estimate(lib, corrupted.reshape(13, 75), 1e-3, w)
    assert e["phi_hat"] == pytest.approx(0.3, abs=1e-6) and e["coordinates_used"] == 13 * 22 * 3
    assert idf.estimate(lib, corrupted.reshape(13, 75), 1e-3)["phi_hat"] != pytest.approx(0.3, abs=1e-3)


def test_occlusion_and_interpolation_along_the_cable():
    hidden = idf.occlusion(jax.random.key(0), 50, 4)
    assert hidden.shape == (50, 4) and all(len(set(h)) == 4 for h in hidden)
    np.testing.assert_array_equal(hidden, idf.occlusion(jax.random.key(0), 50, 4))
    assert len({tuple(h) for h in hidden}) > 40  # per episode, not one fixed set
    # A cable whose nodes lie on a line is filled exactly inside; ends copy their neighbour.
    nodes = np.arange(25)[None, :, None] * np.array([1.0, 2.0, -0.5])[None, None, :] * np.ones((3, 1, 1))
    feats = nodes.reshape(1, 3, 75)
    filled = idf.interpolate_missing(feats, np.array([[0, 5, 6, 24]])).reshape(3, 25, 3)
    np.testing.assert_allclose(filled[:, 5:7], nodes[:, 5:7])
    np.testing.assert_allclose(filled[:, 0], nodes[:, 1])
    np.testing.assert_allclose(filled[:, 24], nodes[:, 23])


def test_episodes_from_another_start_state_are_refused():
    n0 = np.zeros((3, 25, 3))
    assert idf.check_start(n0, n0[0])["nodes0_spread_m"] == 0.0
    moved = n0.copy()
    moved[1, 4, 0] = 1e-3  # one node of one episode starts 1 mm away
    with pytest.raises(DataError, match="start states differ"):
        idf.check_start(moved, n0[0])
    with pytest.raises(DataError, match="start states differ"):
        idf.check_start(n0, n0[0] + 5e-4)
    assert idf.check_start(None, None) == {"nodes0_known": False}


# -- the C engine on the short probe ---------------------------------------------------------
@pytest.mark.slow
def test_c_engine_recovers_a_held_out_stiffness_between_grid_points(tmp_path):
    """Library of 6 C-engine episodes (phi step 0.2) on the 1.2 s probe, mode 2; the held-out
    episode at phi 0.33 (between 0.2 and 0.4) is simulated afresh; a second build reads the
    cache. One simulator for all. Slow: 71-117 s measured on 2 shared cores (7 short episodes
    of 8-12 s each under load, plus the controller's compile)."""
    lib = idf.build_library(str(tmp_path), 2, 6, "native", SHORT_PROBE)
    files = sorted(os.listdir(lib.info["folder"]))
    assert lib.info["episode_s"] > 0 and len(files) == 6
    truth = 0.33
    held = idf.native_simulator(SHORT_PROBE).run(2, float(stiffness_from_phi(truth)))
    obs = idf.Observations(np.asarray(held["features"], np.float64)[None], 2, np.array([truth]),
                           np.asarray(held["nodes0"])[None], {})
    start = idf.check_start(obs.nodes0, idf.start_nodes(2, SHORT_PROBE))
    assert start["nodes0_vs_library_m"] < 1e-6  # one start state, whatever the stiffness
    (clean,), (noisy,) = idf.identify(lib, obs, 0.0), idf.identify(lib, obs, 1.0, seed=0)
    print(json.dumps({"noise_free_error": clean["phi_hat"] - truth, "noisy_error": noisy["phi_hat"] - truth,
                      "noisy_interval": noisy["interval"], "crb": noisy["crb_phi"]}))
    # Measured: -0.0016 noise-free (the spline's interpolation error over a 0.2 step on this
    # short probe; -0.0024 at phi 0.71), +0.0016 with 1 mm noise (interval [0.278, 0.381],
    # CRB 0.027: the 1.2 s probe's 3 cm drag says far less than the paper's 15 cm).
    assert abs(clean["phi_hat"] - truth) < 0.006
    assert abs(noisy["phi_hat"] - truth) < 4 * noisy["crb_phi"] + 0.006
    assert noisy["interval"][0] <= truth <= noisy["interval"][1]
    stamps = [os.stat(os.path.join(lib.info["folder"], f)).st_mtime_ns for f in files]
    again = idf.build_library(str(tmp_path), 2, 6, "native", SHORT_PROBE)
    np.testing.assert_array_equal(again.trajectories, lib.trajectories)
    assert [os.stat(os.path.join(lib.info["folder"], f)).st_mtime_ns for f in files] == stamps


def _episode(path, features, phi: float = 0.5, **extra):
    np.savez(path, features=features, mode=np.int32(2), phi=np.float64(phi), **extra)
    return str(path)


# -- the commands on a synthetic dataset -------------------------------------------------------
@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """A synthetic mode-2 dataset (smooth in phi, not physics) whose t = 0 nodes are the
    library's, and its library planted in the C engine's cache files: the commands run end
    to end without physics."""
    root = tmp_path_factory.mktemp("identify")
    # The cable's rest vertices stand in for the C engine's settled start (`start_nodes`,
    # checked against a real episode in the slow C-engine test): no controller compile here.
    start = np.stack([probes.rest_vertex(v) for v in CABLE.tracked_vertices])
    rollout = synthetic_rollout(2)

    def run(stiffness):
        out = rollout(stiffness)
        out["nodes0"][:] = start
        return out

    dataset = str(root / "data")
    data.generate(dataset, data.Generation(mode=2, impl="native"), 12, envs=12, quiet=True, rollout=run)
    library = root / "library"
    folder = idf.library_root(str(library), "native", PROBE)
    os.makedirs(folder)
    grid = ident.phi_grid(11)
    feats = rollout(stiffness_from_phi(grid))["features"]
    for p, f in zip(grid, feats, strict=True):
        ident.save_npz(os.path.join(folder, f"mode2-phi{p:+.6f}.npz"), features=f.astype(np.float64),
                       wall_s=np.float64(1.0))
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(idf, "start_nodes", lambda mode, probe=PROBE: start)
        yield {"data": dataset, "library": str(library), "root": root}


def test_identify_command_writes_estimates_and_summary(planted, capsys):
    out = planted["root"] / "ident.json"
    argv = ["identify", "--data", planted["data"], "--library", planted["library"], "--grid-points", "11",
            "--noise-mm", "1", "--out", str(out)]
    assert cli.main(argv) == 0
    printed = json.loads(capsys.readouterr().out)
    result = json.loads(out.read_text())
    s = result["summary"]
    assert printed["mae_phi"] == s["mae_phi"] and s["episodes"] == s["with_truth"] == 12
    assert s["library_build_s"] == pytest.approx(11.0)  # the planted files' wall_s: no physics ran
    assert s["mae_phi"] < 3 * s["expected_mae_bound"] + 1e-3 and 0.5 <= s["coverage"] <= 1.0
    assert result["start_state"]["nodes0_spread_m"] == 0.0 and result["start_state"]["nodes0_vs_library_m"] < 1e-6
    e = result["episodes"][0]
    assert {"phi_hat", "stiffness_hat_pa", "interval", "phi_true", "laplace_interval"} <= set(e)
    # Occlusion through the command: fewer coordinates used.
    assert cli.main([*argv[:-2], "--missing", "5", "--out", str(out)]) == 0
    used = json.loads(out.read_text())["episodes"][0]["coordinates_used"]
    assert used == 81 * 20 * 3


def test_robustness_command_table_json_and_figure(planted, capsys):
    out = planted["root"] / "robust"
    assert cli.main(["robustness", "--data", planted["data"], "--library", planted["library"], "--grid-points", "11",
                     "--noise-mm", "0,2", "--missing", "0,4", "--out", str(out)]) == 0
    assert {"robustness.json", "robustness.md", "mae_vs_noise.png"} <= set(os.listdir(out))
    rows = json.loads((out / "robustness.json").read_text())["rows"]
    assert [(r["missing"], r["noise_mm"]) for r in rows] == [(0, 0.0), (0, 2.0), (4, 0.0), (4, 2.0)]
    assert rows[1]["mae_phi"] > rows[0]["mae_phi"]  # noise costs accuracy
    assert "| model-based | 4 | 2 |" in (out / "robustness.md").read_text()


def test_robustness_includes_learned_estimators_on_the_same_observations(planted):
    lib = idf.Library(ident.phi_grid(11), np.stack([
        synthetic_rollout(2)(stiffness_from_phi(np.array([p])))["features"][0] for p in ident.phi_grid(11)]))
    obs = idf.observations(planted["data"])
    seen = []

    def oracle(x):  # a stand-in learned estimator: records its inputs, answers the truth
        seen.append(x)
        return obs.phi

    rows = idf.robustness(lib, obs, (1.0,), (3,), seed=0, learned={"oracle": oracle})["rows"]
    assert [r["estimator"] for r in rows] == ["model-based", "oracle"] and rows[1]["mae_phi"] == 0.0
    # It saw the noisy observations with the hidden nodes interpolated, never the raw ones.
    assert seen[0].shape == obs.features.shape and np.isfinite(seen[0]).all()
    assert not np.allclose(seen[0], obs.features, atol=1e-4)


def test_robustness_command_with_a_trained_cnn_run(planted, tmp_path):
    """A 2-epoch 1D CNN on the synthetic dataset (its accuracy is beside the point: the run is
    loaded, given the same noisy, interpolated observations, and tabled)."""
    from mjx_dlo import supervised

    run = str(planted["root"] / "cnn")
    supervised.train_run(planted["data"], run, supervised.TrainConfig(epochs=2, patience=2, batch_size=4, chunk=2),
                         quiet=True, figures=False)
    out = tmp_path / "robust"
    assert cli.main(["robustness", "--data", planted["data"], "--library", planted["library"], "--grid-points", "11",
                     "--noise-mm", "1", "--missing", "0,3", "--run", run, "--out", str(out)]) == 0
    rows = json.loads((out / "robustness.json").read_text())["rows"]
    assert [(r["estimator"].split(" (")[0], r["missing"]) for r in rows] == [
        ("model-based", 0), ("1D CNN", 0), ("model-based", 3), ("1D CNN", 3)]
    assert all(math.isfinite(r["mae_phi"]) and r["n"] == 12 for r in rows)
    assert rows[3]["missing_nodes"].startswith("filled by linear interpolation")
    # --held-out: only the run's test split, the episodes its CNN never saw.
    held = tmp_path / "held"
    assert cli.main(["robustness", "--data", planted["data"], "--library", planted["library"], "--grid-points", "11",
                     "--noise-mm", "1", "--run", run, "--held-out", "--out", str(held)]) == 0
    result = json.loads((held / "robustness.json").read_text())
    from mjx_dlo import data

    test = data.split(12, 0)["test"]
    assert result["observations"]["split"] == "test" and all(r["n"] == len(test) for r in result["rows"])
    assert result["observations"]["episode_ids"] == data.load(planted["data"]).episode[test].tolist()
    assert cli.main(["robustness", "--data", planted["data"], "--library", planted["library"], "--held-out",
                     "--out", str(tmp_path / "none")]) == 2


def test_identify_an_episode_file(planted, tmp_path, capsys):
    """`--episode`: one file as `simulate` writes it (here synthetic features, mode and phi)."""
    phi = 0.4321
    ep = synthetic_rollout(2)(stiffness_from_phi(np.array([phi])))
    path = _episode(tmp_path / "ep.npz", ep["features"][0], phi=phi, nodes0=np.zeros((25, 3)))
    argv = ["identify", "--episode", path, "--library", planted["library"], "--grid-points", "11", "--noise-mm", "0"]
    assert cli.main(argv) == 2  # its start state (zeros) is not the library's
    assert "start states differ" in capsys.readouterr().err
    np.savez(path, features=ep["features"][0], mode=np.int32(2), phi=np.float64(phi))  # no nodes0: not checked
    assert cli.main([*argv, "--out", str(tmp_path / "one.json")]) == 0
    (e,) = json.loads((tmp_path / "one.json").read_text())["episodes"]
    assert abs(e["phi_hat"] - phi) < 1e-3 and e["phi_true"] == pytest.approx(phi)


# -- bad input -------------------------------------------------------------------------------



@pytest.mark.parametrize("case, problem", [
    ("missing-dir", "no dataset"),
    ("negative-noise", "non-negative"),
    ("nan-noise", "non-negative"),
    ("wrong-shape", "expected (81, 75)"),
    ("nan-features", "NaN"),
    ("no-source", "one of --data"),
    ("bad-missing", "between 0 and"),
])
def test_identify_bad_input_is_one_line_exit_2_and_no_file(tmp_path, case, problem, capsys):
    out = tmp_path / "out.json"
    good = _episode(tmp_path / "ep.npz", np.zeros((81, 75)))
    argv = {
        "missing-dir": ["--data", str(tmp_path / "nowhere")],
        "negative-noise": ["--episode", good, "--noise-mm", "-1"],
        "nan-noise": ["--episode", good, "--noise-mm", "nan"],
        "wrong-shape": ["--episode", _episode(tmp_path / "short.npz", np.zeros((10, 75)))],
        "nan-features": ["--episode", _episode(tmp_path / "nan.npz", np.full((81, 75), np.nan))],
        "no-source": [],
        "bad-missing": ["--episode", good, "--missing", "30"],
    }[case]
    assert cli.main(["identify", *argv, "--library", str(tmp_path / "lib"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0], err
    assert not out.exists() and not (tmp_path / "lib").exists()
