"""The rod's linearly implicit bending step (`mjx_dlo.rod.implicit_bending_forces`): its
banded Hessian and block solve against dense JAX, its limit h -> 0, and its stability and
accuracy on a free rod in pure JAX (no MuJoCo), where explicit bending blows up."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_dlo import _warp_rod, rod
from mjx_dlo.config import CABLE, SCENE, SCENES

from conftest import benchmark_script

N = CABLE.segments
L = CABLE.segment_length
REST = jnp.full(N, L)
MASSES = jnp.asarray(CABLE.vertex_masses)
BETA = CABLE.damping

# Jitted once per dtype: eager, the block solve's unrolled eliminations dispatch op by op.
banded_hessian = jax.jit(rod.banded_hessian)
gauss_newton_band = jax.jit(rod.gauss_newton_band)
dense_hessian = jax.jit(jax.hessian(rod.bending_energy))
solve_banded = jax.jit(rod.solve_banded, static_argnums=4)
implicit_forces = jax.jit(rod.implicit_bending_forces, static_argnames=("hessian",))


def bent_rod(key, turn: float = 0.3, dtype=jnp.float32) -> jax.Array:
    """A random 3D polyline of the cable's rest edges: the tangent turns by ~`turn` rad per
    vertex (0.3 rad is far more than the probes bend it)."""
    ang = jnp.cumsum(turn * jax.random.normal(key, (N, 2)), axis=0)
    e = jnp.stack([jnp.cos(ang[:, 0]) * jnp.cos(ang[:, 1]), jnp.sin(ang[:, 0]) * jnp.cos(ang[:, 1]),
                   jnp.sin(ang[:, 1])], axis=1) * L
    return jnp.concatenate([jnp.zeros((1, 3)), jnp.cumsum(e, axis=0)]).astype(dtype)


def arc(angle: float) -> jax.Array:
    """The rod bent into a planar circular arc of total turning `angle` (edges at rest length)."""
    ang = jnp.linspace(0.0, angle, N)
    e = jnp.stack([jnp.cos(ang), jnp.sin(ang), 0.0 * ang], axis=1) * L
    return jnp.concatenate([jnp.zeros((1, 3)), jnp.cumsum(e, axis=0)])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_banded_hessian_is_the_dense_hessian(x64, seed):
    x = bent_rod(jax.random.key(seed), dtype=jnp.float64)
    ei = 1e6 * CABLE.second_moment
    g, band = banded_hessian(x, ei, REST)
    dense = dense_hessian(x, ei, REST).reshape(3 * (N + 1), 3 * (N + 1))
    scale = float(jnp.abs(dense).max())
    assert float(jnp.abs(rod.band_to_dense(band) - dense).max()) < 1e-10 * scale
    assert float(jnp.abs(g - jax.grad(rod.bending_energy)(x, ei, REST)).max()) < 1e-12
    # The band holds the whole Hessian: nothing lies more than two vertices off the diagonal.
    blocks = np.abs(np.asarray(dense)).reshape(N + 1, 3, N + 1, 3).max(axis=(1, 3))
    far = np.abs(np.arange(N + 1)[:, None] - np.arange(N + 1)[None, :]) > rod.BAND
    assert blocks[far].max() == 0.0
    # Gauss-Newton: the same gradient, a positive semidefinite Hessian.
    g_gn, band_gn = gauss_newton_band(x, ei, REST)
    assert float(jnp.abs(g_gn - g).max()) < 1e-12
    assert np.linalg.eigvalsh(np.asarray(rod.band_to_dense(band_gn))).min() > -1e-9 * scale
    v = jax.random.normal(jax.random.key(seed + 10), x.shape, jnp.float64)
    assert float(jnp.abs(rod.band_matvec(band, v) - (dense @ v.reshape(-1)).reshape(-1, 3)).max()) < 1e-10 * scale


def test_the_benchmarks_product_band_is_the_closed_form_band(x64):
    """benchmarks/implicit_solve.py's baseline (the 15 autodiff products `rod.banded_hessian`
    replaced) is the same band, so their GPU times compare the same work."""
    product_band = benchmark_script("implicit_solve")._product_band
    x = bent_rod(jax.random.key(3), dtype=jnp.float64)
    ei = 1e5 * CABLE.second_moment
    g, band = banded_hessian(x, ei, REST)
    g_p, band_p = jax.jit(product_band)(x, ei, REST)
    assert float(jnp.abs(band_p - band).max()) < 1e-10 * float(jnp.abs(band).max())
    assert float(jnp.abs(g_p - g).max()) < 1e-10 * float(jnp.abs(g).max())


def test_the_benchmarks_warp_inputs_are_what_the_kernel_solves():
    """benchmarks/implicit_solve.py's implicit_warp_inputs computes what the Warp path hands its
    kernel: the kernel's solution of its blocks is the implicit force, so implicit_warp's time
    less its time is the kernel's and the effective force's."""
    bench = benchmark_script("implicit_solve")
    x, v, ei = bench.states(2)
    diag, lower, r = jax.jit(jax.vmap(bench._warp_inputs))(x, v, ei)  # jitted: eager, it dispatches op by op
    dv = jax.jit(jax.vmap(lambda d, lo, b: rod._from_pairs(_warp_rod.thomas(d, lo, b), N + 1)))(diag, lower, r)
    expected = jax.jit(jax.vmap(bench.VARIANTS["implicit_warp"]))(x, v, ei)
    force = bench.MASSES[:, None] * dv / bench.H
    assert float(jnp.abs(force - expected).max()) < 1e-6 * float(jnp.abs(expected).max())


def test_the_closed_form_band_in_float32_near_the_straight_rod():
    """The simulator's float32 band where p and q of every hinge nearly cancel (bends of ~1e-3
    rad): within float32 rounding of the float64 dense Hessian (2.6e-7 and 9.5e-8 of the band
    and gradient, where the autodiff products gave 2.2e-7 and 1.1e-7)."""
    straight = jnp.stack([jnp.zeros(N + 1), jnp.arange(N + 1) * L, jnp.zeros(N + 1)], axis=1)
    x = straight + 1e-5 * jax.random.normal(jax.random.key(4), straight.shape)
    ei = 1e6 * CABLE.second_moment
    g, band = banded_hessian(x.astype(jnp.float32), ei, REST)
    with jax.enable_x64(True):
        x64 = jnp.asarray(np.asarray(x.astype(jnp.float32)), jnp.float64)
        dense = np.asarray(dense_hessian(x64, ei, REST)).reshape(3 * (N + 1), 3 * (N + 1))
        grad = np.asarray(jax.grad(rod.bending_energy)(x64, ei, REST))
    assert np.abs(np.asarray(rod.band_to_dense(band), np.float64) - dense).max() < 2e-6 * np.abs(dense).max()
    assert np.abs(np.asarray(g, np.float64) - grad).max() < 1e-6 * np.abs(grad).max()


@pytest.mark.parametrize("solver", [s for s in rod.SOLVERS if not s.startswith("warp")])  # float32 only, below
@pytest.mark.parametrize("h", [1e-3, 4e-3])
def test_block_solve_is_the_dense_solve(x64, h, solver):
    x = bent_rod(jax.random.key(3), dtype=jnp.float64)
    _, band = banded_hessian(x, 1e6 * CABLE.second_moment, REST)
    scale = h * h + h * BETA
    rhs = jax.random.normal(jax.random.key(4), x.shape, jnp.float64)
    dense = jnp.diag(jnp.repeat(MASSES, 3)) + scale * rod.band_to_dense(band)
    expected = jnp.linalg.solve(dense, rhs.reshape(-1)).reshape(-1, 3)
    got = solve_banded(MASSES, scale, band, rhs, solver)
    assert float(jnp.abs(got - expected).max()) < 1e-10 * float(jnp.abs(expected).max())
    if solver == rod.SOLVERS[0]:
        with pytest.raises(ValueError, match="unknown banded solver"):
            rod.solve_banded(MASSES, scale, band, rhs, "gauss")


def test_implicit_force_tends_to_the_explicit_force(x64):
    x = bent_rod(jax.random.key(5), turn=0.1, dtype=jnp.float64)
    v = 0.1 * jax.random.normal(jax.random.key(6), x.shape, jnp.float64)
    ei = 1e6 * CABLE.second_moment
    f = rod.bending_forces(x, v, ei, REST, BETA)
    errors = [float(jnp.abs(implicit_forces(x, v, ei, REST, BETA, MASSES, h) - f).max()) for h in (1e-4, 1e-5, 1e-6)]
    scale = float(jnp.abs(f).max())
    # The leading difference is -h K (M^-1 (h + beta) f + v), with |K / M| up to omega_max^2 ~ 1.4e6 / s^2.
    assert errors[-1] < 1e-3 * scale
    assert errors[1] < 0.2 * errors[0] and errors[2] < 0.2 * errors[1]  # first order in h


# -- a free rod in pure JAX: symplectic Euler, inextensible by projection ------------------
def _project(x, sweeps: int = 4):
    """Mass-weighted Gauss-Seidel projection of every edge onto its rest length."""
    w = 1.0 / MASSES.astype(x.dtype)

    def edge(x, i):
        d = x[i + 1] - x[i]
        length = jnp.linalg.norm(d)
        c = (length - L) / (length * (w[i] + w[i + 1])) * d
        return x.at[i].add(w[i] * c).at[i + 1].add(-w[i + 1] * c), None

    def sweep(x, _):
        return jax.lax.scan(edge, x, jnp.arange(N))[0], None

    return jax.lax.scan(sweep, x, None, length=sweeps)[0]


@jax.jit
def _free_arc(x0, h, implicit):
    """0.5 s of the rod released from rest as an arc, no gravity, no contact; symplectic
    Euler as in MuJoCo (v' = v + h f / m, x' = x + h v'), edges then projected to rest
    length. Returns the final vertices and the total energy after every step."""
    ei = 1e6 * CABLE.second_moment
    masses = MASSES.astype(x0.dtype)

    def step(carry, _):
        x, v = carry
        f = jax.lax.cond(implicit, lambda: rod.implicit_bending_forces(x, v, ei, REST, BETA, masses, h),
                         lambda: rod.bending_forces(x, v, ei, REST, BETA))
        v1 = v + h * f / masses[:, None]
        x1 = _project(x + h * v1)
        v1 = (x1 - x) / h
        return (x1, v1), 0.5 * jnp.sum(masses[:, None] * v1 * v1) + rod.bending_energy(x1, ei, REST)

    steps = jnp.round(0.5 / h).astype(int)
    (x, v), energy = jax.lax.scan(lambda c, k: jax.lax.cond(k < steps, step, lambda c, _: (c, jnp.nan), c, k),
                                  (x0, jnp.zeros_like(x0)), jnp.arange(2000))
    return x, energy


def test_free_rod_at_4_ms_explicit_blows_up_implicit_stays_close():
    """E = 1e6: the stiffest bending mode has omega ~ 1185 rad/s, so at h = 4 ms omega h ~ 4.7
    > 2 and symplectic Euler diverges; the implicit step stays within 2 mm of a 0.25 ms
    explicit solution (measured: 1.6 mm, while the rod's ends move ~70 mm) and its energy
    falls at every step."""
    x0 = arc(1.0).astype(jnp.float32)
    ref, _ = _free_arc(x0, 2.5e-4, False)
    exploded, _ = _free_arc(x0, 4e-3, False)
    implicit, energy = _free_arc(x0, 4e-3, True)
    travel = float(jnp.linalg.norm(ref - x0, axis=1).max())
    assert travel > 0.03
    assert not bool(jnp.isfinite(exploded).all()) or float(jnp.abs(exploded - ref).max()) > 1.0
    assert float(jnp.linalg.norm(implicit - ref, axis=1).max()) < 2e-3
    energy = np.asarray(energy)[:125]
    e0 = float(rod.bending_energy(x0, 1e6 * CABLE.second_moment, REST))
    assert np.isfinite(energy).all() and energy[-1] < 0.9 * e0
    assert np.diff(np.concatenate([[e0], energy])).max() < 0.0  # damped: never gains energy


def test_vertex_mass_matrix_is_diagonal_body_masses():
    """The implicit step takes M = diag(m_i) per vertex from the model: check it against
    MuJoCo's own mass matrix (no armature, no coupling to other dofs)."""
    import mujoco

    from mjx_dlo.scene import SceneIndex, build_model

    model = build_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    full = np.zeros((model.nv, model.nv))
    mujoco.mj_fullM(model, data, full)
    index = SceneIndex.of(model)
    dofs = index.vertex_dofs.ravel()
    masses = index.vertex_masses(model)
    assert np.allclose(masses, CABLE.vertex_masses)
    assert np.allclose(full[np.ix_(dofs, dofs)], np.diag(np.repeat(masses, 3)))
    others = np.setdiff1d(np.arange(model.nv), dofs)
    assert np.abs(full[np.ix_(dofs, others)]).max() == 0.0
    with pytest.raises(ValueError, match="unknown bending integration"):
        rod.applied_forces(arc(0.5), jnp.zeros((N + 1, 3)), 1.0, REST, BETA, MASSES, 1e-3, "semi")


@pytest.mark.slow  # a 0.25 ms reference episode (~30 s, cached under /tmp) and one at the default step
def test_default_step_is_within_1_mm_of_the_reference():
    """The scene's default time step and bending integration, in the C engine, against an
    explicit 0.25 ms step on the stiffest cable (mjx_dlo.timestep; the sweep over every
    mode, E and step is benchmarks/timestep_accuracy.py)."""
    from mjx_dlo import timestep

    row = timestep.measure(2, 1e6, timestep.Setting(SCENE.timestep, SCENE.bending_integration))
    assert not row["diverged"]
    assert row["max_mm"] < 1.0, row
    assert row["slip_mm"] < 5.0, row


def test_the_solvers_give_the_same_float32_forces():
    """`Scene.bending_solver`: in the engines' float32, cyclic reduction, Thomas recursion in JAX
    and in the Warp kernel, and the whole force in one Warp kernel give the implicit bending
    force to rounding (against its size), also with the lagged other forces."""
    x = bent_rod(jax.random.key(7), dtype=jnp.float32)
    v = 0.1 * jax.random.normal(jax.random.key(8), x.shape, jnp.float32)
    other = 1e-3 * jax.random.normal(jax.random.key(9), x.shape, jnp.float32)
    forces = {s: np.asarray(jax.jit(lambda x, v, o, s=s: rod.implicit_bending_forces(
        x, v, 1e6 * CABLE.second_moment, REST, BETA, MASSES, 2e-3, other=o, solver=s))(x, v, other))
        for s in rod.SOLVERS}
    a = forces["thomas"]
    assert np.isfinite(a).all() and np.abs(a).max() > 0
    for s, b in forces.items():
        assert np.abs(a - b).max() < 1e-5 * np.abs(a).max(), s


WARP_SOLVERS = ("warp", "warp_fused")
"""The solvers that run a Warp kernel: the solve alone, and the whole force."""


def test_the_warp_solve_under_nested_vmap_and_grad():
    """Each Warp kernel is one launch over all worlds however it is vmapped (the batch rule
    folds each vmap into the worlds): nested vmaps of differently stiff rods give each world its
    own solution, Thomas's but for rounding; the derivatives (`custom_linear_solve`, and for the
    fused kernel a `custom_jvp` through JAX's force) are the JAX solve's, in reverse mode with
    respect to E I and in forward mode, vmapped, with respect to the vertices."""
    stiffness = jnp.asarray([[1e4, 1e5, 1e6], [3e4, 3e5, 3e6]], jnp.float32) * CABLE.second_moment
    x = bent_rod(jax.random.key(10), dtype=jnp.float32)
    v = 0.1 * jax.random.normal(jax.random.key(11), x.shape, jnp.float32)

    def force(ei, solver, x=x):
        return rod.implicit_bending_forces(x, v, ei, REST, BETA, MASSES, 2e-3, solver=solver)

    batched = {s: np.asarray(jax.jit(jax.vmap(jax.vmap(lambda e, s=s: force(e, s))))(stiffness))
               for s in ("thomas",) + WARP_SOLVERS}
    for s in WARP_SOLVERS:
        assert batched[s].shape == (2, 3) + x.shape
        worst = np.abs(batched[s] - batched["thomas"]).max(axis=(-1, -2))
        assert (worst < 1e-5 * np.abs(batched["thomas"]).max(axis=(-1, -2))).all(), (s, worst)
        assert not np.allclose(batched[s][0, 0], batched[s][1, 2])  # each world its own rod

    def energy(ei, solver):  # a scalar of the force, differentiated with respect to E I
        return jnp.sum(force(ei, solver) ** 2)

    # Jitted: run eagerly, the Thomas solve's derivative is op-by-op compiles (27 s against 9 s).
    grad = jax.jit(jax.grad(energy), static_argnums=1)
    grads = [float(grad(stiffness[0, 1], s)) for s in ("thomas",) + WARP_SOLVERS]
    assert grads[0] != 0 and all(abs(g - grads[0]) < 1e-3 * abs(grads[0]) for g in grads[1:]), grads

    xs = x + 1e-3 * jax.random.normal(jax.random.key(13), (3,) + x.shape, jnp.float32)
    dxs = jax.random.normal(jax.random.key(14), xs.shape, jnp.float32)
    tangents = {s: np.asarray(jax.jit(jax.vmap(lambda y, t, s=s: jax.jvp(
        lambda z: force(stiffness[0, 2], s, z), (y,), (t,))[1]))(xs, dxs)) for s in ("thomas", "warp_fused")}
    scale = np.abs(tangents["thomas"]).max()
    assert scale > 0 and np.abs(tangents["warp_fused"] - tangents["thomas"]).max() < 1e-4 * scale



def test_the_warp_solve_launches_one_thread_per_world():
    """The kernel is one thread per world. Warp's default launch is the first argument's whole
    (worlds, pairs) shape, where every pair's thread runs its world's whole recursion: the same
    answer on the CPU (one thread after another), a race on the GPU (0.54 relative error on
    one H200). So the launch itself is checked, for two world counts under vmap."""
    x = bent_rod(jax.random.key(12), dtype=jnp.float32)
    v = jnp.zeros_like(x)
    for solver, kernel in (("warp", _warp_rod._solver()), ("warp_fused", _warp_rod._fused())):
        for worlds in (3, 5):
            stiffness = jnp.linspace(1e4, 1e6, worlds, dtype=jnp.float32) * CABLE.second_moment
            first = kernel.launch_id
            jax.jit(jax.vmap(lambda e, s=solver: rod.implicit_bending_forces(x, v, e, REST, BETA, MASSES, 2e-3,
                                                                             solver=s))).lower(stiffness)
            launches = [kernel.launch_descriptors[i].launch_dims for i in range(first, kernel.launch_id)]
            # Tracing also calls the unbatched rule (one world) before vmap's rule folds the worlds.
            assert (worlds,) in launches and set(launches) <= {(1,), (worlds,)}, (solver, launches)


def test_the_warp_solve_refuses_float64(x64):
    with pytest.raises(TypeError, match="float32 only"):
        _warp_rod.thomas(jnp.eye(6, dtype=jnp.float64)[None], jnp.zeros((1, 6, 6), jnp.float64),
                         jnp.zeros((1, 6), jnp.float64))
    x = arc(0.5)
    with pytest.raises(TypeError, match="float32 only"):
        rod.implicit_bending_forces(x, x, 1.0, REST, BETA, MASSES, 2e-3, solver="warp_fused")


def test_the_fused_warp_force_refuses_the_gauss_newton_hessian():
    x = arc(0.5).astype(jnp.float32)
    with pytest.raises(ValueError, match="exact Hessian only"):
        rod.implicit_bending_forces(x, x, 1.0, REST, BETA, MASSES, 2e-3, "gauss_newton", solver="warp_fused")


@functools.cache
def _mode2_features(scene_name: str) -> np.ndarray:
    """A whole Mode 2 episode of the stiffest cable in the C engine, in a named scene."""
    from mjx_dlo.native import NativeSimulator

    return NativeSimulator(scene=SCENES[scene_name]).run(2, 1e6)["features"]


@pytest.mark.parametrize("name, solver", [("implicit_2ms_warp", "warp"), ("implicit_2ms_warp_fused", "warp_fused")])
def test_the_warp_scenes_are_implicit_2ms_with_a_warp_kernel(name, solver):
    """`--scene implicit_2ms_warp` (the banded solve in a kernel) and `implicit_2ms_warp_fused` (the
    whole force in one) are implicit_2ms but for the bending solver: a whole Mode 2 episode of the
    stiffest cable in the C engine (float32 bending forces) keeps every tracked node within 0.5 mm
    of implicit_2ms's (1 mm is the scene's accuracy budget), and differs from it once the grasp
    bends the rod (rounding, not the same arithmetic)."""
    scene = SCENES[name]
    assert scene.bending_solver == solver
    assert dataclasses.replace(scene, bending_solver="thomas") == SCENES["implicit_2ms"]
    a, b = _mode2_features("implicit_2ms"), _mode2_features(name)
    assert a.shape == b.shape == (81, 75) and np.isfinite(b).all()
    gap = np.abs(a - b).max()
    assert 0 < gap < 5e-4, gap


def test_the_tolerance_scene_is_the_fused_scene_with_goal_ones_solver_tolerance():
    """`--scene implicit_2ms_warp_fused_tol1e-4` differs from implicit_2ms_warp_fused in the solver
    tolerance alone (1e-4, the bench's of issue 5's goal 1, whose accuracy in MuJoCo Warp the
    README's timestep table measures), and a dataset made in it is another dataset."""
    from mjx_dlo.config import scene_identity

    scene, fused = SCENES["implicit_2ms_warp_fused_tol1e-4"], SCENES["implicit_2ms_warp_fused"]
    assert scene.tolerance == 1e-4 and fused.tolerance == 1e-6
    assert dataclasses.replace(scene, tolerance=fused.tolerance) == fused
    assert scene_identity(scene) != scene_identity(fused)


def test_the_48_step_scene_is_the_tolerance_scene_with_a_longer_step():
    """`--scene implicit_2.08ms_warp_fused_tol1e-4` differs from implicit_2ms_warp_fused_tol1e-4 in
    the time step alone: 48 whole steps a control interval (so the episodes' records fall where
    they did), and, like it, MuJoCo Warp's alone; a dataset made in it is another dataset."""
    from mjx_dlo.config import WARP_ONLY_SCENES, scene_identity

    scene, base = SCENES["implicit_2.08ms_warp_fused_tol1e-4"], SCENES["implicit_2ms_warp_fused_tol1e-4"]
    assert (scene.substeps, base.substeps) == (48, 50)
    assert scene.substeps * scene.timestep == pytest.approx(1 / scene.control_hz, rel=1e-12)
    assert dataclasses.replace(scene, timestep=base.timestep) == base
    assert {"implicit_2.08ms_warp_fused_tol1e-4", "implicit_2ms_warp_fused_tol1e-4"} <= set(WARP_ONLY_SCENES)
    assert scene_identity(scene) != scene_identity(base)


@pytest.mark.slow  # a 0.25 ms reference episode (~20 s, cached under /tmp) and one at 48 steps
def test_48_steps_keep_the_worst_episode_within_1_mm_of_the_reference():
    """The 48-step scene's physics in the C engine (at its float64 tolerance, 1e-6: at 1e-4 the C
    solve stops much earlier) on one of the sweep's worst cases for it, Mode 1 at E = 1e5 (0.952 mm;
    benchmarks/results/substeps_cpu_2026-12-24/), against the explicit 0.25 ms reference with the
    same 8 ms finger contacts: within the 1 mm bound, and slipping at most 0.5 mm more than the
    reference."""
    from mjx_dlo import timestep

    scene = SCENES["implicit_2.08ms_warp_fused_tol1e-4"]
    row = timestep.measure(1, 1e5, timestep.Setting(scene.timestep, "implicit", finger_solref=scene.finger_solref),
                           reference_setting=timestep.Setting(timestep.REFERENCE_DT, "explicit",
                                                              finger_solref=scene.finger_solref))
    assert not row["diverged"]
    assert 0.5 < row["max_mm"] < 1.0, row
    assert row["slip_mm"] < row["reference_slip_mm"] + 0.5, row
