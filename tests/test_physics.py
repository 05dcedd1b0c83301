"""Physics tested as physics, in MuJoCo's C engine with the project's bending forces:
the cantilever against the elastica, the friction actually carried by the contacts, the
friction grasp, Mode 1's pin, and the stiffness signal in every mode."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.integrate import cumulative_trapezoid, solve_bvp

from mjx_dlo import metrics, probes, rod, scene
from mjx_dlo.config import CABLE, MODES, SCENE, Cable

from conftest import E_HI, E_LO

GRAVITY = 9.81


def elastica_tip(load: float, ei: float, length: float) -> tuple[float, float]:
    """Tip (horizontal reach, drop) [m] of a clamped cantilever under its own weight `load`
    [N/m], from the large-deflection elastica EI theta'' = -w (L - s) cos theta."""
    s = np.linspace(0.0, length, 400)

    def ode(s, y):
        return np.vstack([y[1], -load * (length - s) * np.cos(y[0]) / ei])

    guess = np.vstack([0.5 * s / length, np.full_like(s, 0.5 / length)])
    sol = solve_bvp(ode, lambda a, b: np.array([a[0], b[1]]), s, guess, tol=1e-8, max_nodes=100000)
    assert sol.status == 0
    theta = sol.sol(s)[0]
    return cumulative_trapezoid(np.cos(theta), s)[-1], cumulative_trapezoid(np.sin(theta), s)[-1]


def cantilever_tip(stiffness: float, length: float, segments: int = 32) -> tuple[float, float]:
    """Static tip of the particle rod clamped at one end (first edge held horizontal),
    measured from the clamped edge's midpoint, where the discrete rod's first Voronoi region
    (and so its bending compliance) begins."""
    cable = dataclasses.replace(CABLE, length=length, segments=segments)
    lo = float(np.sqrt(stiffness * cable.second_moment / cable.linear_density)) / cable.segment_length**2
    omega_max = 4.0 * lo  # the stiffest discrete bending mode
    dt = 0.5 / omega_max
    # Near the origin: float32 forces resolve millimetre edges there (at 1 m they jitter).
    sc = dataclasses.replace(SCENE, timestep=dt, cable_center=(0.0, 0.0, 0.0))
    spec = mujoco.MjSpec()
    scene._set_options(spec, sc)
    scene.add_cable(spec, cable, sc)
    for name in scene.PIN_EQUALITIES:
        spec.delete(spec.equality(name))
    for i in (0, 1):  # clamp: both vertices of the first edge are fixed
        for axis in "xyz":
            spec.delete(spec.joint(f"v{i}_{axis}"))
    model = spec.compile()
    joints = [[model.joint(f"v{i}_{a}").id for a in "xyz"] for i in range(2, cable.vertices)]
    qadr, dadr = model.jnt_qposadr[joints], model.jnt_dofadr[joints]
    pos0 = model.body_pos[[model.body(f"v{i}").id for i in range(cable.vertices)]]
    # Heavy viscous damping (implicit, so stable) only speeds up the relaxation to statics.
    omega_1 = 3.516 * lo * cable.segment_length**2 / length**2
    model.dof_damping[:] = 2.0 * omega_1 * cable.vertex_masses[2:].repeat(3)
    rest = jnp.full(cable.segments, cable.segment_length)
    ei = stiffness * cable.second_moment
    forces = jax.jit(lambda x, v: rod.bending_forces(x, v, ei, rest, 0.0))
    data = mujoco.MjData(model)
    for _ in range(int(12.0 / (omega_1 * dt))):  # e^-12: statics to 1e-5, far inside the tolerance
        x = pos0.copy()
        x[2:] += data.qpos[qadr]
        v = np.zeros_like(x)
        v[2:] = data.qvel[dadr]
        data.qfrc_applied[dadr.ravel()] = np.asarray(forces(x, v), np.float64)[2:].ravel()
        mujoco.mj_step(model, data)
    assert np.abs(data.qvel).max() < 1e-3  # static (float32 forces leave a micro-jitter)
    tip = pos0[-1] + data.qpos[qadr[-1]] - 0.5 * (pos0[0] + pos0[1])
    return float(tip[1]), float(-tip[2])


@pytest.mark.parametrize("stiffness", [1e4, 1e5, 1e6])
def test_cantilever_matches_elastica(stiffness):
    """Large deflection (w L^3 / EI = 3, tip angle ~ 35 deg) at every decade of E, so the
    check sees E in Pa, I, the mass per length and gravity all at once."""
    ei = stiffness * CABLE.second_moment
    load = CABLE.linear_density * GRAVITY
    free = (3.0 * ei / load) ** (1 / 3)
    segments = 32
    reach, drop = cantilever_tip(stiffness, free * segments / (segments - 0.5), segments)
    reach_ref, drop_ref = elastica_tip(load, ei, free)
    print(f"E={stiffness:g}: drop {drop * 1e3:.3f} vs elastica {drop_ref * 1e3:.3f} mm, reach {reach * 1e3:.3f} vs {reach_ref * 1e3:.3f} mm")
    assert drop == pytest.approx(drop_ref, rel=0.05)
    assert reach == pytest.approx(reach_ref, rel=0.05)


def test_cantilever_small_deflection():
    """w L^4 / (8 E I) where linear theory holds (w L^3 / EI = 0.2)."""
    stiffness = 1e5
    ei = stiffness * CABLE.second_moment
    load = CABLE.linear_density * GRAVITY
    free = (0.2 * ei / load) ** (1 / 3)
    _, drop = cantilever_tip(stiffness, free * 32 / 31.5, 32)
    assert drop == pytest.approx(load * free**4 / (8 * ei), rel=0.05)


def _grasped_data(native, mode: int, stiffness: float, steps: int):
    plan = probes.plan(mode)
    data, ctl = native.reset(stiffness, plan["q0"], plan["tcp0"], plan["pinned"])
    for action in plan["actions"][:steps]:
        native.control_step(data, ctl, stiffness, action)
    return data


def test_contacts_carry_the_paper_friction(native):
    """Read the friction of the actual contacts: 0.3 cable-table, 0.5 cable-fingers."""
    data = _grasped_data(native, 2, 1e5, 24)  # closed and lifting
    geoms = data.contact.geom[: data.ncon]
    friction = data.contact.friction[: data.ncon, 0]
    idx = native.index
    on_table = np.isin(geoms, idx.table_geom).any(axis=1)
    on_pads = np.isin(geoms, idx.pad_geoms).any(axis=1)
    assert on_table.sum() > 20 and on_pads.sum() >= 2
    assert np.allclose(friction[on_table], SCENE.table_friction)
    assert np.allclose(friction[on_pads], SCENE.finger_friction)
    # The pads squeeze the cable, they do not just touch it.
    force = np.zeros(6)
    squeeze = []
    for i in np.flatnonzero(on_pads):
        mujoco.mj_contactForce(native.mj_model, data, i, force)
        squeeze.append(force[0])
    assert sum(squeeze) > 10.0


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("stiffness", [E_LO, E_HI])
def test_friction_grasp_holds(native_episodes, mode, stiffness):
    ep = native_episodes(mode, stiffness)
    assert np.isfinite(ep["features"]).all()
    slip = metrics.grasp_slip(ep["nodes0"], ep["features"], ep["state"], probes.mode(mode).grasp_vertex)
    assert slip < 5e-3, f"grasped point moved {slip * 1e3:.2f} mm relative to the gripper"
    # ... and the cable really was dragged: the grasped node travelled the 0.15 m drag.
    node = probes.mode(mode).grasp_vertex // CABLE.tracked_stride
    assert ep["features"][-1, 3 * node] == pytest.approx(0.15, abs=0.01)


@pytest.mark.parametrize("stiffness", [E_LO, E_HI])
def test_mode1_pinned_end_stays_put(native_episodes, stiffness):
    pinned = native_episodes(1, stiffness)["features"][:, :3]  # node 0 = vertex 0
    assert np.linalg.norm(pinned, axis=1).max() < 1e-3
    free = native_episodes(2, stiffness)["features"][:, :3]
    assert np.linalg.norm(free, axis=1).max() > 0.01  # in Mode 2 the same end is dragged along


@pytest.mark.parametrize("mode", MODES)
def test_stiffness_changes_every_mode(native_episodes, mode):
    soft, stiff = native_episodes(mode, E_LO)["features"], native_episodes(mode, E_HI)["features"]
    mean, largest = metrics.trajectory_distance(soft, stiff)
    assert mean > 5e-3 and largest > 0.03, (mean, largest)


def test_native_is_deterministic(native, native_episodes):
    again = native.run(2, E_HI)
    assert np.array_equal(again["features"], native_episodes(2, E_HI)["features"])


def test_constraint_row_bound_holds_in_c_and_counts_each_kind():
    """`sim.constraint_rows_bound` (MuJoCo Warp's njmax): the scene's count by kind, and above
    what C MuJoCo uses with the rod on the table (49 contacts; the episodes of modes 1-3 use at
    most 217 rows, measured over whole 8 s episodes in C)."""
    from mjx_dlo.sim import constraint_rows_bound

    model = scene.build_model(CABLE, SCENE)
    contacts = 3 * CABLE.vertices
    assert constraint_rows_bound(model, contacts) == 48 + 4 + 9 + 3 * contacts  # tendons, joint eqs, limits, contacts
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    assert data.ncon >= CABLE.vertices and 0 < data.nefc <= constraint_rows_bound(model, contacts)
    pyramidal = scene.build_model(CABLE, dataclasses.replace(SCENE, cone="pyramidal"))
    assert constraint_rows_bound(pyramidal, contacts) == 48 + 4 + 9 + 4 * contacts
    mujoco.mj_forward(pyramidal, data := mujoco.MjData(pyramidal))
    assert data.nefc <= constraint_rows_bound(pyramidal, contacts)


def test_scene_solver_reaches_the_model_and_unknown_names_are_refused():
    """`Scene.solver` picks MuJoCo's constraint solver by name (the accuracy benchmarks compare
    them); anything else is refused when the model is built, not silently replaced."""
    assert scene.build_model(CABLE, SCENE).opt.solver == mujoco.mjtSolver.mjSOL_NEWTON
    cg = scene.build_model(CABLE, dataclasses.replace(SCENE, solver="cg"))
    assert cg.opt.solver == mujoco.mjtSolver.mjSOL_CG
    with pytest.raises(ValueError, match="solver 'pgs'"):
        scene.build_model(CABLE, dataclasses.replace(SCENE, solver="pgs"))


def test_scene_jacobian_layout_changes_the_solve_not_the_physics():
    """`Scene.jacobian` (a speed setting: the C engine and MJX's JAX implementation take both
    layouts, MuJoCo Warp 3.17 only sparse for nv > 60) reaches the model, and the C engine's
    dense and sparse layouts give the same trajectory (E = 1e6, Mode 2): to float64 rounding
    through the descent, and within 0.2 mm once the pads close on the rod at t = 2 s, where the
    stiff finger contacts amplify rounding (measured 81 um; 27 um at tolerance 1e-10)."""
    from mjx_dlo.native import NativeSimulator

    assert scene.build_model(CABLE, SCENE).opt.jacobian == mujoco.mjtJacobian.mjJAC_AUTO
    with pytest.raises(ValueError, match="jacobian 'banded'"):
        scene.build_model(CABLE, dataclasses.replace(SCENE, jacobian="banded"))
    plan = probes.plan(2)
    tracks = {}
    for layout in ("sparse", "dense"):
        native = NativeSimulator(scene=dataclasses.replace(SCENE, jacobian=layout))
        assert mujoco.mj_isSparse(native.mj_model) == (layout == "sparse")
        data, ctl = native.reset(E_HI, plan["q0"], plan["tcp0"], plan["pinned"])
        track = []
        for action in plan["actions"][:25]:
            native.control_step(data, ctl, E_HI, action)
            track.append(native.vertices(data))
        tracks[layout] = np.stack(track)
    # Rows k are t = (k + 1) / 10 s; the pads reach the rod at 2.1 s (gripper closing from 1.5 s).
    touching = int(round(2.0 * SCENE.control_hz))
    assert np.abs(tracks["sparse"] - tracks["sparse"][0]).max() > 0.003  # pressed and gripped
    np.testing.assert_allclose(tracks["dense"][:touching], tracks["sparse"][:touching], rtol=0, atol=1e-9)
    np.testing.assert_allclose(tracks["dense"], tracks["sparse"], rtol=0, atol=2e-4)
