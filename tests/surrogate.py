"""A test double of `mjx_dlo_active_probe` for the PPO loop's CPU tests: the same contract
(97-D observation in the dataset layout, 4-D action in [-1, 1], info phi / nodes0 / tcp /
nodes / opening, episode_steps, demonstration) over a few lines of analytic kinematics
instead of MuJoCo, so that the whole compiled training step compiles in seconds on a CPU.

It is not physics and says nothing about cables: the TCP integrates the action; closing the
gripper within 3 cm of the midpoint grasps it; a grasped cable's nodes then follow the TCP
with a displacement decaying along the cable over a length that grows with phi, so that the
estimator has something to learn and the gate something to measure. `nan_above` poisons the
observations of episodes with phi above it (fault injection). `expert` is the demonstration as
a feedback controller, as the real environment's is.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State

NODES = 25
MAX_STEP = 0.02


class SurrogateProbe(Env):
    def __init__(self, steps: int = 8, nan_above: float | None = None):
        self.episode_steps = steps
        self.substeps = 1
        self.nan_above = nan_above
        self.rest = jnp.stack([jnp.full(NODES, 0.5), jnp.linspace(-0.48, 0.48, NODES), jnp.full(NODES, 0.0075)], 1)
        self.spec = {"name": "surrogate", "steps": steps, "nan_above": nan_above}
        self.tcp0 = jnp.array([0.5, 0.0, 0.0475])

    @property
    def observation_size(self):
        return 97

    @property
    def action_size(self):
        return 4

    @property
    def backend(self):
        return "surrogate"

    def demonstration(self) -> np.ndarray:
        """Down 4 cm in two steps, close, drag +x 1 cm per step."""
        a = np.zeros((self.episode_steps, 4), np.float32)
        a[:, 0] = -1.0
        a[:2, 3] = -1.0
        a[2:, 0] = 1.0
        a[3:, 1] = 0.5
        return a

    def expert(self, obs):
        """The demonstration as feedback: scripted gripper, TCP step towards the scripted path."""
        demo = jnp.asarray(self.demonstration())
        path = jnp.concatenate([self.tcp0[None], self.tcp0 + jnp.cumsum(demo[:, 1:] * MAX_STEP, axis=0)])
        k = jnp.clip(jnp.round(obs[21] * self.episode_steps).astype(jnp.int32), 0, self.episode_steps - 1)
        return jnp.concatenate([demo[k, :1], jnp.clip((path[k + 1] - obs[14:17]) / MAX_STEP, -1.0, 1.0)])

    def _obs(self, s, phi):
        mid = s["nodes"][NODES // 2]
        proprio = jnp.concatenate([jnp.zeros(14), s["tcp"], mid, (1.0 - s["grip"])[None],
                                   (s["step"] / self.episode_steps)[None]])
        obs = jnp.concatenate([proprio, (s["nodes"] - self.rest).reshape(-1)])
        if self.nan_above is not None:
            obs = jnp.where((phi > self.nan_above) & (s["step"] > 0), jnp.nan, obs)
        return obs

    def _info(self, s, phi):
        return {"phi": phi, "nodes0": self.rest, "tcp": s["tcp"], "nodes": s["nodes"], "opening": 1.0 - s["grip"]}

    def reset(self, rng):
        phi = jax.random.uniform(rng)
        s = {"tcp": self.tcp0, "grip": jnp.zeros(()), "held": jnp.zeros((), bool),
             "anchor": jnp.zeros(3), "nodes": self.rest, "step": jnp.zeros(())}
        zero = jnp.zeros(())
        return State(pipeline_state=s, obs=self._obs(s, phi), reward=zero, done=zero, metrics={},
                     info=self._info(s, phi))

    def step(self, state, action):
        s, phi = state.pipeline_state, state.info["phi"]
        a = jnp.clip(action, -1.0, 1.0)
        tcp = s["tcp"] + a[1:] * MAX_STEP
        grip = (a[0] + 1.0) / 2.0
        near = jnp.linalg.norm(tcp - s["nodes"][NODES // 2]) < 0.03
        grasp = ~s["held"] & near & (grip > 0.5)
        held = s["held"] | grasp
        anchor = jnp.where(grasp, tcp, s["anchor"])
        reach = 0.05 + 0.5 * phi  # stiffer -> more of the cable follows
        weight = jnp.exp(-jnp.abs(self.rest[:, 1] - self.rest[NODES // 2, 1]) / reach)
        nodes = jnp.where(held, self.rest + weight[:, None] * (tcp - anchor), self.rest)
        s = {"tcp": tcp, "grip": grip, "held": held, "anchor": anchor, "nodes": nodes, "step": s["step"] + 1}
        done = (s["step"] >= self.episode_steps).astype(jnp.float32)
        return state.replace(pipeline_state=s, obs=self._obs(s, phi), reward=jnp.zeros(()), done=done,
                             info=self._info(s, phi))
