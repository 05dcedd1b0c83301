"""Cartesian control of the Panda: differential inverse kinematics in JAX.

A command is an end-effector displacement (dx, dy, dz) plus a gripper command. The
controller keeps the commanded TCP position and the commanded joint configuration; each
control step it moves the TCP target by the (clipped) displacement and solves for the joint
targets by damped least squares on the arm's own MuJoCo kinematics (`mjx.kinematics` on an
arm-only model, differentiated with `jax.jacfwd`), holding the hand vertical with the
fingers closing across the cable, and pulling the redundant degree of freedom toward the
nominal posture. Joint position servos then track those targets. The controller works on
commanded, not measured, joints, so it is pure kinematics and the same for every backend.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from mjx_dlo._xla import classic_jit
from mjx_dlo.config import PANDA, SCENE, Panda, Scene
from mjx_dlo.scene import ARM_JOINTS, TCP_SITE, build_arm_spec

# TCP frame wanted in the world: x along the cable (world y), y = finger closing axis
# (world x, across the cable), z pointing down.
GRASP_ROTATION = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])

MAX_STEP = 0.02
"""Largest TCP displacement per control step per axis [m]: 0.2 m/s at 10 Hz."""


class ArmKinematics:
    """Forward kinematics and damped-least-squares IK of the Panda's TCP."""

    def __init__(self, panda: Panda = PANDA, scene: Scene = SCENE):
        mj = build_arm_spec(panda, scene).compile()
        self._model = mjx.put_model(mj, impl="jax")
        self._data = mjx.make_data(self._model, impl="jax")
        self._arm_qpos = np.array([mj.jnt_qposadr[mj.joint(j).id] for j in ARM_JOINTS])
        self._tcp = mj.site(TCP_SITE).id
        self._tcp_body = int(mj.site_bodyid[self._tcp])
        self._arm_dofs = np.array([mj.jnt_dofadr[mj.joint(j).id] for j in ARM_JOINTS])
        self.lower = jnp.asarray(panda.joint_lower)
        self.upper = jnp.asarray(panda.joint_upper)
        self.home = jnp.asarray(panda.home)

    def _kinematics(self, q: jax.Array) -> mjx.Data:
        d = self._data.replace(qpos=self._data.qpos.at[self._arm_qpos].set(q))
        d = mjx.kinematics(self._model, d)
        return mjx.com_pos(self._model, d)

    def tcp_pose(self, q: jax.Array) -> tuple[jax.Array, jax.Array]:
        """TCP position (3,) and rotation matrix (3, 3) for arm joints q (7,)."""
        d = self._kinematics(q)
        return d.site_xpos[self._tcp], d.site_xmat[self._tcp].reshape(3, 3)

    def _error_and_jacobian(self, q: jax.Array, target: jax.Array) -> tuple[jax.Array, jax.Array]:
        d = self._kinematics(q)
        pos, rot = d.site_xpos[self._tcp], d.site_xmat[self._tcp].reshape(3, 3)
        jacp, jacr = mjx.jac(self._model, d, pos, self._tcp_body)
        dofs = self._arm_dofs
        jac = jnp.concatenate([jacp[dofs].T, jacr[dofs].T])  # (6, 7)
        return jnp.concatenate([target - pos, orientation_error(rot)]), jac

    def task_error(self, q: jax.Array, target: jax.Array) -> jax.Array:
        """6-D error: position (3) and orientation (3, small-angle axis) to the grasp frame."""
        return self._error_and_jacobian(q, target)[0]

    def solve(self, q: jax.Array, target: jax.Array, iterations: int = 3, damping: float = 1e-2,
              posture_gain: float = 0.2) -> jax.Array:
        """Joint configuration that puts the TCP at target, starting from q."""

        def body(_, q):
            err, jac = self._error_and_jacobian(q, target)
            jjt = jac @ jac.T + damping**2 * jnp.eye(6)
            pinv = jac.T @ jnp.linalg.inv(jjt)
            null = jnp.eye(7) - pinv @ jac
            dq = pinv @ err + null @ (posture_gain * (self.home - q))
            return jnp.clip(q + dq, self.lower, self.upper)

        return jax.lax.fori_loop(0, iterations, body, q)


def orientation_error(rot):
    """Small-angle rotation vector taking the frame rot (3, 3) to GRASP_ROTATION (jax or numpy)."""
    xp = jnp if isinstance(rot, jax.Array) else np
    return 0.5 * xp.sum(xp.cross(rot.T, GRASP_ROTATION.T), axis=0)


@functools.cache
def arm_kinematics() -> ArmKinematics:
    return ArmKinematics()


REACH_POSITION = 1e-3
"""Largest TCP position error [m] per axis of a reached target..."""
REACH_ORIENTATION = 1e-2
"""...and orientation error [rad] per axis (small-angle rotation vector)."""


def reached(err: np.ndarray) -> np.ndarray:
    """Whether 6-D task errors (..., 6) are within the reach tolerances."""
    err = np.asarray(err)
    return (np.abs(err[..., :3]).max(-1) <= REACH_POSITION) & (np.abs(err[..., 3:]).max(-1) <= REACH_ORIENTATION)


def initial_posture(target: np.ndarray, iterations: int = 60) -> np.ndarray:
    """Arm joints with the TCP at target in the grasp orientation, from the home posture.

    Memoized per (float32 target, iterations): the solve is a pure function of them, paid by
    every scripted episode's plan (`probes.plan`) otherwise. Each call gets its own copy."""
    key = np.asarray(target, np.float32)
    return _initial_posture(key.tobytes(), key.shape, iterations).copy()


@functools.lru_cache(maxsize=256)
def _initial_posture(target: bytes, shape: tuple, iterations: int) -> np.ndarray:
    kin = arm_kinematics()
    tcp = jnp.asarray(np.frombuffer(target, np.float32).reshape(shape))
    q = _solve_jit(kin, jnp.asarray(kin.home), tcp, iterations)
    err = np.asarray(_error_jit(kin, q, tcp))
    if not reached(err):
        raise ValueError(f"TCP target {np.round(np.asarray(tcp), 3).tolist()} is out of the Panda's reach")
    return np.asarray(q)


@functools.partial(classic_jit, static_argnums=(0, 3))
def _solve_jit(kin, q, target, iterations):
    return kin.solve(q, target, iterations=iterations)


@functools.partial(classic_jit, static_argnums=(0,))
def _error_jit(kin, q, target):
    return kin.task_error(q, target)


class NativeArm:
    """The same damped-least-squares solve as `ArmKinematics.solve`, on MuJoCo's C
    kinematics in float64: a 60-iteration solve in milliseconds on a CPU, without a compile,
    for checking the reach of many probe designs (`reach`)."""

    def __init__(self, panda: Panda = PANDA, scene: Scene = SCENE):
        import mujoco

        self._mj = mujoco
        self.model = build_arm_spec(panda, scene).compile()
        self.data = mujoco.MjData(self.model)
        self._qpos = np.array([self.model.jnt_qposadr[self.model.joint(j).id] for j in ARM_JOINTS])
        self._dofs = np.array([self.model.jnt_dofadr[self.model.joint(j).id] for j in ARM_JOINTS])
        self._tcp = self.model.site(TCP_SITE).id
        self.lower, self.upper = np.asarray(panda.joint_lower), np.asarray(panda.joint_upper)
        self.home = np.asarray(panda.home, np.float64)

    def _error_and_jacobian(self, q: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mj, m, d = self._mj, self.model, self.data
        d.qpos[self._qpos] = q
        mj.mj_kinematics(m, d)
        mj.mj_comPos(m, d)
        jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
        mj.mj_jacSite(m, d, jacp, jacr, self._tcp)
        rot = d.site_xmat[self._tcp].reshape(3, 3)
        err = np.concatenate([target - d.site_xpos[self._tcp], orientation_error(rot)])
        return err, np.concatenate([jacp[:, self._dofs], jacr[:, self._dofs]])

    def solve(self, target: np.ndarray, iterations: int = 60, damping: float = 1e-2,
              posture_gain: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
        """Joints (7,) from the home posture toward target, and the 6-D task error left."""
        q, target = self.home.copy(), np.asarray(target, np.float64)
        for _ in range(iterations):
            err, jac = self._error_and_jacobian(q, target)
            pinv = jac.T @ np.linalg.inv(jac @ jac.T + damping**2 * np.eye(6))
            q = np.clip(q + pinv @ err + (np.eye(7) - pinv @ jac) @ (posture_gain * (self.home - q)),
                        self.lower, self.upper)
        return q, self._error_and_jacobian(q, target)[0]


@functools.cache
def native_arm() -> NativeArm:
    return NativeArm()


def reach(targets: np.ndarray, iterations: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """`initial_posture` for many TCP targets (N, 3), in the C engine (`NativeArm`): joints
    (N, 7) float32 and whether each target is reached (N,), instead of an error."""
    arm = native_arm()
    solved = [arm.solve(t, iterations) for t in np.asarray(targets, np.float64).reshape(-1, 3)]
    if not solved:
        return np.zeros((0, 7), np.float32), np.zeros(0, bool)
    q, err = (np.array(x) for x in zip(*solved, strict=True))
    return q.astype(np.float32), reached(err)


def clip_displacement(delta: jax.Array) -> jax.Array:
    return jnp.clip(delta, -MAX_STEP, MAX_STEP)


def command(kin: ArmKinematics, tcp_target: jax.Array, q_cmd: jax.Array, action: jax.Array):
    """Applies an action [gripper, dx, dy, dz] to the commanded TCP and joints.

    Returns the new TCP target, the joint targets that reach it, and the gripper command.
    """
    tcp_target = tcp_target + clip_displacement(action[1:])
    return tcp_target, kin.solve(q_cmd, tcp_target), jnp.clip(action[0], 0.0, 1.0)


def finger_target(grip: jax.Array, panda: Panda = PANDA) -> jax.Array:
    """Finger servo target [m] for a gripper command in [0, 1] (0 open, 1 closed)."""
    return panda.finger_travel * (1.0 - jnp.clip(grip, 0.0, 1.0))

