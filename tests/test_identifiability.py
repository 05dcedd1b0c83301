"""Identifiability: the Fisher / Cramer-Rao arithmetic on a model with a known answer, the
central-difference engine on the C engine (step h against h / 2), the command's files,
caching and bad input, and (slow) jax.jvp through MJX against central differences."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import jax
import numpy as np
import pytest
from conftest import SHORT_PROBE

from mjx_dlo import cli, probes
from mjx_dlo import identifiability as ident
from mjx_dlo.config import SCENE

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# -- the arithmetic ------------------------------------------------------------------------
def linear_model(key: jax.Array, steps: int = 81, dim: int = 75):
    """features = a + b phi: offsets a and slopes b (steps, dim) [m, m per unit phi]."""
    ka, kb = jax.random.split(key)
    a = np.asarray(jax.random.normal(ka, (steps, dim))) * 0.05
    b = np.asarray(jax.random.normal(kb, (steps, dim))) * 0.01 * np.linspace(0, 1, steps)[:, None]
    return a, b


def test_crb_of_a_linear_model_is_sigma_over_slope_and_least_squares_attains_it():
    a, b = linear_model(jax.random.key(0))
    sigma, phi = 2e-3, 0.37
    crb = ident.cramer_rao(ident.fisher_information(b, sigma))
    assert crb == pytest.approx(sigma / np.linalg.norm(b), rel=1e-12)
    # The unbiased least-squares estimate phi = b.(y - a) / |b|^2 is efficient here.
    draws = 4000
    noise = sigma * np.asarray(jax.random.normal(jax.random.key(1), (draws, *a.shape)))
    y = a + b * phi + noise
    est = ((y - a) * b).sum(axis=(1, 2)) / (b * b).sum()
    assert abs(est.mean() - phi) < 4 * crb / math.sqrt(draws)
    assert est.std() == pytest.approx(crb, rel=0.1)
    assert np.abs(est - phi).mean() == pytest.approx(ident.expected_mae(crb), rel=0.1)
    # The difference engine's formula is exact on a linear model.
    np.testing.assert_allclose(ident.central_difference(a + b * (phi + 0.02), a + b * (phi - 0.02), 0.02), b,
                               atol=1e-12)


def test_information_over_time_and_phases():
    t = probes.times(SHORT_PROBE, SCENE)
    s = np.zeros((len(t), 75))
    s[3, 0], s[9, 5] = 1e-3, 2e-3  # t = 0.3 s (grasp), 0.9 s (drag)
    info = ident.information_per_step(s, 1e-3)
    assert info.sum() == pytest.approx(ident.fisher_information(s, 1e-3)) and info[9] == pytest.approx(4.0)
    crb = ident.cumulative_crb(info)
    assert np.isinf(crb[:3]).all() and crb[3] == pytest.approx(1.0) and crb[-1] == pytest.approx(1 / math.sqrt(5))
    assert np.all(np.diff(crb[3:]) <= 0)  # information only accumulates
    assert ident.information_weighted_time(info, t) == pytest.approx((0.3 * 1 + 0.9 * 4) / 5)
    fractions = ident.phase_fractions(info, t, SHORT_PROBE)
    assert fractions == pytest.approx({"descend": 0.0, "grasp": 0.2, "lift": 0.0, "drag": 0.8, "hold": 0.0})
    assert ident.cramer_rao(0.0) == math.inf
    assert ident.equivalent_sigma(ident.expected_mae(0.01), 0.01, 1e-3) == pytest.approx(1e-3)


def test_disagreement_flags_only_meaningful_records():
    t = probes.times(SHORT_PROBE, SCENE)
    ref = np.ones((len(t), 75)) * 1e-2
    ref[0] = 1e-9  # barely moving: a ratio there says nothing
    cand = ref.copy()
    cand[0] *= 10.0
    cand[6] *= 1.5  # t = 0.6 s, the lift
    d = ident.disagreement(cand, ref, t, probe=SHORT_PROBE)
    assert d["flagged_steps"] == [6] and d["flagged_phases"] == ["lift"]
    assert d["relative_per_step"][6] == pytest.approx(0.5) and d["fisher_ratio"] > 1


# -- the C engine --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_study(tmp_path_factory):
    """The command on the short probe, mode 2, phi 0, 0.5 and 1 (its step check at phi = 0.5)."""
    out = tmp_path_factory.mktemp("ident") / "study"
    args = ["identifiability", "--modes", "2", "--stiffness-points", "3", "--probe", "short", "--out", str(out)]
    assert cli.main(args) == 0
    return out, args


def test_central_differences_agree_at_h_and_half_h(short_study):
    out, _ = short_study
    result = json.loads((out / "identifiability.json").read_text())
    check = result["modes"]["2"]["step_check"]
    # Physics, not arithmetic: halving the step changes S by a truncation error O(h^2) plus
    # the contacts' non-smoothness, and the Fisher information (what the bound is made of)
    # far less. Measured at phi 0.5: 10.4 % and a ratio of 1.006 on this 1.2 s probe, 4.3 %
    # and 0.993 on the full 8 s Mode 1 (at phi 1, the stiff edge, S moved 41 % on this probe,
    # which is why the check sits mid-range).
    assert check["phi"] == 0.5 and check["relative_total"] < 0.2, check
    assert check["fisher_ratio_half_over_h"] == pytest.approx(1.0, abs=0.05)
    for p in result["modes"]["2"]["points"]:
        assert p["fisher"] > 0 and p["crb_phi"] == pytest.approx(1 / math.sqrt(p["fisher"]))
        assert sum(p["phase_fraction"].values()) == pytest.approx(1.0)


def test_the_command_writes_files_and_resumes_from_its_cache(short_study):
    out, args = short_study
    assert {"identifiability.json", "crb_vs_stiffness.png", "information_vs_time.png", "cache"} <= set(os.listdir(out))
    first = json.loads((out / "identifiability.json").read_text())
    assert first["complete"] and len(first["modes"]["2"]["points"]) == 3
    assert not [f for f in os.listdir(out) if f.startswith(".tmp")]
    cache = [os.path.join(r, f) for r, _, fs in os.walk(out / "cache") for f in fs]
    assert len(cache) == 8 and all(f.endswith(".npz") for f in cache)  # phi 0, 0.5, 1 +- h, 0.5 +- h/2
    stamps = {f: os.stat(f).st_mtime_ns for f in cache}
    os.remove(out / "identifiability.json")  # as if killed before the end
    assert cli.main(args) == 0  # every episode from the cache: no physics
    assert {f: os.stat(f).st_mtime_ns for f in cache} == stamps
    assert json.loads((out / "identifiability.json").read_text()) == first


@pytest.mark.parametrize("args, problem", [
    (["--modes", "4"], "unknown mode"),
    (["--modes", "1,x"], "unknown mode"),
    (["--sigma-mm", "0"], "not a positive"),
    (["--sigma-mm", "-1"], "not a positive"),
    (["--sigma-mm", "nan"], "not a positive"),
    (["--stiffness-points", "1"], "less than 2"),
    (["--h", "0.5"], "difference step"),
    (["--method", "jvp", "--impl", "warp"], "needs --impl jax"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, problem, capsys):
    out = tmp_path / "study"
    assert cli.main(["identifiability", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0]
    assert not out.exists()


def test_missing_output_parent_in_a_subprocess(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "mjx_dlo", "identifiability", "--out", str(tmp_path / "no" / "d")],
                          capture_output=True, text=True, cwd=ROOT, timeout=300)
    lines = [x for x in proc.stderr.splitlines() if x.strip() and "warp" not in x]
    assert proc.returncode == 2 and len(lines) == 1 and "does not exist" in lines[0]
    assert list(tmp_path.iterdir()) == []


# -- jax.jvp through MJX -------------------------------------------------------------------
@pytest.mark.slow
def test_jvp_through_mjx_agrees_with_central_differences():
    """Minutes on a CPU (MJX compiles the pushed-forward control step). One batch: the
    tangent at phi and the primal at phi +- h give both derivatives in the same engine; the
    C engine's central difference is the cross-check."""
    phi, h = 0.5, ident.DEFAULT_H
    t = probes.times(SHORT_PROBE, SCENE)
    feats, sens = ident.TangentRollout("jax", probe=SHORT_PROBE).run(2, [phi, phi + h, phi - h])
    assert np.isfinite(sens).all()
    fd_mjx = ident.central_difference(feats[1], feats[2], h)
    fd_c = ident.NativeEpisodes(None, probe=SHORT_PROBE).sensitivity(2, phi, h)
    same_engine = ident.disagreement(sens[0], fd_mjx, t, probe=SHORT_PROBE)
    across = ident.disagreement(sens[0], fd_c, t, probe=SHORT_PROBE)
    print(json.dumps({"jvp_vs_fd_mjx": {k: same_engine[k] for k in ("relative_total", "fisher_ratio",
                                                                     "flagged_times_s", "flagged_phases")},
                      "jvp_vs_fd_c": {k: across[k] for k in ("relative_total", "fisher_ratio", "flagged_times_s",
                                                              "flagged_phases")},
                      "relative_per_step_mjx": [None if r is None else round(r, 3)
                                                for r in same_engine["relative_per_step"]]}))
    assert same_engine["fisher_ratio"] == pytest.approx(1.0, abs=0.3)
    assert same_engine["relative_total"] < 0.3
