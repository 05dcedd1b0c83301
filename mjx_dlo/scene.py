"""The simulated world, built with `mujoco.MjSpec`: a table, a particle rod and a Panda.

The rod is a *particle rod*: each of its 49 vertices is a world-child body with three
slide joints and a sphere geom that carries contact. 48 spatial tendons between vertex
sites are held at their rest lengths by tendon equality constraints (inextensible rod),
and bending is a discrete elastic rod computed in JAX (`mjx_dlo.rod`) and applied as
generalised forces. Only physics lives here; which probe runs is task logic elsewhere.

Everything that code reads back from the compiled model is found through MuJoCo names
(`SceneIndex`), never through literal qpos offsets.
"""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np

from mjx_dlo.config import CABLE, PANDA, SCENE, Cable, Panda, Scene

# Collision bits: the rod touches the table and the finger pads, nothing else touches.
TABLE_BIT, ROD_BIT, FINGER_BIT = 1, 2, 4

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))
FINGER_JOINTS = ("finger_left", "finger_right")
TCP_SITE = "tcp"
PIN_EQUALITIES = ("pin_x", "pin_y", "pin_z")

# Franka's modified-DH frames as (parent-relative position, quaternion w x y z).
_RX_NEG = (1.0, -1.0, 0.0, 0.0)  # -90 deg about x, unnormalised (MjSpec normalises)
_RX_POS = (1.0, 1.0, 0.0, 0.0)
_PANDA_FRAMES = (
    ((0.0, 0.0, 0.333), (1.0, 0.0, 0.0, 0.0)),
    ((0.0, 0.0, 0.0), _RX_NEG),
    ((0.0, -0.316, 0.0), _RX_POS),
    ((0.0825, 0.0, 0.0), _RX_POS),
    ((-0.0825, 0.384, 0.0), _RX_NEG),
    ((0.0, 0.0, 0.0), _RX_POS),
    ((0.088, 0.0, 0.0), _RX_POS),
)
_FLANGE = 0.107  # link7 to flange [m]
_HAND_YAW = (math.cos(-math.pi / 8), 0.0, 0.0, math.sin(-math.pi / 8))  # -45 deg about z
_FINGER_BASE = 0.0584  # hand to finger joint frames [m]
# Link capsules (from, to) in each link's frame: visual bulk and inertia only.
_LINK_CAPSULES = (
    ((0.0, 0.0, -0.19), (0.0, 0.0, -0.05), 0.06),
    ((0.0, 0.0, -0.06), (0.0, -0.14, 0.0), 0.06),
    ((0.0, 0.0, -0.12), (0.0, 0.0, 0.0), 0.055),
    ((0.0, 0.0, 0.0), (-0.08, 0.09, 0.0), 0.055),
    ((0.0, 0.0, -0.22), (0.0, 0.06, -0.02), 0.05),
    ((0.0, 0.0, -0.02), (0.08, 0.0, 0.0), 0.045),
    ((0.0, 0.0, 0.0), (0.0, 0.0, 0.09), 0.04),
)


def add_panda(spec: mujoco.MjSpec, panda: Panda = PANDA, scene: Scene = SCENE) -> None:
    """Adds the Panda arm, hand and two finger pads, with joint position servos."""
    parent = spec.worldbody.add_body(name="link0", pos=list(panda.base))
    parent.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.07, 0.07], pos=[0, 0, 0.07],
        contype=0, conaffinity=0, rgba=[0.9, 0.9, 0.9, 1], mass=1.0,
    )
    for i, ((pos, quat), (a, b, r), mass) in enumerate(
        zip(_PANDA_FRAMES, _LINK_CAPSULES, panda.link_masses), start=1
    ):
        body = parent.add_body(name=f"link{i}", pos=list(pos), quat=list(quat), gravcomp=1.0)
        body.add_joint(
            name=f"joint{i}", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1],
            range=[panda.joint_lower[i - 1], panda.joint_upper[i - 1]], limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=panda.armature,
        )
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[*a, *b], size=[r, 0, 0], mass=mass,
            contype=0, conaffinity=0, rgba=[0.95, 0.95, 0.95, 1],
        )
        parent = body
    hand = parent.add_body(name="hand", pos=[0, 0, _FLANGE], quat=list(_HAND_YAW), gravcomp=1.0)
    hand.add_geom(
        type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.1, 0.025], pos=[0, 0, 0.03], mass=panda.hand_mass,
        contype=0, conaffinity=0, rgba=[0.95, 0.95, 0.95, 1],
    )
    hand.add_site(name=TCP_SITE, pos=[0, 0, panda.tcp_offset], size=[0.004, 0, 0])
    pad = panda.pad_half_size
    pad_z = panda.tcp_offset - _FINGER_BASE
    for name, quat in zip(FINGER_JOINTS, ([1, 0, 0, 0], [0, 0, 0, 1])):
        finger = hand.add_body(name=name, pos=[0, 0, _FINGER_BASE], quat=quat, gravcomp=1.0)
        finger.add_joint(
            name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[0, 1, 0], range=[0, panda.finger_travel],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE, damping=10.0, armature=0.01,
        )
        finger.add_geom(  # the finger itself: visual only
            type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.01, 0.006, 0.022], pos=[0, 0.006 + pad[1], 0.022],
            mass=panda.finger_mass, contype=0, conaffinity=0, rgba=[0.3, 0.3, 0.3, 1],
        )
        finger.add_geom(  # the pad: the only part of the robot that touches anything
            name=f"{name}_pad", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(pad), pos=[0, pad[1], pad_z],
            mass=0.005, contype=FINGER_BIT, conaffinity=ROD_BIT, priority=1, condim=3,
            friction=[scene.finger_friction, 0.005, 0.0001],
            solref=list(scene.finger_solref), solimp=list(scene.finger_solimp), rgba=[0.2, 0.2, 0.8, 1],
        )
    # The fingers move as one, as on the real gripper; only the left one is driven.
    spec.add_equality(
        name="finger_coupling", type=mujoco.mjtEq.mjEQ_JOINT, name1=FINGER_JOINTS[1], name2=FINGER_JOINTS[0],
        data=[0, 1] + [0] * 10, solref=[0.005, 1.0],
    )
    for i, name in enumerate(ARM_JOINTS):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=panda.kp[i], kv=panda.kv[i])
        act.ctrlrange = [panda.joint_lower[i], panda.joint_upper[i]]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    grip = spec.add_actuator(name="gripper", target=FINGER_JOINTS[0], trntype=mujoco.mjtTrn.mjTRN_JOINT)
    grip.set_to_position(kp=panda.finger_kp, kv=0.0)
    grip.ctrlrange = [0.0, panda.finger_travel]
    grip.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
    grip.forcerange = [-panda.grip_force, panda.grip_force]
    grip.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE


def add_cable(spec: mujoco.MjSpec, cable: Cable = CABLE, scene: Scene = SCENE) -> None:
    """Adds the particle rod straight along world y, resting on the table."""
    cx, cy, cz = scene.cable_center
    masses = cable.vertex_masses
    for i in range(cable.vertices):
        y = cy - cable.length / 2 + i * cable.segment_length
        body = spec.worldbody.add_body(name=f"v{i}", pos=[cx, y, cz + cable.radius])
        for axis, vec in zip("xyz", np.eye(3)):
            body.add_joint(name=f"v{i}_{axis}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=list(vec))
        body.add_geom(
            name=f"v{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[cable.radius, 0, 0], mass=float(masses[i]),
            contype=ROD_BIT, conaffinity=TABLE_BIT | FINGER_BIT, condim=3,
            friction=[scene.cable_friction, 0.005, 0.0001], rgba=[0.9, 0.4, 0.1, 1],
        )
        body.add_site(name=f"v{i}", size=[0.001, 0, 0])
    for i in range(cable.segments):
        tendon = spec.add_tendon(name=f"e{i}", width=cable.radius, rgba=[0.9, 0.4, 0.1, 1])
        tendon.wrap_site(f"v{i}")
        tendon.wrap_site(f"v{i + 1}")
        # Zero polynomial: length - rest length = 0, i.e. the rod is inextensible.
        spec.add_equality(
            name=f"e{i}", type=mujoco.mjtEq.mjEQ_TENDON, name1=f"e{i}", data=[0.0] * 12,
            solref=[2 * scene.timestep, 1.0], solimp=list(scene.rigid_solimp),
        )
    # Mode 1's pinned end: vertex 0 held in place, inactive unless the mode asks.
    for name, axis in zip(PIN_EQUALITIES, "xyz"):
        spec.add_equality(
            name=name, type=mujoco.mjtEq.mjEQ_JOINT, name1=f"v0_{axis}", data=[0.0] * 12,
            active=False, solref=[2 * scene.timestep, 1.0], solimp=list(scene.rigid_solimp),
        )


def add_table(spec: mujoco.MjSpec, scene: Scene = SCENE) -> None:
    cx, cy, cz = scene.cable_center
    spec.worldbody.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.8, 0.8, 0.01], pos=[cx - 0.2, cy, cz],
        contype=TABLE_BIT, conaffinity=ROD_BIT, priority=1, condim=3,
        friction=[scene.table_friction, 0.005, 0.0001], solref=list(scene.table_solref), rgba=[0.55, 0.45, 0.35, 1],
    )


OPTIONS = {
    "cone": {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL},
    "solver": {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG},
    "jacobian": {"auto": mujoco.mjtJacobian.mjJAC_AUTO, "sparse": mujoco.mjtJacobian.mjJAC_SPARSE,
                 "dense": mujoco.mjtJacobian.mjJAC_DENSE},
}
"""The Scene fields that name a MuJoCo option (`Scene.cone`, `.solver`, `.jacobian`): their names
for MuJoCo's values."""


def _set_options(spec: mujoco.MjSpec, scene: Scene) -> None:
    opt = spec.option
    opt.timestep = scene.timestep
    opt.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    for field, names in OPTIONS.items():
        name = getattr(scene, field)
        if name not in names:
            raise ValueError(f"{field} {name!r}: choose from {', '.join(names)}")
        setattr(opt, field, names[name])
    opt.impratio = scene.impratio
    opt.iterations = scene.iterations
    opt.ls_iterations = scene.ls_iterations
    opt.tolerance = scene.tolerance
    spec.compiler.autolimits = True
    spec.compiler.degree = False  # joint ranges are given in radians


def build_spec(cable: Cable = CABLE, scene: Scene = SCENE, panda: Panda = PANDA) -> mujoco.MjSpec:
    """The full scene: table, cable and Panda."""
    spec = mujoco.MjSpec()
    spec.modelname = "mjx_dlo"
    _set_options(spec, scene)
    spec.worldbody.add_light(pos=[0.5, 0, 1.5], dir=[0, 0, -1], diffuse=[0.8, 0.8, 0.8])
    cx, cy, _ = scene.cable_center
    spec.worldbody.add_camera(name="side", pos=[cx + 0.9, cy - 0.9, 0.7], xyaxes=[0.707, 0.707, 0, -0.3, 0.3, 0.9])
    spec.worldbody.add_camera(name="top", pos=[cx, cy, 1.2], xyaxes=[0, 1, 0, -1, 0, 0])
    add_table(spec, scene)
    add_cable(spec, cable, scene)
    add_panda(spec, panda, scene)
    return spec


def build_arm_spec(panda: Panda = PANDA, scene: Scene = SCENE) -> mujoco.MjSpec:
    """The Panda alone: the kinematic model the Cartesian controller differentiates."""
    spec = mujoco.MjSpec()
    spec.modelname = "panda_kinematics"
    _set_options(spec, scene)
    add_panda(spec, panda, scene)
    return spec


def build_model(cable: Cable = CABLE, scene: Scene = SCENE, panda: Panda = PANDA) -> mujoco.MjModel:
    return build_spec(cable, scene, panda).compile()


@dataclasses.dataclass(frozen=True)
class SceneIndex:
    """Addresses in a compiled model, looked up by MuJoCo name once."""

    vertex_bodies: np.ndarray  # (49,) body ids of the rod vertices, in order along the rod
    vertex_dofs: np.ndarray  # (49, 3) dof addresses of each vertex's x, y, z slides
    vertex_qpos: np.ndarray  # (49, 3) qpos addresses of the same
    arm_qpos: np.ndarray  # (7,)
    arm_dofs: np.ndarray  # (7,)
    finger_qpos: np.ndarray  # (2,)
    arm_actuators: np.ndarray  # (7,)
    gripper_actuator: int
    tcp_site: int
    pin_equalities: np.ndarray  # (3,)
    table_geom: int
    pad_geoms: np.ndarray  # (2,)
    vertex_geoms: np.ndarray  # (49,)

    def vertex_masses(self, model: mujoco.MjModel) -> np.ndarray:
        """The rod's diagonal mass matrix per vertex (49,) [kg], read from the model: body
        mass plus armature, which must be equal on a vertex's three slides (it is zero)."""
        armature = model.dof_armature[self.vertex_dofs]
        if not np.allclose(armature, armature[:, :1]):
            raise ValueError("rod vertex dofs have unequal armature: the implicit bending needs M = m_i I")
        return model.body_mass[self.vertex_bodies] + armature[:, 0]

    @classmethod
    def of(cls, model: mujoco.MjModel, cable: Cable = CABLE) -> "SceneIndex":
        def jid(name):
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

        def ids(kind, names):
            return np.array([mujoco.mj_name2id(model, kind, n) for n in names], dtype=np.int32)

        n = cable.vertices
        vjoints = np.array([[jid(f"v{i}_{a}") for a in "xyz"] for i in range(n)])
        arm = np.array([jid(j) for j in ARM_JOINTS])
        fingers = np.array([jid(j) for j in FINGER_JOINTS])
        index = cls(
            vertex_bodies=ids(mujoco.mjtObj.mjOBJ_BODY, [f"v{i}" for i in range(n)]),
            vertex_dofs=model.jnt_dofadr[vjoints].astype(np.int32),
            vertex_qpos=model.jnt_qposadr[vjoints].astype(np.int32),
            arm_qpos=model.jnt_qposadr[arm].astype(np.int32),
            arm_dofs=model.jnt_dofadr[arm].astype(np.int32),
            finger_qpos=model.jnt_qposadr[fingers].astype(np.int32),
            arm_actuators=ids(mujoco.mjtObj.mjOBJ_ACTUATOR, ARM_JOINTS),
            gripper_actuator=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "gripper"),
            tcp_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TCP_SITE),
            pin_equalities=ids(mujoco.mjtObj.mjOBJ_EQUALITY, PIN_EQUALITIES),
            table_geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "table"),
            pad_geoms=ids(mujoco.mjtObj.mjOBJ_GEOM, [f"{f}_pad" for f in FINGER_JOINTS]),
            vertex_geoms=ids(mujoco.mjtObj.mjOBJ_GEOM, [f"v{i}" for i in range(n)]),
        )
        for field in dataclasses.fields(index):
            value = np.asarray(getattr(index, field.name))
            if (value < 0).any():
                raise ValueError(f"model lacks a named element for SceneIndex.{field.name}")
        return index
