"""The active-perception environment as a Brax environment: `mjx_dlo_active_probe`, version 0.

A free-free cable (no pinned end) with a fresh log-uniform stiffness per episode, the Panda
starting with its TCP `Probe.approach_height` above the cable's midpoint, fingers open.
Control at 10 Hz; an episode is the t = 0 reference plus 80 actions (81 recorded steps).

Contract (a change is a new version):
  observation (97,) = the 22-D state then the 75-D deformation, the dataset layout
                      (`mjx_dlo.sim.proprioception`, `mjx_dlo.sim.deformation`);
  action (4,) in [-1, 1]: a[0] -> gripper command (a[0] + 1) / 2 in [0, 1] (1 closed);
                      a[1:3] -> TCP displacement a * MAX_STEP = up to 2 cm per step and axis
                      (0.2 m/s), values outside [-1, 1] are clipped;
  reward            0 from the environment: eq. (2) needs the estimator at the episode's end,
                      so the training step assigns it (`mjx_dlo.rewards`);
  done              1 at the 80th action;
  info              phi (the episode's stiffness, eq. 1), nodes0 (25, 3) rest positions,
                      and the TCP, nodes and opening the reward terms read.

The physics is `mjx_dlo.sim.Simulator`, pure and jittable; `jax.vmap` (or Brax's training
wrappers) batch it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

from mjx_dlo import probes
from mjx_dlo.config import ACTION_DIM, CABLE, FEATURES_DIM, PANDA, PROBE, SCENE, STATE_DIM, Cable, Panda, Probe, \
    Scene, stiffness_from_phi
from mjx_dlo.controller import MAX_STEP
from mjx_dlo.sim import STATE_LAYOUT, Simulator

NAME = "mjx_dlo_active_probe"
VERSION = 0


def physical_action(action: jax.Array) -> jax.Array:
    """Policy action in [-1, 1]^4 -> [gripper in [0, 1], dx, dy, dz in metres]."""
    a = jnp.clip(action, -1.0, 1.0)
    return jnp.concatenate([(a[:1] + 1.0) / 2.0, a[1:] * MAX_STEP])


def policy_action(physical: np.ndarray) -> np.ndarray:
    """Inverse of `physical_action`: [gripper in [0, 1], dx, dy, dz in metres] -> [-1, 1]^4."""
    physical = np.asarray(physical, np.float32)
    if np.abs(physical[..., 1:]).max(initial=0.0) > MAX_STEP + 1e-6:
        raise ValueError(f"a displacement exceeds the action bound of {MAX_STEP} m per step")
    return np.concatenate([2.0 * physical[..., :1] - 1.0, physical[..., 1:] / MAX_STEP], axis=-1)


class ActiveProbe(Env):
    def __init__(self, impl: str = "auto", nworld: int | None = None, cable: Cable = CABLE, scene: Scene = SCENE,
                 panda: Panda = PANDA, probe: Probe = PROBE, graph_mode: str | None = None):
        """`graph_mode`: how Warp runs MuJoCo Warp's step (`Simulator`'s; None: MJX's default)."""
        self.sim = Simulator(impl=impl, cable=cable, scene=scene, panda=panda, probe=probe, nworld=nworld,
                             graph_mode=graph_mode)
        start = probes.plan(2, cable, scene, probe)  # Mode 2's start: above the midpoint, free ends
        self._q0, self._tcp0 = jnp.asarray(start["q0"]), jnp.asarray(start["tcp0"])
        self._script = start["actions"][:-1]  # the last row starts no interval
        # Mode 2's TCP path at the recorded times: the expert tracks it from wherever the TCP is.
        grasp = probes.rest_vertex(probes.mode(2, cable).grasp_vertex, cable, scene)
        self._path = jnp.asarray(np.stack([np.asarray(probes.tcp_path(t, grasp, probe))
                                           for t in probes.times(probe, scene)]), jnp.float32)
        self.episode_steps = probe.steps - 1
        self.substeps = scene.substeps

    @property
    def spec(self) -> dict:
        """What identifies this environment in a run directory."""
        return {"name": NAME, "version": VERSION, "impl": self.sim.impl, "episode_steps": self.episode_steps,
                "substeps": self.substeps, "timestep": self.sim.scene.timestep}

    def demonstration(self) -> np.ndarray:
        """Mode 2's scripted probe in this environment's action units (T, 4): the episodes of
        behaviour cloning (it starts where Mode 2 starts, so replaying it is Mode 2)."""
        return policy_action(self._script)

    def expert(self, obs: jax.Array) -> jax.Array:
        """Mode 2's script as a feedback controller, in action units, from one observation:
        the gripper as scripted at this step, and the TCP displacement that reaches the
        scripted path's next point from where the TCP is. Replayed open loop the script has no
        answer to a deviation; this expert has, so behaviour cloning can learn one (DART:
        demonstrations with noise injected, labelled by the expert)."""
        k = jnp.clip(jnp.round(obs[STATE_LAYOUT["progress"]] * self.episode_steps).astype(jnp.int32), 0,
                     self.episode_steps - 1)
        step = (self._path[k + 1] - obs[STATE_LAYOUT["tcp"]]) / MAX_STEP
        grip = jnp.asarray(policy_action(self._script))[k, 0]
        return jnp.concatenate([grip[None], jnp.clip(step, -1.0, 1.0)])

    @property
    def observation_size(self) -> int:
        return STATE_DIM + FEATURES_DIM

    @property
    def action_size(self) -> int:
        return ACTION_DIM

    @property
    def backend(self) -> str:
        return "mjx"

    def observation(self, sim_state) -> jax.Array:
        """The observation (97,) of a simulator state: proprioception, then deformation."""
        features, proprio = self.sim.observe(sim_state)
        return jnp.concatenate([proprio, features])

    def _info(self, sim_state, phi):
        data = sim_state.data
        return {"phi": phi, "nodes0": sim_state.rest, "tcp": self.sim.tcp(data),
                "nodes": self.sim.vertices(data)[self.sim.tracked], "opening": self.sim.gripper_opening(data)}

    def reset(self, rng: jax.Array) -> State:
        phi = jax.random.uniform(rng)
        sim_state = self.sim.reset(stiffness_from_phi(phi), self._q0, self._tcp0, jnp.asarray(False))
        zero = jnp.zeros(())
        return State(pipeline_state=sim_state, obs=self.observation(sim_state), reward=zero, done=zero,
                     metrics={}, info=self._info(sim_state, phi))

    def step(self, state: State, action: jax.Array) -> State:
        sim_state = self.sim.step(state.pipeline_state, physical_action(action))
        done = (sim_state.step >= self.episode_steps).astype(jnp.float32)
        return state.replace(pipeline_state=sim_state, obs=self.observation(sim_state), reward=jnp.zeros(()),
                             done=done, info=self._info(sim_state, state.info["phi"]))
