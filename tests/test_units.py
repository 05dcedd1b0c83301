"""Pure functions, no physics engine: eq. 1, the rod's energy, the probe scripts, the
signal layout and the read-outs."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_dlo import metrics, probes, rod
from mjx_dlo.config import CABLE, FEATURES_DIM, PROBE, STATE_DIM, phi_from_stiffness, stiffness_from_phi
from mjx_dlo.sim import deformation, proprioception


def test_phi_is_eq1():
    assert phi_from_stiffness(1e4) == pytest.approx(0.0)
    assert phi_from_stiffness(1e5) == pytest.approx(0.5)
    assert phi_from_stiffness(1e6) == pytest.approx(1.0)
    e = np.geomspace(1e4, 1e6, 7)
    assert np.allclose(stiffness_from_phi(phi_from_stiffness(e)), e)
    assert np.allclose(np.asarray(phi_from_stiffness(jnp.asarray(e))), phi_from_stiffness(e), atol=1e-6)


def test_cable_constants():
    assert CABLE.vertices == 49 and len(CABLE.tracked_vertices) == 25 and FEATURES_DIM == 75
    assert CABLE.tracked_vertices[0] == 0 and CABLE.tracked_vertices[-1] == 48
    assert CABLE.vertex_masses.sum() == pytest.approx(CABLE.density * CABLE.area * CABLE.length)
    assert CABLE.second_moment == pytest.approx(np.pi * 0.0075**4 / 4)


def _arc(radius: float, n: int, length: float) -> jnp.ndarray:
    s = jnp.linspace(0.0, length, n + 1)
    return jnp.stack([radius * jnp.sin(s / radius), radius * (1 - jnp.cos(s / radius)), 0 * s], axis=1)


def test_bending_energy_of_an_arc_is_half_ei_kappa2_l(x64):
    n, length, radius, ei = 200, 0.96, 0.3, 2.5e-3
    x = _arc(radius, n, length)
    # Chord lengths of the arc are the rest lengths: the polyline is unstretched.
    rest = jnp.linalg.norm(x[1:] - x[:-1], axis=1)
    energy = rod.bending_energy(x, ei, rest)
    # The interior Voronoi lengths cover the rod less half an edge at each end.
    expected = 0.5 * ei * (1 / radius) ** 2 * (length - length / n)
    assert float(energy) == pytest.approx(expected, rel=1e-3)


def test_bending_forces_vanish_for_straight_rods_and_rigid_motion():
    key = jax.random.key(0)
    x = _arc(0.2, 48, 0.96)
    rest = jnp.linalg.norm(x[1:] - x[:-1], axis=1)
    straight = jnp.stack([jnp.zeros(49), jnp.arange(49) * 0.02, jnp.zeros(49)], 1)
    assert jnp.abs(rod.bending_forces(straight, jnp.zeros((49, 3)), 1.0, jnp.full(48, 0.02), 0.0)).max() < 1e-6
    f = rod.bending_forces(x, jnp.zeros((49, 3)), 1.0, rest, 0.0)
    assert jnp.abs(f.sum(0)).max() < 1e-4 * jnp.abs(f).max()  # no net force
    # Damping ignores a rigid translation of a bent rod, and a rigid rotation of a straight
    # one (H (w x x) = w x grad V, zero only where the rod is unloaded).
    v_trans = jnp.broadcast_to(jax.random.normal(key, (3,)), (49, 3))
    damped = rod.bending_forces(x, v_trans, 1.0, rest, 1.0) - f
    assert jnp.abs(damped).max() < 1e-3 * jnp.abs(f).max()
    v_rot = jnp.cross(jnp.array([0.0, 0.0, 1.0]), straight)
    assert jnp.abs(rod.bending_forces(straight, v_rot, 1.0, jnp.full(48, 0.02), 1.0)).max() < 1e-4
    # The forces point downhill: a small step along them releases bending energy.
    step = 1e-6 * f / jnp.abs(f).max()
    assert rod.bending_energy(x + step, 1.0, rest) < rod.bending_energy(x, 1.0, rest)


def test_scripted_motion():
    grasp = probes.rest_vertex(24)
    t = probes.times()
    assert len(t) == 81 and t[0] == 0 and t[-1] == pytest.approx(8.0)
    path = np.stack([np.asarray(probes.tcp_path(ti, grasp)) for ti in t])
    assert np.allclose(path[0], grasp + [0, 0, PROBE.approach_height])
    assert np.allclose(path[-1] - grasp, [PROBE.drag, 0.0, PROBE.lift], atol=1e-6)
    static = t >= PROBE.t_drag[1]
    assert np.allclose(path[static], path[-1])  # 2 s static at the end
    actions = np.asarray(probes.scripted_actions(grasp))
    assert actions.shape == (81, 4)
    assert np.allclose(path[0] + actions[:-1, 1:].sum(0), path[-1], atol=1e-6)
    assert actions[0, 0] == 0 and actions[-1, 0] == 1 and np.all(np.diff(actions[:, 0]) >= 0)
    assert np.allclose(actions[:, 2], 0.0)  # the drag is across the cable (+x), never along it


def test_pinned_drag_keeps_the_pin_distance():
    grasp, pin = probes.rest_vertex(24), probes.rest_vertex(0)
    path = np.stack([np.asarray(probes.tcp_path(t, grasp, pivot=pin)) for t in probes.times()])
    radius = np.linalg.norm(path[:, :2] - pin[:2], axis=1)
    assert np.allclose(radius, radius[0], atol=1e-6)
    travelled = np.linalg.norm(np.diff(path[:, :2], axis=0), axis=1).sum()
    assert travelled == pytest.approx(PROBE.drag, rel=1e-3)
    assert path[-1, 0] - grasp[0] > 0.14  # still mostly across the cable


def test_modes():
    assert probes.mode(1).pinned and not probes.mode(2).pinned and not probes.mode(3).pinned
    assert probes.mode(1).grasp_vertex == probes.mode(2).grasp_vertex == 24
    assert probes.mode(3).grasp_vertex == 12
    with pytest.raises(ValueError, match="unknown mode"):
        probes.mode(4)


def test_the_start_posture_is_memoized_and_each_call_gets_its_own_copy():
    from mjx_dlo import controller

    tcp0 = probes.start_tcp(probes.rest_vertex(24))
    first, second = controller.initial_posture(tcp0), controller.initial_posture(tcp0)
    assert first is not second and np.array_equal(first, second)
    first[:] = 0.0  # a caller's edit stays its own
    np.testing.assert_array_equal(controller.initial_posture(tcp0), second)
    err, _ = controller.native_arm()._error_and_jacobian(np.asarray(second, np.float64), tcp0)
    assert controller.reached(err)  # the posture reaches its target (C kinematics: no compile)
    with pytest.raises(ValueError, match="out of the Panda's reach"):
        controller.initial_posture(np.array([2.0, 0.0, 0.5]))


def test_signal_layout():
    nodes = np.arange(75, dtype=float).reshape(25, 3)
    feat = deformation(nodes, nodes - [1.0, 2.0, 3.0])
    assert feat.shape == (75,) and np.allclose(feat[:6], [1, 2, 3, 1, 2, 3])
    prop = proprioception(np.zeros(7), np.ones(7), np.full(3, 2.0), np.full(3, 3.0), 0.5, 0.25)
    assert prop.shape == (STATE_DIM,)
    assert np.allclose(prop[metrics.TCP], 2.0) and np.allclose(prop[metrics.MIDPOINT], 3.0)
    assert prop[20] == 0.5 and prop[21] == 0.25


def test_grasp_slip_metric():
    steps = PROBE.steps
    nodes0 = np.zeros((25, 3))
    state = np.zeros((steps, 22))
    state[:, 14] = np.linspace(0, 0.15, steps)  # TCP moves in x
    features = np.zeros((steps, 75))
    features[:, 12 * 3] = state[:, 14]  # the grasped node (vertex 24) follows exactly
    assert metrics.grasp_slip(nodes0, features, state, 24) == pytest.approx(0.0, abs=1e-12)
    features[-1, 12 * 3] -= 0.01  # slips 1 cm at the end
    assert metrics.grasp_slip(nodes0, features, state, 24) == pytest.approx(0.01)
