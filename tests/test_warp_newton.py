"""mjx_dlo._warp_newton: the Newton Hessian's structure in this scene, the structured
factorization against dense linear algebra (Warp's CPU device), and MuJoCo Warp's step with
either factorization."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from mjx_dlo import _warp_newton as wn
from mjx_dlo.scene import build_model


@pytest.fixture(scope="module")
def scene_model():
    return build_model()


def test_scene_hessian_is_the_rods_band_and_the_arms_arrow(scene_model):
    pattern = wn.hessian_pattern(scene_model)
    assert (pattern == pattern.T).all() and pattern.diagonal().all()
    split = wn.plan(pattern)
    # 49 vertices x 3 slides, neighbours coupled by the edge equalities: half-width 5;
    # the 7 arm joints and 2 fingers (last in dof order) reach every vertex through the pads.
    assert split == wn.ArrowBand(nv=156, band_dofs=147, bandwidth=5) and split.covers(pattern)
    assert split.flops() < 0.02 * 156 ** 3 / 3
    arm = slice(147, 156)
    assert pattern[arm, :147].any(axis=0).all()  # the arm couples to every rod dof: the arrow is needed
    assert not pattern[:147, :147][np.triu_indices(147, 6)].any()


def test_pattern_holds_the_constraint_rows_of_a_grasp(scene_model):
    """Every row MuJoCo's C engine builds while the pads hold the rod on the table has its
    support inside the pattern, and so has M."""
    from mjx_dlo import probes
    from mjx_dlo.native import NativeSimulator

    native = NativeSimulator()
    plan = probes.plan(2)
    data, ctl = native.reset(1e5, plan["q0"], plan["tcp0"], plan["pinned"])
    for k in range(25):  # 2.5 s: descended and closed
        native.control_step(data, ctl, 1e5, plan["actions"][k])
    m = native.mj_model
    mujoco.mj_forward(m, data)
    jac = np.zeros((data.nefc, m.nv))
    if mujoco.mj_isSparse(m):
        mujoco.mju_sparse2dense(jac, data.efc_J, data.efc_J_rownnz, data.efc_J_rowadr, data.efc_J_colind)
    else:
        jac[:] = data.efc_J.reshape(data.nefc, m.nv)
    mass = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, data, mass)
    used = (np.abs(jac).T @ np.abs(jac) > 0) | (mass != 0)
    assert data.nefc > 150 and used[147:, :147].any()  # rows of the table contacts and of the pads'
    assert not (used & ~wn.hessian_pattern(m)).any()


def test_no_structure_no_plan():
    """A chain of hinges has a dense M: nothing to gain, MuJoCo Warp's own factorization stays."""
    spec = mujoco.MjSpec()
    body = spec.worldbody
    for i in range(40):
        body = body.add_body(pos=[0, 0, 0.1])
        body.add_joint(type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0])
        body.add_geom(size=[0.02, 0, 0], mass=0.1)
    mjm = spec.compile()
    assert wn.hessian_pattern(mjm).all()
    assert wn.plan(wn.hessian_pattern(mjm)) is None
    assert wn.install(mjm) is None


def test_discrete_integrator_gets_no_plan():
    """Its Newton H adds actuator, tendon and flex metrics: no structure is assumed."""
    mjm = build_model()
    mjm.opt.integrator = mujoco.mjtIntegrator.mjINT_DISCRETE
    assert wn.hessian_pattern(mjm).all() and wn.plan(wn.hessian_pattern(mjm)) is None


def _arrow_band_matrix(rng, split: wn.ArrowBand) -> np.ndarray:
    nv = split.nv
    a = rng.normal(size=(nv, nv)) * split.mask()
    return (a + a.T) / 2 + np.eye(nv) * (2 * nv)  # symmetric, diagonally dominant: positive definite


@pytest.mark.parametrize("split", [wn.ArrowBand(nv=23, band_dofs=17, bandwidth=3),
                                   wn.ArrowBand(nv=12, band_dofs=12, bandwidth=2),  # no arrow
                                   wn.ArrowBand(nv=10, band_dofs=6, bandwidth=0)],  # a diagonal band
                         ids=str)
def test_factorization_solves_like_dense_linear_algebra(split):
    wp = pytest.importorskip("warp")
    wp.set_device("cpu")
    rng = np.random.default_rng(0)
    worlds = 3
    h = np.stack([_arrow_band_matrix(rng, split) for _ in range(worlds)]).astype(np.float32)
    h_stored = np.triu(h)  # MuJoCo Warp fills the upper triangle only: the lower one must not be read
    h_stored[:, np.tril_indices(split.nv, -1)[0], np.tril_indices(split.nv, -1)[1]] = np.nan
    grad = rng.normal(size=(worlds, split.nv)).astype(np.float32)
    done = np.array([False, True, False])
    search = wp.array(np.full((worlds, split.nv), 7.0, np.float32))
    search_dot, decrement = wp.zeros(worlds, dtype=float), wp.zeros(worlds, dtype=float)
    workspace = wp.zeros((split.workspace_entries, worlds), dtype=float)
    wn.factorize_solve(split, wp.array(done), wp.array(h_stored), wp.array(grad), workspace,
                       search, search_dot, decrement)
    out = search.numpy()
    for w in (0, 2):
        x = np.linalg.solve(h[w].astype(np.float64), grad[w])
        np.testing.assert_allclose(out[w], -x, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(search_dot.numpy()[w], x @ x, rtol=1e-4)
        np.testing.assert_allclose(decrement.numpy()[w], grad[w] @ x, rtol=1e-4)
    assert (out[1] == 7.0).all() and search_dot.numpy()[1] == 0.0  # a finished world is left alone


@pytest.mark.parametrize("split, pad", [
    (wn.ArrowBand(nv=21, band_dofs=15, bandwidth=2), 24),  # threads mapped onto the pattern
    (wn.ArrowBand(nv=10, band_dofs=9, bandwidth=8), 12),  # a pattern with more entries than threads map
], ids=["mapped", "per-entry"])
def test_pattern_fill_writes_mujoco_warps_entries_in_the_pattern_only(split, pad):
    """The pattern-only H = M fill writes what MuJoCo Warp's own fill writes inside the
    pattern (and the padded identity), nothing outside it; zeroing the outside then gives
    MuJoCo Warp's whole upper triangle, as its dense factorization needs on a fallback path."""
    wp = pytest.importorskip("warp")
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    wp.set_device("cpu")
    rng = np.random.default_rng(1)
    worlds = 2
    dense = _arrow_band_matrix(rng, split)  # M's own entries: any values in the pattern
    elemid = np.full((split.nv, split.nv), -1, np.int32)
    rows, cols = np.tril_indices(split.nv)
    keep = dense[rows, cols] != 0
    elemid[rows[keep], cols[keep]] = np.arange(keep.sum())
    m_in = np.stack([dense[rows[keep], cols[keep]] * (w + 1) for w in range(worlds)]).astype(np.float32)
    args = [split.nv, wp.array(elemid), wp.array(m_in), wp.zeros((worlds, split.nv), dtype=int),
            wp.zeros(worlds, dtype=bool)]
    dim = (worlds, pad * (pad + 1) // 2)

    def filled(kernel, h0):
        h = wp.array(h0)
        wp.launch(kernel, dim=dim, inputs=args, outputs=[h])
        return h

    start = np.full((worlds, pad, pad), np.nan, np.float32)
    own = filled(solver._update_gradient_init_h_sparse(False), start).numpy()
    mine = filled(wn._fill_kernel(split), start)
    i, j = np.triu_indices(pad)
    inside = split.mask(pad)[i, j]
    np.testing.assert_array_equal(mine.numpy()[:, i[inside], j[inside]], own[:, i[inside], j[inside]])
    assert np.isnan(mine.numpy()[:, i[~inside], j[~inside]]).all()
    assert (own[:, i[~inside], j[~inside]] == 0).all()  # the true H is zero there
    wn._zero_outside(split, mine)
    np.testing.assert_array_equal(mine.numpy()[:, i, j], own[:, i, j])
    other = filled(wn._fill_kernel(dataclasses.replace(split, nv=split.nv + 1)), start)
    np.testing.assert_array_equal(other.numpy()[:, i, j], own[:, i, j])  # another nv: all of it


def test_install_replaces_and_uninstall_restores_mujoco_warps_factorization(scene_model):
    pytest.importorskip("warp")
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    wn.uninstall()  # a warp Simulator built earlier in this process installed it
    own, own_fill = solver._cholesky_factorize_solve, solver._update_gradient_init_h_sparse
    own_context = solver._create_solver_context
    try:
        assert wn.install(scene_model) == wn.ArrowBand(156, 147, 5)
        assert solver._cholesky_factorize_solve is wn._factorize_solve
        assert solver._update_gradient_init_h_sparse is wn._init_h
        assert solver._create_solver_context is wn._create_solver_context
        assert wn._init_h(True) is own_fill(True)  # the compact path's H keeps MuJoCo Warp's fill
        assert wn.install(scene_model) == wn.ArrowBand(156, 147, 5)  # again: the same, no stacking
        other = wn.ArrowBand(156, 140, 9)
        wn._PLANS[156] = other
        with pytest.raises(ValueError, match="already installed for nv = 156"):
            wn.install(scene_model)
    finally:
        wn.uninstall()
    assert solver._cholesky_factorize_solve is own and not wn._PLANS
    assert solver._update_gradient_init_h_sparse is own_fill and wn._FILL is None
    assert solver._create_solver_context is own_context


@pytest.mark.parametrize("cone", ["elliptic", "pyramidal"])
def test_the_solver_context_holds_the_structured_workspace_only_where_it_takes_every_solve(scene_model, cone):
    """hfactor is the structured kernel's workspace, (nworld, 1, workspace_entries), instead of
    MuJoCo Warp's dense (nworld, nv_pad, nv_pad), for the planned model; pyramidal cones take
    the incremental Hessian, whose dense factor MuJoCo Warp keeps, so they keep its context.
    Every other array is MuJoCo Warp's own, at its own shape."""
    wp = pytest.importorskip("warp")
    from mujoco.mjx.third_party import mujoco_warp as mjw
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    wp.set_device("cpu")
    mjm = build_model()
    mjm.opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{cone.upper()}")
    m = mjw.put_model(mjm)
    d = mjw.put_data(mjm, mujoco.MjData(mjm), nworld=3, naconmax=3 * 8, njmax=64)
    wn.uninstall()
    own = solver._create_solver_context(m, d)
    try:
        split = wn.install(mjm)
        ctx = solver._create_solver_context(m, d)
        assert solver._BLOCK_CHOLESKY_DIM == 32  # put back after the call
    finally:
        wn.uninstall()
    assert own.hfactor.shape == (3, m.nv_pad, m.nv_pad)
    structured = cone == "elliptic"
    assert ctx.hfactor.shape == ((3, 1, split.workspace_entries) if structured else own.hfactor.shape)
    for field in dataclasses.fields(ctx):
        mine, theirs = getattr(ctx, field.name), getattr(own, field.name)
        if field.name != "hfactor" and hasattr(theirs, "shape"):
            assert mine.shape == theirs.shape, field.name


@pytest.mark.slow
@pytest.mark.parametrize("cone", ["elliptic", "pyramidal"])
def test_mujoco_warp_steps_alike_with_either_factorization(cone, monkeypatch):
    """Ten MuJoCo Warp steps (Warp's CPU device) from C-engine states of the scripted episodes,
    descending and dragging: the same iterations and positions to float32 rounding. Pyramidal
    cones take MuJoCo Warp's incremental Hessian, so there the installed plan falls back to the
    dense factorization of an H filled in the pattern only: the zeroing before it is what keeps
    the two alike. The solver's H starts as NaN (`wp.empty` may hand out stale memory on a
    GPU), so an entry read but never written shows."""
    wp = pytest.importorskip("warp")
    from conftest import benchmark_script

    from mujoco.mjx.third_party import mujoco_warp as mjw
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    create = solver._create_solver_context

    def poisoned(m, d):
        ctx = create(m, d)
        ctx.h.fill_(float("nan"))
        return ctx

    monkeypatch.setattr(solver, "_create_solver_context", poisoned)

    profile = benchmark_script("warp_profile")
    wp.set_device("cpu")
    from warp_accuracy import SETTINGS

    scene = SETTINGS["explicit_1ms"].scene()
    states = profile.c_states(scene, (1.0, 4.0))
    try:
        runs = {}
        for how in ("dense", "structured"):
            mjm, m = profile.warp_model(scene, {"factorization": how, "scene": {"cone": cone}})
            d = mjw.put_data(mjm, mujoco.MjData(mjm), nworld=9, naconmax=9 * 147, njmax=600)
            for t, state in states.items():
                for f, x in state.items():
                    getattr(d, f).assign(x.astype(wp.dtype_to_numpy(getattr(d, f).dtype)))
                out = []
                for _ in range(10):
                    mjw.step(m, d)
                    out.append((d.qpos.numpy().copy(), d.solver_niter.numpy().copy()))
                runs[how, t] = out
    finally:
        wn.uninstall()
    for t in states:
        for (q0, n0), (q1, n1) in zip(runs["dense", t], runs["structured", t]):
            assert (n0 == n1).all()
            np.testing.assert_allclose(q1, q0, atol=1e-6)
    assert max(n.max() for _, n in runs["dense", 4.0]) >= 2  # the drag needs several Newton iterations
    assert all(np.isfinite(q).all() for out in runs.values() for q, _ in out)
