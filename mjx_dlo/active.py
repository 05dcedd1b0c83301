"""Active perception (paper Sec. II-C): PPO learns how to probe a free cable so that a
trajectory estimator can read its stiffness. Read top to bottom:

  ActiveConfig         every setting, one docstring each;
  Learner              everything that changes during training, one pytree (checkpointed whole);
  Trainer              the compiled pieces: `collect` (roll out a batch of episodes, policy or
                       script), `iteration` (phase 3's whole step: roll out every env for an
                       episode, gate and assign eq. 2's rewards with the current estimator,
                       insert into the replay buffer, update the estimator from it, update PPO),
                       and the phase 1-2 fits. Each is one `jax.jit` over a `shard_map` across
                       all local devices: every device simulates envs / devices episodes,
                       gradients are summed across devices, the parameters stay replicated;
  train                the host loop: phases 1-2 once, then iterations, checkpoints every K
                       episodes, `--resume`, CSV and TensorBoard logs, Fig. 3;
  evaluate             100 fresh episodes, deterministic and sampled policy -> eval.json.

How the paper's schedule maps onto a batch: one iteration rolls out `envs` episodes at once;
its transitions are split into envs / episodes_per_update groups of 32 episodes (2,560
transitions), and each group gets one PPO update of 4 epochs x 40 minibatches of 64
transitions, one after the other. So the number of updates per episode, their size and
their minibatches are the paper's for any number of envs; only the policy that collected a
group is up to envs / 32 updates old (PPO's importance ratio and clipping account for that).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import dataclasses
import functools
import json
import math
import os
import shutil
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax
from brax.training.acme import specs
from brax.training.acme import running_statistics
from brax.training.agents.ppo import losses as ppo_losses
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from models.policy import make_ppo_networks
from models.trajectory import TrajectoryEstimator
from mjx_dlo import data as datasets
from mjx_dlo import ppo, replay, rewards
from mjx_dlo._threads import on_a_thread
from mjx_dlo._xla import classic_jit
from mjx_dlo.config import DEFAULT_SCENE, SCENES, named_scene
from mjx_dlo.supervised import _read_json, _write_json
from mjx_dlo.errors import InputError, RunError
from mjx_dlo.progress import Progress

AXIS = "data"
RUN_SCHEMA = 1
PAPER = {"mae": 0.0192, "rmse": 0.0252, "episodes": 60000}
EVAL_POLICIES = {"deterministic": 0.0, "sampled": 1.0}
"""The evaluation's two policies, by the noise scale of their actions: the policy's mean, and
the policy as it explores in training."""
WINDOW_EPISODES = 1000
"""Episodes in the moving averages of Fig. 3 and of the logs."""


@dataclasses.dataclass(frozen=True)
class ActiveConfig:
    envs: int = 256
    """Episodes simulated at once (over all devices); one iteration is one episode of each."""
    episodes: int = 20000
    """Phase-3 (joint training) episodes; rounded up to whole iterations (paper: 60,000)."""
    seed: int = 0
    """Seeds the initial weights, every rollout's stiffnesses and action noise, minibatches."""
    bc_episodes: int = 50
    """Phase 1: scripted Mode-2 episodes for behaviour cloning (paper: 50)."""
    bc_steps: int = 1000
    """Full-batch Adam steps of behaviour cloning."""
    bc_lr: float = 1e-3
    """Adam step size of behaviour cloning."""
    bc_std: float = 0.2
    """Action noise (std of the pre-tanh Gaussian) that behaviour cloning leaves the policy
    with: the script is deterministic, so cloning fits the mean and sets the exploration."""
    bc_noise: float = 0.3
    """Std of the Gaussian noise added to the expert's actions (action units) while the
    phase-1 demonstrations are recorded; every step is labelled with the expert's noise-free
    action (DART, Laskey et al. 2017). Without it all 50 demonstrations put the arm on one
    path, and the clone, run closed loop, drifts off it for good (measured in the C engine:
    0.39 m off the path by the end)."""
    bc_clip: float = 0.95
    """The script's actions are cloned clipped to +-bc_clip: the gripper's +-1 would drive the
    pre-tanh mean out onto tanh's flat tail, where it drifts without changing the action but
    changes PPO's probability ratios (0.95 still closes the fingers fully on the cable)."""
    pretrain_episodes: int = 200
    """Phase 2: episodes of the cloned policy on which the estimator is pretrained (paper: 200)."""
    pretrain_steps: int = 2000
    """Estimator minibatch steps of phase 2."""
    buffer: int = 20000
    """Replay buffer capacity [episodes] of the estimator (paper: 20,000)."""
    estimator_lr: float = 5e-4
    """Adam step size of the estimator."""
    estimator_batch: int = 256
    """Episodes per estimator minibatch."""
    estimator_replay: float = 64.0
    """Estimator minibatch samples per new episode: each iteration takes
    ceil(envs * estimator_replay / estimator_batch) estimator steps."""
    episodes_per_update: int = 32
    """Episodes per PPO update (paper: an update every 32 episodes)."""
    epochs: int = 4
    """PPO epochs per update (paper: 4)."""
    minibatch: int = 64
    """Transitions per PPO minibatch (paper: batch size 64)."""
    policy_lr: float = 3e-4
    """Adam step size of the policy (paper: 3e-4)."""
    value_lr: float = 1e-3
    """Adam step size of the value function (paper: 1e-3)."""
    gamma: float = 0.99
    """Discount (paper: 0.99)."""
    gae_lambda: float = 0.95
    """GAE lambda (paper: 0.95)."""
    clip: float = 0.2
    """PPO ratio clipping (the paper gives none; the PPO paper's 0.2)."""
    entropy_cost: float = 1e-3
    """Weight of the entropy bonus."""
    value_cost: float = 0.5
    """Weight of the value loss in the summed loss (separate step sizes apply per network)."""
    obs_std_floor: float = 1e-2
    """Smallest std of the policy's observation statistics [the observation's units: m, rad,
    rad/s]. Behaviour cloning fits the statistics on the deterministic script, where the TCP's
    y never moves (std ~1e-5 m); under exploration noise such an input would be blown up by
    1e4 and saturate every action. 1 cm (or 0.01 rad) keeps a normalised input of order one."""
    obs_clip: float = 10.0
    """Normalised observations are clipped to +-obs_clip (a guard against inputs far outside
    the statistics seen so far)."""
    max_grad_norm: float = 0.5
    """Global gradient-norm clip of the PPO and estimator updates."""
    flat_optimiser: bool = False
    """Run each network's gradient clip and Adam on one flat vector of its parameters
    (`optax.flatten`) instead of per parameter array. The arithmetic is the same, up to the
    order of the norm's sums. A PPO minibatch step then launches fewer kernels: on this CPU's
    XLA 323 instead of 458, where a GPU is launch-bound for minibatches of 64 transitions.
    Off until a GPU measures it (README, thirty-eighth session)."""
    checkpoint_every: int = 2048
    """Phase-3 episodes between checkpoints (rounded up to whole iterations): a killed run
    loses at most this many."""
    reward: rewards.RewardConfig = rewards.RewardConfig()
    """Coefficients of eq. (2)."""
    scene: str = DEFAULT_SCENE
    """Which of `config.SCENES` the episodes run in (time step, bending integration, contacts)."""

    def __post_init__(self):
        for name in ("envs", "episodes", "bc_episodes", "bc_steps", "pretrain_episodes", "pretrain_steps", "buffer",
                     "estimator_batch", "episodes_per_update", "epochs", "minibatch", "checkpoint_every"):
            if getattr(self, name) < 1:
                raise InputError(f"{name} must be at least 1")
        if not self.bc_std > 0:
            raise InputError(f"bc_std must be positive (got {self.bc_std})")
        if self.envs % self.episodes_per_update:
            raise InputError(f"--envs {self.envs} is not a multiple of the episodes per PPO update "
                             f"({self.episodes_per_update}); pick a multiple or pass --episodes-per-update")
        if self.buffer < self.envs:
            raise InputError(f"the replay buffer ({self.buffer}) must hold at least one iteration ({self.envs})")
        named_scene(self.scene, InputError)

    @property
    def iterations(self) -> int:
        return math.ceil(self.episodes / self.envs)

    @property
    def updates_per_iteration(self) -> int:
        return self.envs // self.episodes_per_update

    @property
    def estimator_steps(self) -> int:
        return math.ceil(self.envs * self.estimator_replay / self.estimator_batch)

    @property
    def checkpoint_iterations(self) -> int:
        return math.ceil(self.checkpoint_every / self.envs)


@struct.dataclass
class Learner:
    """The whole training state, replicated across devices except the buffer (sharded)."""

    agent: ppo_losses.PPONetworkParams  # policy and value parameters
    agent_opt: optax.OptState
    normaliser: running_statistics.RunningStatisticsState  # the policy's observation statistics
    estimator: dict
    estimator_opt: optax.OptState
    estimator_norm: dict  # per-channel mean, std of the estimator's input (fitted in phase 2)
    buffer: replay.Buffer
    key: jax.Array  # raw uint32 key data, so that orbax stores it
    iteration: jax.Array  # () phase-3 iterations done
    episodes: jax.Array  # () phase-3 episodes done (drives the shaping's annealing)


def trajectory(obs: jax.Array, action: jax.Array) -> jax.Array:
    """The estimator's input (..., T + 1, 97 + 4): each record with the action issued right
    after it; the last record starts no interval (zero action), as in the datasets."""
    pad = jnp.zeros((*action.shape[:-2], 1, action.shape[-1]), action.dtype)
    return jnp.concatenate([obs, jnp.concatenate([action, pad], axis=-2)], axis=-1)


def _weighted(x, w):
    return jax.lax.psum(jnp.sum(w * x), AXIS) / jnp.maximum(jax.lax.psum(jnp.sum(w), AXIS), 1.0)


class Trainer:
    """The compiled pieces of active perception for one environment, config and device mesh."""

    def __init__(self, env, config: ActiveConfig, devices=None):
        devices = list(devices if devices is not None else jax.devices())
        n = len(devices)
        for what, value in (("--envs", config.envs), ("episodes per update", config.episodes_per_update),
                            ("PPO minibatch", config.minibatch), ("estimator batch", config.estimator_batch),
                            ("replay buffer", config.buffer)):
            if value % n:
                raise InputError(f"{what} ({value}) must be a multiple of the {n} devices")
        self.env, self.config, self.devices = env, config, devices
        self.mesh = Mesh(np.array(devices), (AXIS,))
        self.local_envs = config.envs // n
        self.steps = env.episode_steps
        self.network = make_ppo_networks(env.observation_size, env.action_size,
                                         preprocess_observations_fn=functools.partial(
                                             running_statistics.normalize, max_abs_value=config.obs_clip))
        self.estimator_model = TrajectoryEstimator(max_steps=max(81, self.steps + 1))
        flat = optax.flatten if config.flat_optimiser else (lambda t: t)

        def clipped_adam(lr: float, max_norm: float) -> optax.GradientTransformation:
            return flat(optax.chain(optax.clip_by_global_norm(max_norm), optax.adam(lr)))

        self.agent_optimizer = optax.multi_transform(
            {"policy": clipped_adam(config.policy_lr, config.max_grad_norm),
             "value": clipped_adam(config.value_lr, config.max_grad_norm)},
            lambda p: ppo_losses.PPONetworkParams(policy=jax.tree.map(lambda _: "policy", p.policy),
                                                    value=jax.tree.map(lambda _: "value", p.value)))
        self.estimator_optimizer = clipped_adam(config.estimator_lr, 1.0)
        # One compile: run eagerly, Flax's initialisers are ~170 small ones (a 2-core CPU: 16.9 s
        # eagerly, 7.3 s jitted, tracing included; one of 184 leaves differs, by 7e-9, rounding).
        self._init = jax.jit(self._fresh)
        self._rollout_ahead: concurrent.futures.Future | None = None  # `compile_collect`'s

    # -- sharding ----------------------------------------------------------------------------
    def _spec(self, learner: Learner):
        spec = jax.tree.map(lambda _: P(), learner)
        return spec.replace(buffer=jax.tree.map(lambda _: P(AXIS), learner.buffer))

    def _sharded(self, fn, in_specs, out_specs):
        # classic_jit: on a CPU, XLA's classic emitters run MJX's step 9x as fast (mjx_dlo._xla).
        return classic_jit(jax.shard_map(fn, mesh=self.mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False))

    def place(self, learner: Learner) -> Learner:
        shardings = jax.tree.map(lambda s: NamedSharding(self.mesh, s), self._spec(learner))
        return jax.device_put(learner, shardings)

    def abstract(self) -> Learner:
        """Shapes, dtypes and shardings of a Learner, for restoring a checkpoint."""
        template = jax.eval_shape(self.init, jax.random.key(0))
        shardings = jax.tree.map(lambda s: NamedSharding(self.mesh, s), self._spec(template))
        return jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), template, shardings)

    # -- state -------------------------------------------------------------------------------
    def init(self, key: jax.Array) -> Learner:
        """A fresh Learner: networks, optimisers, statistics and an empty buffer."""
        return self._init(key)

    def _fresh(self, key: jax.Array) -> Learner:
        k_policy, k_value, k_est, key = jax.random.split(key, 4)
        agent = ppo_losses.PPONetworkParams(policy=self.network.policy_network.init(k_policy),
                                              value=self.network.value_network.init(k_value))
        dim = self.env.observation_size + self.env.action_size
        estimator = self.estimator_model.init(k_est, jnp.zeros((1, self.steps + 1, dim)))
        n = len(self.devices)
        buffer = replay.empty(self.config.buffer, self.steps + 1, dim, shards=n)
        return Learner(
            agent=agent, agent_opt=self.agent_optimizer.init(agent),
            normaliser=running_statistics.init_state(specs.Array((self.env.observation_size,), jnp.float32)),
            estimator=estimator, estimator_opt=self.estimator_optimizer.init(estimator),
            estimator_norm={"mean": jnp.zeros(dim), "std": jnp.ones(dim)}, buffer=buffer,
            key=jax.random.key_data(key), iteration=jnp.zeros((), jnp.int32), episodes=jnp.zeros((), jnp.int32))

    # -- rollouts (per device) ---------------------------------------------------------------
    def _rollout(self, agent, normaliser, key, noise, scripted):
        """One episode in each of this device's envs. noise scales the policy's Gaussian (0 =
        its mean, the deterministic policy), one scale for all envs or one per env
        (local_envs,); scripted (a 0/1 flag) acts as the demonstrator (the Mode-2 expert with
        `bc_noise`) instead. Every step also records the expert's action ('label'). Returns
        per-episode arrays, batch first, with a validity flag."""
        env, dist = self.env, self.network.parametric_action_distribution
        noise = jnp.broadcast_to(jnp.asarray(noise, jnp.float32), (self.local_envs,))[:, None]
        k_reset, key = jax.random.split(key)
        with jax.named_scope("physics"):
            state = jax.vmap(env.reset)(jax.random.split(k_reset, self.local_envs))
        def control_step(carry, t):
            state, key = carry
            key, k, k_expert = jax.random.split(key, 3)
            with jax.named_scope("policy"):  # the network's forward pass, the expert, the sample
                logits = self.network.policy_network.apply(normaliser, agent.policy, state.obs)
                gaussian = dist.create_dist(logits)
                raw = gaussian.loc + noise * gaussian.scale * jax.random.normal(k, gaussian.loc.shape)
                label = jax.vmap(env.expert)(state.obs)
                noisy = label + self.config.bc_noise * jax.random.normal(k_expert, label.shape)
                raw = jnp.where(scripted, jnp.arctanh(jnp.clip(noisy, -0.999, 0.999)), raw)
                action = dist.postprocess(raw)
                log_prob = dist.log_prob(logits, raw)
            record = {"obs": state.obs, "raw_action": raw, "log_prob": log_prob, "action": action,
                      "label": label, "std": gaussian.scale, **_physics(state)}
            with jax.named_scope("physics"):
                state = jax.vmap(env.step)(state, action)
            return (state, key), record

        (final, _), rec = jax.lax.scan(control_step, (state, key), jnp.arange(self.steps))
        rec = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), rec)  # (envs, T, ...)
        for name, last in {"obs": final.obs, **_physics(final)}.items():  # the 81st record
            rec[name] = jnp.concatenate([rec[name], last[:, None]], axis=1)
        rec["phi"] = state.info["phi"]
        finite = [jnp.all(jnp.isfinite(v.reshape(v.shape[0], -1)), axis=1) for k, v in rec.items() if k != "phi"]
        rec["valid"] = functools.reduce(jnp.logical_and, finite)
        # A failed episode is zeroed here, before anything reads it: no NaN reaches a buffer,
        # a statistic or a gradient; its weight is 0 everywhere.
        return {k: (v if k in ("phi", "valid") else
                    jnp.where(rec["valid"].reshape(-1, *([1] * (v.ndim - 1))), v, 0.0)) for k, v in rec.items()}

    def _estimate(self, learner: Learner, traj: jax.Array) -> jax.Array:
        norm = learner.estimator_norm
        return self.estimator_model.apply(learner.estimator, (traj - norm["mean"]) / norm["std"])

    def _estimator_steps(self, learner: Learner, key, steps: int):
        """`steps` estimator minibatch steps on the replay buffer (MSE on phi); mean loss."""
        batch = self.config.estimator_batch // len(self.devices)

        def loss_fn(params, traj, phi, weight):
            pred = self._estimate(learner.replace(estimator=params), traj)
            total = jnp.maximum(jax.lax.psum(jnp.sum(weight), AXIS), 1.0)
            return jnp.sum(weight * (pred - phi) ** 2) / total

        def body(carry, k):
            params, opt = carry
            with jax.named_scope("replay"):
                traj, phi, weight = replay.sample(learner.buffer, k, batch)
            value, grad = jax.value_and_grad(loss_fn)(params, traj, phi, weight)
            grad = jax.lax.psum(grad, AXIS)
            updates, opt = self.estimator_optimizer.update(grad, opt, params)
            return (optax.apply_updates(params, updates), opt), jax.lax.psum(value, AXIS)

        (params, opt), losses = jax.lax.scan(body, (learner.estimator, learner.estimator_opt),
                                             jax.random.split(key, steps))
        return learner.replace(estimator=params, estimator_opt=opt), jnp.mean(losses)

    def _device_key(self, key):
        return jax.random.fold_in(jax.random.wrap_key_data(key), jax.lax.axis_index(AXIS))

    # -- phase 3: the whole training step ------------------------------------------------------
    # Its parts are methods of their own so that benchmarks/profile_step.py can compile and
    # time each alone (the `parts` stage); `_iteration` is nothing but their composition.
    def _score(self, learner: Learner, ep: dict):
        """Eq. (2) with the current estimator: rewards (E, T) (0 for a failed episode), the
        trajectories (E, T + 1, obs + action) and the step's metrics of the episodes."""
        cfg = self.config
        valid = ep["valid"].astype(jnp.float32)
        traj = trajectory(ep["obs"], ep["action"])
        with jax.named_scope("estimator_inference"):
            phi_pred = self._estimate(learner, traj)
        with jax.named_scope("rewards"):
            reward, parts = rewards.batched_episode_rewards(ep["tcp"], ep["nodes"], ep["opening"], phi_pred,
                                                            ep["phi"], learner.episodes, cfg.reward)
            reward = reward * valid[:, None]
            error = phi_pred - ep["phi"]
            metrics = {"mae": _weighted(jnp.abs(error), valid), "rmse": jnp.sqrt(_weighted(error**2, valid)),
                       "return": _weighted(jnp.sum(reward, axis=1), valid),
                       **{k: _weighted(v, valid) for k, v in parts.items()},
                       "action_std": _weighted(jnp.mean(ep["std"], axis=(1, 2)), valid),
                       "faults": jax.lax.psum(jnp.sum(1.0 - valid), AXIS)}
        return reward, traj, metrics

    def _learn_estimator(self, learner: Learner, traj: jax.Array, ep: dict, key):
        """The new episodes into the replay buffer, then the iteration's estimator steps."""
        with jax.named_scope("replay"):
            learner = learner.replace(buffer=replay.add(learner.buffer, traj, ep["phi"], ep["valid"]))
        with jax.named_scope("estimator_update"):  # its buffer samples are scoped "replay"
            return self._estimator_steps(learner, key, self.config.estimator_steps)

    def _learn_agent(self, learner: Learner, ep: dict, reward: jax.Array, key):
        """PPO: one update per group, under the observation statistics the episodes were
        collected with (so that an update starts at ratio 1); the statistics take in the new
        episodes afterwards. Returns the learner's new agent, its optimiser and statistics."""
        cfg = self.config
        valid = ep["valid"].astype(jnp.float32)
        with jax.named_scope("ppo_update"):  # GAE, losses, optimiser, observation statistics
            normaliser = learner.normaliser
            groups = cfg.updates_per_iteration
            group = lambda x: x.reshape(groups, x.shape[0] // groups, *x.shape[1:])  # noqa: E731
            batch = ppo.Batch(obs=group(ep["obs"]), raw_action=group(ep["raw_action"]), log_prob=group(ep["log_prob"]),
                              reward=group(reward), weight=group(valid))

            def one_update(carry, data):
                agent, opt, key = carry
                key, k = jax.random.split(key)
                agent, opt, m = ppo.update(
                    agent, opt, self.agent_optimizer, self.network, normaliser, ppo.Batch(*data), k,
                    epochs=cfg.epochs, minibatch=cfg.minibatch // len(self.devices), gamma=cfg.gamma,
                    lam=cfg.gae_lambda, clip=cfg.clip, entropy_cost=cfg.entropy_cost, value_cost=cfg.value_cost,
                    axis=AXIS)
                return (agent, opt, key), m

            fields = (batch.obs, batch.raw_action, batch.log_prob, batch.reward, batch.weight)
            (agent, agent_opt, _), ppo_metrics = jax.lax.scan(one_update, (learner.agent, learner.agent_opt, key),
                                                              fields)
            steps_valid = jnp.broadcast_to(valid[:, None], ep["obs"].shape[:2])
            normaliser = running_statistics.update(normaliser, ep["obs"], weights=steps_valid, pmap_axis_name=AXIS,
                                                   std_min_value=cfg.obs_std_floor)
        return learner.replace(agent=agent, agent_opt=agent_opt, normaliser=normaliser), \
            jax.tree.map(jnp.mean, ppo_metrics)

    def _iteration(self, learner: Learner):
        key, next_key = jax.random.split(jax.random.wrap_key_data(learner.key))  # replicated
        k_roll, k_est, k_ppo = jax.random.split(jax.random.fold_in(key, jax.lax.axis_index(AXIS)), 3)
        # Named scopes label the compiled ops by part of the step (benchmarks/profile_step.py
        # reads them back from the HLO's op_name metadata); they change nothing else.
        ep = self._rollout(learner.agent, learner.normaliser, k_roll, 1.0, False)  # physics, policy
        reward, traj, metrics = self._score(learner, ep)
        learner, metrics["estimator_loss"] = self._learn_estimator(learner, traj, ep, k_est)
        learner, ppo_metrics = self._learn_agent(learner, ep, reward, k_ppo)
        metrics.update(ppo_metrics)
        learner = learner.replace(key=jax.random.key_data(next_key), iteration=learner.iteration + 1,
                                  episodes=learner.episodes + self.config.envs)
        return learner, metrics

    @functools.cached_property
    def iteration(self):
        """Learner -> (Learner, metrics): phase 3's compiled step, no host round trip inside."""
        template = jax.eval_shape(self.init, jax.random.key(0))
        spec = self._spec(template)
        return classic_jit(jax.shard_map(self._iteration, mesh=self.mesh, in_specs=(spec,), out_specs=(spec, P()),
                                         check_vma=False), donate_argnums=0)

    @functools.cached_property
    def collect(self):
        """(agent, normaliser, key, noise (envs,), scripted) -> one episode per env, sharded by env."""

        def fn(agent, normaliser, key, noise, scripted):
            return self._rollout(agent, normaliser, self._device_key(key), noise, scripted)

        return self._sharded(fn, (P(), P(), P(), P(AXIS), P()), P(AXIS))

    def compile_iteration(self, learner: Learner) -> concurrent.futures.Future:
        """Lowers `iteration` for `learner` and compiles it on a host thread (XLA compiles with
        the GIL released, so device work goes on meanwhile). Lowered from the live Learner, not
        `abstract()`: its avals carry the weak types that phases 1-2 keep, so the step's outputs
        have them too and the evaluation's rollout (the side batch's, compiled in phase 1) is not
        compiled again."""
        return _compile_on_a_thread(self.iteration.lower(learner))

    def collect_example(self, learner: Learner) -> tuple:
        """Arguments of `collect` like `episodes`' (made on the device), to lower it with."""
        return self._collect_args(learner, jax.random.key(0), np.zeros(self.config.envs, np.float32), False)

    def compile_collect(self, example: tuple) -> None:
        """Lowers `collect` for `example`'s types (`collect_example`'s) and compiles it on a host
        thread; `episodes` then runs that executable, and `collect` itself is never compiled. The
        preset starts it before behaviour cloning: on one H100 behaviour cloning took 52-69 s, of
        which the rollout's run is ~17 s (the evaluation's) and the rest mostly compile, this
        rollout's the likely bulk."""
        self._rollout_ahead = _compile_on_a_thread(self.collect.lower(*example))

    def collect_ready(self):
        """`collect`, or the executable `compile_collect` started, once compiled (waits for it)."""
        return self.collect if self._rollout_ahead is None else self._rollout_ahead.result()

    def _collect_args(self, learner: Learner, key: jax.Array, noise: np.ndarray, scripted: bool) -> tuple:
        return (learner.agent, learner.normaliser, jax.random.key_data(key), jnp.asarray(noise), jnp.asarray(scripted))

    def episodes(self, learner: Learner, key: jax.Array, n: int, noise: float | np.ndarray,
                 scripted: bool = False) -> dict:
        """n episodes on the host (whole batches of envs, the extra ones dropped); `noise` is
        the policy's noise scale for all of them or one per episode (n,)."""
        envs, batches = self.config.envs, math.ceil(n / self.config.envs)
        noise = np.broadcast_to(np.asarray(noise, np.float32), (n,))
        noise = np.concatenate([noise, np.zeros(batches * envs - n, np.float32)])  # the dropped envs'
        collect = self.collect_ready()
        out = []
        for b, k in enumerate(jax.random.split(key, batches)):
            out.append(jax.device_get(collect(*self._collect_args(learner, k, noise[b * envs:(b + 1) * envs],
                                                                  scripted))))
        return {name: np.concatenate([o[name] for o in out])[:n] for name in out[0]}

    # -- phases 1 and 2 ------------------------------------------------------------------------
    def clone(self, learner: Learner, obs: np.ndarray, labels: np.ndarray) -> tuple[Learner, float]:
        """Phase 1: behaviour cloning from demonstrations: observations (E, T + 1, 97) and the
        expert's actions (E, T, 4). The policy's pre-tanh mean is fitted to atanh of the
        actions (clipped to +-bc_clip), its std pulled to `bc_std`; the observation statistics
        start from these episodes."""
        cfg = self.config
        normaliser = running_statistics.update(learner.normaliser, jnp.asarray(obs[:, :-1]).reshape(-1, obs.shape[-1]),
                                               std_min_value=cfg.obs_std_floor)
        x = jnp.asarray(obs[:, :-1]).reshape(-1, obs.shape[-1])
        # Fitted before the tanh: in action units tanh's tails have vanishing gradients, and
        # a mean that overshoots there stays.
        target = jnp.arctanh(jnp.clip(jnp.asarray(labels).reshape(-1, labels.shape[-1]), -cfg.bc_clip, cfg.bc_clip))
        dist = self.network.parametric_action_distribution
        optimizer = optax.adam(cfg.bc_lr)

        def loss_fn(policy):
            gaussian = dist.create_dist(self.network.policy_network.apply(normaliser, policy, x))
            return jnp.mean((gaussian.loc - target) ** 2) + jnp.mean((gaussian.scale - cfg.bc_std) ** 2)

        @jax.jit
        def fit(policy):
            def body(_, carry):
                policy, opt = carry
                grad = jax.grad(loss_fn)(policy)
                updates, opt = optimizer.update(grad, opt, policy)
                return optax.apply_updates(policy, updates), opt

            policy, _ = jax.lax.fori_loop(0, cfg.bc_steps, body, (policy, optimizer.init(policy)))
            return policy, loss_fn(policy)

        policy, final = fit(learner.agent.policy)
        agent = learner.agent.replace(policy=policy)
        return learner.replace(agent=agent, agent_opt=self.agent_optimizer.init(agent), normaliser=normaliser), \
            float(final)

    def pretrain(self, learner: Learner, ep: dict, std_floor: float = 1e-4) -> tuple[Learner, float]:
        """Phase 2: the estimator's input statistics from these episodes, the episodes into the
        replay buffer, then `pretrain_steps` estimator steps on it."""
        traj = np.asarray(trajectory(jnp.asarray(ep["obs"]), jnp.asarray(ep["action"])))
        keep = ep["valid"].astype(bool)
        flat = traj[keep].reshape(-1, traj.shape[-1]).astype(np.float64)
        norm = {"mean": jnp.asarray(flat.mean(0), jnp.float32),
                "std": jnp.asarray(np.maximum(flat.std(0), std_floor), jnp.float32)}
        learner = learner.replace(estimator_norm=norm)
        n = len(self.devices)
        pad = -len(traj) % n  # whole shards: padded with invalid rows
        rows = {"traj": np.concatenate([traj, np.zeros((pad, *traj.shape[1:]), np.float32)]),
                "phi": np.concatenate([ep["phi"], np.zeros(pad, np.float32)]),
                "valid": np.concatenate([keep, np.zeros(pad, bool)])}
        spec = self._spec(learner)
        insert = self._sharded(lambda lr, t, p, v: lr.replace(buffer=replay.add(lr.buffer, t, p, v)),
                               (spec, P(AXIS), P(AXIS), P(AXIS)), spec)
        learner = insert(learner, rows["traj"], rows["phi"], rows["valid"])
        key = jax.random.fold_in(jax.random.wrap_key_data(learner.key), 2)

        def fit(lr, key):
            return self._estimator_steps(lr, self._device_key(key), self.config.pretrain_steps)

        learner, loss = self._sharded(fit, (spec, P()), (spec, P()))(learner, jax.random.key_data(key))
        return learner, float(loss)

    @functools.cached_property
    def _estimate_jit(self):
        return jax.jit(self._estimate)  # one compile per trainer, not one per call

    def predict(self, learner: Learner, ep: dict) -> np.ndarray:
        traj = trajectory(jnp.asarray(ep["obs"]), jnp.asarray(ep["action"]))
        return np.asarray(self._estimate_jit(learner, traj))


def _physics(state) -> dict:
    """What eq. (2) reads from the environment: TCP, tracked nodes, gripper opening."""
    return {"tcp": state.info["tcp"], "nodes": state.info["nodes"], "opening": state.info["opening"]}


# -- the run directory ---------------------------------------------------------------------------
HISTORY_FIELDS = ("iteration", "episodes", "mae", "rmse", "return", "shape", "beta", "gate", "r_est", "idle",
                  "midpoint_displacement", "faults", "estimator_loss", "policy_loss", "value_loss", "entropy",
                  "approx_kl", "clip_fraction", "action_std", "seconds")


def config_spec(config: ActiveConfig) -> dict:
    """The config as run.json keeps it (JSON types): what a resumed run must agree on."""
    spec = dataclasses.asdict(config)
    spec.pop("episodes")  # a resumed run may be extended
    if spec["scene"] == DEFAULT_SCENE:  # the specs of runs made before named scenes stay valid
        del spec["scene"]
    if not spec["flat_optimiser"]:  # nor do those made before it need it
        del spec["flat_optimiser"]
    return json.loads(json.dumps(spec))


def _spec_of(config: ActiveConfig, env, devices: int) -> dict:
    return {"task": "active", "schema": RUN_SCHEMA, "config": config_spec(config),
            "environment": getattr(env, "spec", {}), "devices": devices}


class _Checkpoints:
    """A run's orbax checkpoints, the last two kept.

    `save` returns once orbax has the learner off the device (it copies before returning, so the
    next step may take over the donated buffers) and writes it in the background, beside the next
    iteration: on one H100 each write of the preset's ~0.5 GB (nearly all the replay buffer) took
    2.3-3.1 s (orbax's "Waiting for previous save" warnings, forty-fourth session), time outside
    every stage while each save waited for its own. A kill during a write leaves the checkpoint
    before it (orbax commits by renaming), so a run loses at most the iterations since that one;
    `wait` before reading what was saved or leaving."""

    def __init__(self, run: str):
        import orbax.checkpoint as ocp

        self.manager = ocp.CheckpointManager(os.path.abspath(os.path.join(run, "checkpoints")),
                                             options=ocp.CheckpointManagerOptions(max_to_keep=2))
        self._ocp = ocp

    def latest(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, learner: Learner, extra: dict) -> None:
        ocp = self._ocp
        # orbax writes the JSON in the background too: a copy, since the run goes on changing `extra`.
        self.manager.save(step, args=ocp.args.Composite(learner=ocp.args.StandardSave(learner),
                                                        extra=ocp.args.JsonSave(json.loads(json.dumps(extra)))))

    def wait(self) -> None:
        """Until the last save is on disk."""
        self.manager.wait_until_finished()

    def restore(self, abstract: Learner, step: int | None = None) -> tuple[Learner, dict]:
        ocp = self._ocp
        self.wait()
        step = self.latest() if step is None else step
        out = self.manager.restore(step, args=ocp.args.Composite(learner=ocp.args.StandardRestore(abstract),
                                                                 extra=ocp.args.JsonRestore()))
        return out["learner"], dict(out["extra"])


def _history_rows(path: str, upto: int) -> list[dict]:
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [r for r in csv.DictReader(f) if int(r["iteration"]) <= upto]


def _write_history(path: str, rows: list[dict]) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HISTORY_FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, path)


def make_env(impl: str, envs_per_device: int, scene: str = DEFAULT_SCENE, graph_mode: str | None = None):
    from mjx_dlo.env import ActiveProbe

    return ActiveProbe(impl=impl, nworld=envs_per_device, scene=SCENES[scene], graph_mode=graph_mode)


def whole_groups(episodes: int, per_update: int) -> int:
    """The fewest envs, in whole PPO groups of `per_update`, that hold `episodes`."""
    return per_update * math.ceil(episodes / per_update)


def side_batch(config: ActiveConfig, episodes: int) -> int:
    """The smallest batch of whole PPO groups that holds `episodes`: phases 1-2 and the
    evaluation roll out their few hundred episodes in it, not in a batch of thousands."""
    return min(config.envs, whole_groups(episodes, config.episodes_per_update))


@dataclasses.dataclass
class Prepared:
    """What `train` builds before phase 1 of a fresh run, built ahead of it by `prepare`."""

    trainer: Trainer
    side: Trainer
    """The side batch's (phases 1-2, the evaluation), its rollout compiling."""
    learner: Learner
    """Fresh, placed: what phase 1 starts from."""
    iteration: concurrent.futures.Future
    """Phase 3's step, compiling."""
    seconds: dict[str, float]
    """Host time spent building them: setup, compile_iteration, compile_rollout (lowering)."""


def _batches(config: ActiveConfig, eval_episodes: int) -> tuple[int, int]:
    """The run's batch of envs and its side batch's (phases 1-2 and the evaluation)."""
    return config.envs, side_batch(config, max(config.bc_episodes, config.pretrain_episodes,
                                               len(EVAL_POLICIES) * eval_episodes))


@dataclasses.dataclass
class Built:
    """A fresh run's trainers and placed learner (`build`): the part of `prepare` that runs
    programs on the device."""

    trainer: Trainer
    side: Trainer
    learner: Learner
    collect_example: tuple
    """The side batch's `Trainer.collect_example`."""
    seconds: float
    """Host time spent building them."""


def build(config: ActiveConfig, env=None, impl: str = "auto", devices=None, eval_episodes: int = 100) -> Built:
    """A fresh run's trainers (their environments' Simulators: Warp arrays) and its learner,
    initialised and placed on the devices (programs run there), for `prepare(..., built=)`:
    the preset builds them before its generation's first step, because neither may run beside
    Warp's graph captures (`compare.Beside`), while the rest of `prepare` (tracing and
    compiling, on the host) may."""
    t0 = time.time()
    devices = list(devices if devices is not None else jax.devices())
    trainer, side = _trainers(config, env, impl, devices, eval_episodes)
    side_trainer = side()
    learner = trainer.place(trainer.init(jax.random.key(config.seed)))
    example = side_trainer.collect_example(learner)
    trainer.iteration  # noqa: B018 (its template's key is made on the device)
    jax.block_until_ready((learner, example))  # their programs end here, not beside the steps that follow
    return Built(trainer, side_trainer, learner, example, time.time() - t0)


def _trainers(config: ActiveConfig, env, impl: str, devices: list, eval_episodes: int):
    """The run's Trainer and a function making the side batch's (once, when first asked)."""
    def env_for(n: int):  # a batch of n envs over all devices, each simulating its share
        return env if env is not None else make_env(impl, n // len(devices), config.scene)
    run_envs, side_envs = _batches(config, eval_episodes)
    trainer = Trainer(env_for(run_envs), config, devices)

    @functools.cache
    def side() -> Trainer:
        return Trainer(env_for(side_envs), dataclasses.replace(config, envs=side_envs), devices)

    return trainer, side


def prepare(config: ActiveConfig, env=None, impl: str = "auto", devices=None, eval_episodes: int = 100,
            built: Built | None = None) -> Prepared:
    """A fresh run's trainers and learner, with phase 3's step and the side batch's rollout
    compiling on host threads, for `train(..., prepared=)`: the preset calls it after its
    generation (with `--prepare-during-generation`, on a host thread while the generation's
    physics runs), so that both compiles run beside its CNNs (or its generation) instead of in
    behaviour cloning and after phase 2. `built`: `build`'s (made where no Warp graph is
    being captured); without it, it is built here."""
    built = built if built is not None else build(config, env, impl, devices, eval_episodes)
    trainer, side_trainer, learner = built.trainer, built.side, built.learner
    seconds = {"setup": built.seconds}
    t0 = time.time()
    iteration = trainer.compile_iteration(learner)
    seconds["compile_iteration"] = time.time() - t0
    t0 = time.time()
    side_trainer.compile_collect(built.collect_example)
    seconds["compile_rollout"] = time.time() - t0
    return Prepared(trainer, side_trainer, learner, iteration, seconds)


def has_checkpoint(run: str) -> bool:
    """Whether `run` holds a checkpoint that `train(..., resume=True)` would continue from."""
    directory = os.path.join(run, "checkpoints")
    return os.path.isdir(directory) and any(name.isdigit() for name in os.listdir(directory))


def train(out: str, config: ActiveConfig, env=None, impl: str = "auto", resume: bool = False, overwrite: bool = False,
          quiet: bool = False, time_limit: float | None = None, devices=None, eval_episodes: int = 100,
          eval_seed: int = 12345, compile_ahead: bool = True, prepared: Prepared | None = None) -> dict:
    """Phases 1-3 into the run directory `out`, then (once finished) `evaluate` on
    `eval_episodes` fresh episodes; returns the summary (also metrics.json).

    A run directory that exists needs `resume` (continue from its last checkpoint: the same
    numbers as an uninterrupted run) or `overwrite`. `time_limit` [s] stops cleanly, with a
    checkpoint, before an iteration that would not finish in time (status 'paused'), and before
    an evaluation that would not (phase 1's time standing in for its). `compile_ahead`: a fresh
    run compiles phase 3's step on a host thread while phases 1 and 2 run (False: after them).
    `prepared` (`prepare`'s, for this config and `eval_episodes`) replaces what a fresh run
    builds first; a run that resumes does without it."""
    started = time.time()

    def overruns(seconds: float) -> bool:  # would work of this many seconds end after time_limit?
        return time_limit is not None and time.time() - started + seconds > time_limit

    if prepared is not None:
        if prepared.trainer.config != config:
            raise ValueError("`prepared` was built for another config")
        trainer, devices = prepared.trainer, prepared.trainer.devices
        side = lambda: prepared.side  # noqa: E731
    else:
        devices = list(devices if devices is not None else jax.devices())
        trainer, side = _trainers(config, env, impl, devices, eval_episodes)
    env = trainer.env
    spec = _spec_of(config, env, len(devices))
    run_json = os.path.join(out, "run.json")
    if os.path.exists(out) and os.listdir(out):
        if overwrite:
            shutil.rmtree(out)
        elif not os.path.exists(run_json):
            raise InputError(f"{out} exists and is not an active-perception run; pick another --out")
        elif not resume:
            raise InputError(f"{out} holds a run already: pass --resume to continue it or --overwrite to start over")
        else:
            before = _read_json(run_json)
            if before != json.loads(json.dumps(spec)):
                raise InputError(f"{out} was trained with another setting ({datasets._difference(before, spec)}); "
                                 "use another --out or --overwrite")
    os.makedirs(out, exist_ok=True)
    _write_json(run_json, spec)
    ckpt = _Checkpoints(out)
    try:  # the last save reaches the disk before the run returns or raises
        history_path, evaluation_path = os.path.join(out, "history.csv"), os.path.join(out, "eval.json")
        log = (lambda *a: None) if quiet else (lambda msg: print(msg, flush=True))

        ahead = None  # phase 3's step, compiling on a host thread
        resumed = ckpt.latest() is not None
        if resumed:
            learner, extra = ckpt.restore(trainer.abstract())
            log(f"resumed at iteration {int(learner.iteration)} ({int(learner.episodes)} phase-3 episodes)")
            if prepared is not None:  # its side batch's rollout was compiled for a fresh learner's types
                side = functools.cache(lambda: Trainer(prepared.side.env, prepared.side.config, devices))
        elif prepared is not None:
            learner, ahead = prepared.learner, prepared.iteration
            extra = {"seconds": dict(prepared.seconds), "faults": 0}
        else:
            learner = trainer.place(trainer.init(jax.random.key(config.seed)))
            extra = {"seconds": {}, "faults": 0}
        # The environment, the compiled pieces and the learner, jitted init and all: part of the
        # 12.3 s of the preset's RL stage that no stage held (one H100, forty-fourth session).
        extra["seconds"]["setup"] = extra["seconds"].get("setup", 0.0) + time.time() - started
        if prepared is not None and not resumed:  # what behaviour cloning would otherwise wait for
            t0 = time.time()
            prepared.side.collect_ready()
            extra["seconds"]["compile_rollout"] += time.time() - t0
        if not resumed:
            if compile_ahead and ahead is None:  # traced here, compiled beside phases 1-2's device work
                t0 = time.time()
                ahead = trainer.compile_iteration(learner)
                extra["seconds"]["compile_iteration"] = time.time() - t0  # the wait for the rest is added below
            t0 = time.time()
            k_bc, k_pre = jax.random.split(jax.random.fold_in(jax.random.key(config.seed), 1))
            demo = side().episodes(learner, k_bc, config.bc_episodes, 0.0, scripted=True)
            rolled = time.time() - t0  # with the rollout's compile, unless prepared
            ok = demo["valid"].astype(bool)
            learner, bc_loss = trainer.clone(learner, demo["obs"][ok], demo["label"][ok])
            learner = trainer.place(learner)
            extra["seconds"]["behaviour_cloning"] = time.time() - t0
            extra["behaviour_cloning"] = {"loss": bc_loss, "rollout_seconds": rolled,
                                          "fit_seconds": extra["seconds"]["behaviour_cloning"] - rolled}
            log(f"phase 1: behaviour cloning on {int(demo['valid'].sum())} demonstrations, loss {bc_loss:.5f}")
            t0 = time.time()
            pre = side().episodes(learner, k_pre, config.pretrain_episodes, 1.0)
            rolled = time.time() - t0
            learner, est_loss = trainer.pretrain(learner, pre)
            pred = trainer.predict(learner, pre)
            extra["seconds"]["estimator_pretraining"] = time.time() - t0
            extra["pretrain"] = {"loss": est_loss, "train_mae": float(np.mean(np.abs(pred - pre["phi"])[pre["valid"]])),
                                 "rollout_seconds": rolled, "fit_seconds": extra["seconds"]["estimator_pretraining"] - rolled}
            extra["faults"] = int((~demo["valid"].astype(bool)).sum() + (~pre["valid"].astype(bool)).sum())
            log(f"phase 2: estimator pretrained on {int(pre['valid'].sum())} episodes, loss {est_loss:.5f}")
            ckpt.save(0, learner, extra)

        start_iteration = int(learner.iteration)
        if start_iteration < config.iterations:  # an earlier, shorter run's evaluation no longer scores this one
            for path in (evaluation_path, episodes_path(evaluation_path)):
                with contextlib.suppress(FileNotFoundError):
                    os.remove(path)
        rows = _history_rows(history_path, start_iteration)
        _write_history(history_path, rows)
        from tensorboardX import SummaryWriter

        board = SummaryWriter(os.path.join(out, "tensorboard"), purge_step=start_iteration + 1)
        bar = Progress(config.iterations, "iterations", label="phase 3 ", done=start_iteration, quiet=quiet)
        status, last = "finished", None
        window = max(1, round(WINDOW_EPISODES / config.envs))
        phase3 = extra["seconds"].get("joint_training", 0.0)
        if int(learner.iteration) < config.iterations:
            t0 = time.time()  # compiled before the loop, so that iteration times are run times
            step = ahead.result() if ahead is not None else trainer.iteration.lower(learner).compile()
            extra["seconds"]["compile_iteration"] = extra["seconds"].get("compile_iteration", 0.0) + time.time() - t0
            log(f"phase 3: training step compiled in {time.time() - t0:.1f} s")
        while int(learner.iteration) < config.iterations:
            if last is not None and overruns(last):
                status = "paused"
                break
            t0 = time.time()
            learner, metrics = step(learner)
            metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
            last = time.time() - t0
            phase3 += last
            i = int(learner.iteration)
            row = {"iteration": i, "episodes": int(learner.episodes), "seconds": round(last, 4), **metrics}
            rows.append(row)
            extra["faults"] = int(extra["faults"] + metrics["faults"])
            for k, v in metrics.items():
                board.add_scalar(f"active/{k}", v, i)
            recent = rows[-window:]  # Fig. 3's moving averages, as they stand
            board.add_scalar("active/mae_moving", float(np.mean([float(r["mae"]) for r in recent])), i)
            board.add_scalar("active/rmse_moving", float(np.sqrt(np.mean([float(r["rmse"]) ** 2 for r in recent]))), i)
            bar.update(i, f"MAE {metrics['mae']:.4f} gate {metrics['gate']:.2f}")
            if i % config.checkpoint_iterations == 0 or i == config.iterations:
                _write_history(history_path, rows)
                extra["seconds"]["joint_training"] = phase3
                ckpt.save(i, learner, extra)
        bar.close()
        board.close()
        if status == "paused":  # a finished run's last save goes on being written beside the evaluation
            ckpt.wait()
            if not rows or int(rows[-1]["iteration"]) != ckpt.latest():
                extra["seconds"]["joint_training"] = phase3
                ckpt.save(int(learner.iteration), learner, extra)
        _write_history(history_path, rows)
        # The evaluation is a side-batch rollout like phase 1's, compile and all: phase 1's time stands
        # in for it, so that a run inside a lent machine's call is not killed in it (the next
        # invocation, finding every iteration done, evaluates).
        if status == "finished" and eval_episodes and overruns(extra["seconds"].get("behaviour_cloning", 0.0)):
            status = "paused"
        summary = summarise(out, config, env, extra, status)
        if status == "finished" and eval_episodes:
            t0 = time.time()
            summary["eval"] = _evaluate(side(), learner, eval_episodes, eval_seed, evaluation_path)
            summary["eval"]["seconds"] = time.time() - t0
            _write_json(os.path.join(out, "metrics.json"), summary)
            for name in ("deterministic", "sampled"):
                log(f"eval, {name} policy: MAE {summary['eval'][name]['eval_mae']:.4f}, "
                    f"RMSE {summary['eval'][name]['eval_rmse']:.4f} on {summary['eval'][name]['n']} episodes")
        log(f"{status}: {summary['episodes']} phase-3 episodes; MAE {summary['moving_mae']:.4f}, "
            f"RMSE {summary['moving_rmse']:.4f} (moving averages over the last {summary['window']} episodes)")
        return summary
    finally:
        ckpt.wait()


def _compile_on_a_thread(lowered) -> concurrent.futures.Future:
    """`lowered.compile()` on a host thread of its own: XLA compiles with the GIL released, so
    the caller's thread meanwhile dispatches device work (phases 1-2) and waits on it."""
    return on_a_thread(lowered.compile, "compile")


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over up to `window` values (shorter at the start)."""
    c = np.cumsum(np.concatenate([[0.0], x]))
    i = np.arange(1, len(x) + 1)
    return (c[i] - c[np.maximum(i - window, 0)]) / np.minimum(i, window)


def summarise(out: str, config: ActiveConfig, env, extra: dict, status: str,
              window_episodes: int = WINDOW_EPISODES) -> dict:
    with open(os.path.join(out, "history.csv")) as f:
        rows = list(csv.DictReader(f))
    window = min(max(1, round(window_episodes / config.envs)), max(len(rows), 1))
    summary = {"status": status, "episodes": int(rows[-1]["episodes"]) if rows else 0, "iterations": len(rows),
               "envs": config.envs, "window": window * config.envs, "seconds": extra["seconds"],
               "faults": extra["faults"], "behaviour_cloning": extra.get("behaviour_cloning"),
               "pretrain": extra.get("pretrain"), "paper": PAPER}
    if rows:
        mae = np.array([float(r["mae"]) for r in rows])
        rmse = np.array([float(r["rmse"]) for r in rows])
        summary["moving_mae"] = float(moving_average(mae, window)[-1])
        summary["moving_rmse"] = float(np.sqrt(moving_average(rmse**2, window)[-1]))
        steady = [float(r["seconds"]) for r in rows[1:]] or [float(rows[0]["seconds"])]
        per_iteration = float(np.median(steady))
        summary["episodes_per_s"] = config.envs / per_iteration
        summary["env_steps_per_s"] = config.envs * env.episode_steps / per_iteration
        summary["physics_steps_per_s"] = summary["env_steps_per_s"] * getattr(env, "substeps", 1)
        total = sum(extra["seconds"].values())
        summary["episodes_per_s_end_to_end"] = summary["episodes"] / total if total else None
        from mjx_dlo.figures import training_curves

        training_curves(rows, window, os.path.join(out, "fig3.png"), PAPER)
    else:
        summary["moving_mae"] = summary["moving_rmse"] = float("nan")
    _write_json(os.path.join(out, "metrics.json"), summary)
    return summary


# -- evaluation ----------------------------------------------------------------------------------
def load(run: str, impl: str = "auto", env=None, devices=None, envs: int | None = None) -> tuple[Trainer, Learner]:
    """The run's trainer and last checkpoint; `envs` overrides the batch of rollouts (the
    parameters' shapes do not depend on it)."""
    run_json = os.path.join(run, "run.json")
    if not os.path.exists(run_json):
        raise InputError(f"{run} is not an active-perception run (no run.json)")
    spec = _read_json(run_json)
    if spec.get("task") != "active":
        raise InputError(f"{run} is not an active-perception run")
    raw = dict(spec["config"])
    raw["reward"] = rewards.RewardConfig(**raw["reward"])
    if envs is not None:
        raw["envs"] = envs
    config = ActiveConfig(episodes=1, **raw)
    devices = list(devices if devices is not None else jax.devices())
    trained_on = int(spec.get("devices", 1))
    if len(devices) < trained_on:
        raise InputError(f"{run} was trained on {trained_on} devices and its checkpoint (the replay buffer's "
                         f"shards) needs as many; this process has {len(devices)}")
    devices = devices[:trained_on]
    env = env if env is not None else make_env(impl, config.envs // len(devices), config.scene)
    trainer = Trainer(env, config, devices)
    ckpt = _Checkpoints(run)
    if ckpt.latest() is None:
        raise RunError(f"{run} has no checkpoint yet")
    learner, _ = ckpt.restore(trainer.abstract())
    return trainer, learner


def evaluate(run: str, episodes: int = 100, seed: int = 12345, impl: str = "auto", env=None, devices=None,
             out: str | None = None) -> dict:
    """Fresh episodes (stiffnesses from `seed`, unseen in training) under the deterministic
    policy (its mean action) and the sampled one; MAE and RMSE on phi -> RUN/eval.json."""
    spec = _read_json(os.path.join(run, "run.json")) if os.path.exists(os.path.join(run, "run.json")) else None
    envs = None
    if spec and spec.get("task") == "active":
        per_update, buffer = spec["config"]["episodes_per_update"], spec["config"]["buffer"]
        envs = min(whole_groups(len(EVAL_POLICIES) * episodes, per_update), buffer // per_update * per_update)
    trainer, learner = load(run, impl, env, devices, envs=envs)
    return _evaluate(trainer, learner, episodes, seed, out or os.path.join(run, "eval.json"))


def episodes_path(evaluation: str) -> str:
    """Where the evaluation written to `evaluation` keeps its per-episode arrays."""
    return os.path.splitext(evaluation)[0] + "_episodes.npz"


def _evaluate(trainer: Trainer, learner: Learner, episodes: int, seed: int, path: str) -> dict:
    """`episodes` fresh episodes per policy of EVAL_POLICIES, all in one rollout: a batch of a
    few hundred envs takes about the time of the episode's sequential physics steps whatever
    its size, so one rollout of both policies' episodes takes about half the time of one each."""
    out = {"episodes": episodes, "seed": seed, "checkpoint_iteration": int(learner.iteration),
           "phase3_episodes": int(learner.episodes), "paper": PAPER}
    noise = np.repeat(np.array(list(EVAL_POLICIES.values()), np.float32), episodes)
    both = trainer.episodes(learner, jax.random.key(seed), len(noise), noise)
    predicted = trainer.predict(learner, both)
    per_episode = {}
    for i, name in enumerate(EVAL_POLICIES):
        ep = {k: v[i * episodes:(i + 1) * episodes] for k, v in both.items()}
        pred = predicted[i * episodes:(i + 1) * episodes]
        ok = ep["valid"].astype(bool)
        err = pred[ok] - ep["phi"][ok]
        out[name] = {"eval_mae": float(np.mean(np.abs(err))), "eval_rmse": float(np.sqrt(np.mean(err**2))),
                     "n": int(ok.sum()), "faults": int((~ok).sum()),
                     "gate_mean": float(np.mean(_gates(ep, trainer.config)[ok]))}
        per_episode[name] = {"phi": ep["phi"], "phi_pred": pred, "valid": ok, "action": ep["action"]}
    _write_json(path, out)
    np.savez(episodes_path(path),
             **{f"{n}_{k}": v for n, d in per_episode.items() for k, v in d.items()})
    return out


def _gates(ep: dict, config: ActiveConfig) -> np.ndarray:
    disp = rewards.midpoint_displacement(jnp.asarray(ep["nodes"]))
    return np.asarray(rewards.gate(disp, config.reward.gate_low, config.reward.gate_high))


def native_rollout(trainer: Trainer, learner: Learner | None, stiffness: float, sim=None, noise: float = 0.0,
                   key: jax.Array | None = None, expert_noise: float | None = None) -> dict[str, np.ndarray]:
    """One episode of the learned policy in MuJoCo's C engine (`mjx_dlo.native`), closed loop:
    each 97-D observation is read from the C simulation, the policy (its mean, plus `noise`
    times its std) acts on it. A check of a policy outside the engine it was trained in, and a
    way to run it without MJX. With `expert_noise` the environment's expert acts instead, with
    that noise (phase 1's demonstrations). Returns obs (T + 1, 97), action and label (the
    expert's action) (T, 4) in [-1, 1], tcp (T + 1, 3), nodes (T + 1, 25, 3), opening (T + 1,)."""
    from mjx_dlo import probes
    from mjx_dlo.env import physical_action
    from mjx_dlo.native import NativeSimulator
    from mjx_dlo.sim import STATE_LAYOUT

    network, env = trainer.network, trainer.env
    sim = sim if sim is not None else NativeSimulator(scene=env.sim.scene)
    start = probes.plan(2, sim.cable, sim.scene, sim.probe)

    @jax.jit
    def act(obs, k):
        label = env.expert(obs)
        if expert_noise is not None:
            return jnp.clip(label + expert_noise * jax.random.normal(k, label.shape), -0.999, 0.999), label
        gaussian = network.parametric_action_distribution.create_dist(
            network.policy_network.apply(learner.normaliser, learner.agent.policy, obs))
        return jnp.tanh(gaussian.loc + noise * gaussian.scale * jax.random.normal(k, gaussian.loc.shape)), label

    key = key if key is not None else jax.random.key(0)
    data, ctl = sim.reset(stiffness, start["q0"], start["tcp0"], False)
    rec = {"obs": [], "action": [], "label": [], "tcp": [], "nodes": [], "opening": []}
    for k in range(trainer.steps + 1):
        features, state = sim.record(data, ctl, k)
        rec["obs"].append(np.concatenate([state, features]).astype(np.float32))
        rec["tcp"].append(data.site_xpos[sim.index.tcp_site].copy())
        rec["nodes"].append(sim.vertices(data)[sim.cable.tracked_vertices].copy())
        rec["opening"].append(float(state[STATE_LAYOUT["opening"]]))
        if k < trainer.steps:
            action, label = act(jnp.asarray(rec["obs"][-1]), jax.random.fold_in(key, k))
            rec["action"].append(np.asarray(action))
            rec["label"].append(np.asarray(label))
            sim.control_step(data, ctl, stiffness, np.asarray(physical_action(action)))
    return {name: np.stack(v) for name, v in rec.items()}


def render_videos(episodes_path: str, count: int, out_dir: str, fps: int = 10) -> list[str]:
    """The first `count` deterministic evaluation episodes that `evaluate` saved (its
    *_episodes.npz), replayed from their actions in MuJoCo's C engine, as mp4 files."""
    from mjx_dlo import probes
    from mjx_dlo.config import stiffness_from_phi
    from mjx_dlo.env import physical_action
    from mjx_dlo.render import replay_frames, write_video

    episodes = np.load(episodes_path)
    start = probes.plan(2)  # the environment starts where Mode 2 does
    os.makedirs(out_dir, exist_ok=True)
    paths = []
    for k in range(min(count, len(episodes["deterministic_phi"]))):
        phi = float(episodes["deterministic_phi"][k])
        act = np.asarray(jax.vmap(physical_action)(jnp.asarray(episodes["deterministic_action"][k])))
        act = np.concatenate([act, np.concatenate([act[-1:, :1], np.zeros((1, 3))], axis=1)])  # the 81st record
        frames = replay_frames(float(stiffness_from_phi(phi)), act, start["q0"], start["tcp0"], False)
        path = os.path.join(out_dir, f"episode-{k:03d}-phi{phi:.3f}.mp4")
        tmp = path + ".tmp.mp4"
        write_video(frames, tmp, fps)
        os.replace(tmp, path)
        paths.append(path)
    return paths
