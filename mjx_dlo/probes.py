"""The paper's three scripted probing modes (Fig. 1) as jittable functions of time.

Every mode runs the same motion: descend onto the cable, close the gripper, lift the
grasped point by `Probe.lift`, drag it `Probe.drag` horizontally across the cable (+x, in
the table plane, away from the robot; with a pinned end, on the circle about the pin) and
hold still until the episode ends. Modes differ in where they grasp and whether one end is
pinned:

  Mode 1: midpoint grasp, vertex 0 pinned to the table (pinned-free ends);
  Mode 2: midpoint grasp, free ends (symmetric);
  Mode 3: quarter-point grasp (between the pinned-side end and the midpoint), free ends.

A scripted episode goes through the same action interface as the learned policy: the
actions are the per-step TCP displacements of the scripted path plus the gripper command.

A designed probe (`mjx_dlo.design`, `--mode designed:DIR`) is a `Mode` of the same motion
with its own grasp vertex, pin, drag heading and `Probe` (lift, drag distance, drag timing);
every function here takes either a mode number or such a `Mode`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_dlo.controller import initial_posture
from mjx_dlo.config import CABLE, MODES, PROBE, SCENE, Cable, Probe, Scene


@dataclasses.dataclass(frozen=True)
class Mode:
    number: int | str
    """1, 2 or 3 (the paper's), or "designed"."""
    grasp_vertex: int
    pinned: bool
    """Vertex 0 pinned to the table."""
    heading: float = 0.0
    """Drag direction in the table plane [rad] from +x (across the cable, away from the
    robot) toward +y. Free ends only: with a pin the drag runs on the circle about it."""
    probe: Probe | None = None
    """The motion's own timing, lift and drag (a designed probe); None: the caller's."""

    @property
    def label(self) -> str:
        """'1', '2', '3' or 'designed': names of its dataset and run directories."""
        return str(self.number)

    def as_dict(self) -> dict:
        """JSON-ready; `from_dict` inverts it."""
        return json_ready(dataclasses.asdict(self))

    @staticmethod
    def from_dict(d: dict) -> Mode:
        probe = d.get("probe")
        if probe is not None:
            probe = Probe(**{k: tuple(v) if isinstance(v, list) else v for k, v in probe.items()})
        return Mode(number=d["number"], grasp_vertex=int(d["grasp_vertex"]), pinned=bool(d["pinned"]),
                    heading=float(d.get("heading", 0.0)), probe=probe)


ModeSpec = int | Mode
"""A mode number of the paper's, or a `Mode` (a designed probe)."""


def json_ready(obj):
    """Tuples to lists, numpy scalars to Python ones, recursively (what JSON gives back)."""
    if isinstance(obj, dict):
        return {k: json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def mode(number: ModeSpec, cable: Cable = CABLE) -> Mode:
    if isinstance(number, Mode):
        return number
    if number not in MODES:
        raise ValueError(f"unknown mode {number!r}: choose one of {', '.join(map(str, MODES))}")
    quarter = cable.segments // 4
    return {
        1: Mode(1, cable.midpoint_vertex, True),
        2: Mode(2, cable.midpoint_vertex, False),
        3: Mode(3, quarter, False),
    }[number]


def rest_vertex(vertex: int, cable: Cable = CABLE, scene: Scene = SCENE) -> np.ndarray:
    """Rest position of a rod vertex [m]: on the table, along world y."""
    cx, cy, cz = scene.cable_center
    return np.array([cx, cy - cable.length / 2 + vertex * cable.segment_length, cz + cable.radius])


def min_jerk(t, t0: float, t1: float):
    """Smooth 0 -> 1 between t0 and t1 (zero velocity and acceleration at both ends)."""
    s = jnp.clip((t - t0) / (t1 - t0), 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def tcp_path(t, grasp_point, probe: Probe = PROBE, pivot=None, heading: float = 0.0):
    """Scripted TCP position [m] at time t [s] for a grasp at grasp_point (3,).

    The drag runs `probe.drag` in +x, across the cable (turned by `heading` toward +y).
    With a pinned end at `pivot` it runs
    the same distance on the circle about the pin instead, always perpendicular to the
    pin-to-grasp line: the cable is inextensible, and a straight drag would have to stretch
    it (sqrt(0.48^2 + 0.15^2) - 0.48 = 23 mm; the rod then slides through the grasp).
    """
    grasp_point = jnp.asarray(grasp_point)
    down = 1.0 - min_jerk(t, *probe.t_descend)
    up = min_jerk(t, *probe.t_lift)
    across = probe.drag * min_jerk(t, *probe.t_drag)
    if pivot is None:
        planar = across * jnp.stack([jnp.cos(heading), jnp.sin(heading)])
    else:
        arm = grasp_point[:2] - jnp.asarray(pivot)[:2]  # pin to grasp, in the table plane
        radius = jnp.linalg.norm(arm)
        angle = across / radius
        # Rotate the arm so that the grasp first moves in +x (the arm lies along the cable).
        turn = -jnp.sign(arm[1]) * angle
        c, s = jnp.cos(turn), jnp.sin(turn)
        planar = jnp.stack([c * arm[0] - s * arm[1], s * arm[0] + c * arm[1]]) - arm
    return grasp_point + jnp.concatenate([planar, (probe.approach_height * down + probe.lift * up)[None]])


def grip_command(t, probe: Probe = PROBE):
    """Gripper command in [0, 1] at time t: open, then closing over t_close, then closed."""
    return jnp.clip((t - probe.t_close[0]) / (probe.t_close[1] - probe.t_close[0]), 0.0, 1.0)


def times(probe: Probe = PROBE, scene: Scene = SCENE) -> np.ndarray:
    """The recorded times, t = 0 included: (81,) for 8 s at 10 Hz."""
    return np.arange(probe.steps) / scene.control_hz


def scripted_actions(grasp_point, probe: Probe = PROBE, scene: Scene = SCENE, pivot=None, heading: float = 0.0):
    """Actions (steps, 4) = [gripper, dx, dy, dz]: row k is issued at t_k for [t_k, t_k+1).

    The last row (t = T) starts no interval: zero displacement, gripper held.
    """
    t = jnp.asarray(times(probe, scene))
    path = jax.vmap(lambda ti: tcp_path(ti, grasp_point, probe, pivot, heading))(t)
    delta = jnp.concatenate([path[1:] - path[:-1], jnp.zeros((1, 3))])
    grip = jnp.concatenate([grip_command(t[1:], probe), grip_command(t[-1:], probe)])
    return jnp.concatenate([grip[:, None], delta], axis=1)


def start_tcp(grasp_point, probe: Probe = PROBE) -> np.ndarray:
    return np.asarray(grasp_point) + np.array([0.0, 0.0, probe.approach_height])


def plan(number: ModeSpec, cable: Cable = CABLE, scene: Scene = SCENE, probe: Probe = PROBE,
         q0: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Inputs of every scripted episode of a mode: actions, start posture and TCP, pin.

    A designed mode's own `Probe` replaces `probe` (it keeps the episode's duration). `q0`,
    when given, is the start posture already solved (`controller.reach` for many at once)."""
    m = mode(number, cable)
    probe = m.probe or probe
    grasp = rest_vertex(m.grasp_vertex, cable, scene)
    tcp0 = start_tcp(grasp, probe)
    pivot = rest_vertex(0, cable, scene) if m.pinned else None
    return {
        "actions": np.asarray(scripted_actions(grasp, probe, scene, pivot, m.heading), np.float32),
        "q0": (initial_posture(tcp0) if q0 is None else np.asarray(q0)).astype(np.float32),
        "tcp0": tcp0.astype(np.float32),
        "pinned": np.asarray(m.pinned),
    }
