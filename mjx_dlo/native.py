"""The same scene stepped by MuJoCo's C engine: single episodes, references and export.

It runs the same compiled `MjModel`, the same controller (differential IK in JAX) and the
same bending forces (`mjx_dlo.rod`, jitted on the CPU) as the MJX simulator; only the
physics step is C `mj_step` in float64 instead of MJX. Tests compare the two.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_dlo import controller, probes, rod
from mjx_dlo._xla import classic_jit
from mjx_dlo.config import CABLE, PANDA, PROBE, SCENE, Cable, Panda, Probe, Scene
from mjx_dlo.scene import SceneIndex, build_model
from mjx_dlo.sim import deformation, other_vertex_forces, proprioception


class NativeSimulator:
    def __init__(self, cable: Cable = CABLE, scene: Scene = SCENE, panda: Panda = PANDA, probe: Probe = PROBE,
                 model: mujoco.MjModel | None = None):
        self.cable, self.scene, self.panda, self.probe = cable, scene, panda, probe
        self.mj_model = model if model is not None else build_model(cable, scene, panda)
        self.index = SceneIndex.of(self.mj_model, cable)
        self.kinematics = controller.arm_kinematics()
        self.vertex_pos0 = self.mj_model.body_pos[self.index.vertex_bodies].copy()
        rest_lengths = jnp.full(cable.segments, cable.segment_length)
        masses = jnp.asarray(self.index.vertex_masses(self.mj_model))
        timestep = float(self.mj_model.opt.timestep)
        self._forces = jax.jit(
            lambda x, v, ei, other=None: rod.applied_forces(
                x, v, ei, rest_lengths, cable.damping, masses, timestep, scene.bending_integration,
                scene.bending_hessian, scene.bending_theta, scene.bending_gamma, other, scene.bending_solver)
        )
        # The controller, outside MJX's step: XLA:CPU's classic emitters (mjx_dlo._xla).
        self._command = classic_jit(functools.partial(controller.command, self.kinematics))

    def vertices(self, data: mujoco.MjData) -> np.ndarray:
        return self.vertex_pos0 + data.qpos[self.index.vertex_qpos]

    def physics_step(self, data: mujoco.MjData, stiffness: float) -> None:
        other = None
        if self.scene.bending_lagged_forces and self.scene.bending_integration == "implicit":
            other = other_vertex_forces(data, self.index.vertex_dofs)
        forces = self._forces(
            self.vertices(data), data.qvel[self.index.vertex_dofs], stiffness * self.cable.second_moment, other
        )
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[self.index.vertex_dofs.ravel()] = np.asarray(forces, np.float64).ravel()
        mujoco.mj_step(self.mj_model, data)

    def control_step(self, data: mujoco.MjData, ctl: dict, stiffness: float, action) -> None:
        tcp_target, q_new, grip = self._command(ctl["tcp_target"], ctl["q_cmd"], jnp.asarray(action, jnp.float32))
        q_old, q_new = np.asarray(ctl["q_cmd"], np.float64), np.asarray(q_new, np.float64)
        n = self.scene.substeps
        data.ctrl[self.index.gripper_actuator] = float(controller.finger_target(grip, self.panda))
        for k in range(n):
            data.ctrl[self.index.arm_actuators] = q_old + (q_new - q_old) * (k + 1) / n
            self.physics_step(data, stiffness)
        ctl.update(tcp_target=tcp_target, q_cmd=jnp.asarray(q_new, jnp.float32))

    def reset(self, stiffness: float, q0, tcp0, pinned: bool) -> tuple[mujoco.MjData, dict]:
        data = mujoco.MjData(self.mj_model)
        q0 = np.asarray(q0, np.float64)
        data.qpos[self.index.arm_qpos] = q0
        data.qpos[self.index.finger_qpos] = self.panda.finger_travel
        data.ctrl[self.index.arm_actuators] = q0
        data.ctrl[self.index.gripper_actuator] = self.panda.finger_travel
        data.eq_active[self.index.pin_equalities] = bool(pinned)
        mujoco.mj_forward(self.mj_model, data)
        ctl = {"tcp_target": jnp.asarray(tcp0, jnp.float32), "q_cmd": jnp.asarray(q0, jnp.float32)}
        self.control_step(data, ctl, stiffness, np.zeros(4))  # settle, as the MJX reset does
        data.time = 0.0
        ctl["rest"] = self.vertices(data)[self.cable.tracked_vertices]
        return data, ctl

    def record(self, data: mujoco.MjData, ctl: dict, step: int) -> tuple[np.ndarray, np.ndarray]:
        v = self.vertices(data)
        opening = data.qpos[self.index.finger_qpos].sum() / (2 * self.panda.finger_travel)
        prop = proprioception(
            data.qpos[self.index.arm_qpos], data.qvel[self.index.arm_dofs], data.site_xpos[self.index.tcp_site],
            v[self.cable.midpoint_vertex], opening, step / (self.probe.steps - 1),
        )
        return deformation(v[self.cable.tracked_vertices], ctl["rest"]), prop

    def episode(self, stiffness: float, actions, q0, tcp0, pinned: bool) -> dict[str, np.ndarray]:
        """Same contract as `Simulator.episode`, one episode, float64 physics."""
        actions = np.asarray(actions)
        data, ctl = self.reset(stiffness, q0, tcp0, pinned)
        feats, props = zip(*[self.record(data, ctl, 0)], strict=True)
        feats, props = list(feats), list(props)
        for k, action in enumerate(actions[:-1], start=1):
            self.control_step(data, ctl, stiffness, action)
            f, p = self.record(data, ctl, k)
            feats.append(f)
            props.append(p)
        return {"nodes0": ctl["rest"], "features": np.stack(feats), "state": np.stack(props), "action": actions}

    def run(self, mode_number: int, stiffness: float) -> dict[str, np.ndarray]:
        return self.episode(stiffness, **probes.plan(mode_number, self.cable, self.scene, self.probe))
