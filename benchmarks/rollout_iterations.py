"""How many constraint-solver iterations the slowest world of a batch needs, per physics step,
under the scripted probes and under the actors of active training (issue 5, item 3).

    python benchmarks/rollout_iterations.py OUT [--envs 16] [--seconds 4] [--scene implicit_2ms]
                                               [--impl warp] [--actors mode1,...,policy] [--seed 0]
                                               [--tolerance 1e-6] [--bc-std 0.2]

Why: a batched solver (MuJoCo Warp, MJX) runs its Newton loop until the batch's slowest world
has converged, so a physics step costs what its worst world needs, not the mean. The training
rollout ran 1.27x slower than scripted episodes of the same physics steps on one H200 (README)
while compiling to the same kernels (`rollout_launches.py`); this measures the data-dependent
rest: every world's Newton iterations at every physics step (`Simulator.step_recorded`).

Actors (each `--envs` episodes from the same key, `--seconds` of the 8 s probe):
  mode1..mode3  the scripted probes as `python -m mjx_dlo bench` runs them: one script for the
                whole batch, stiffness spread log-uniformly over [E_MIN, E_MAX];
  expert        the active environment's Mode-2 feedback expert, a stiffness per env;
  demonstrator  the expert with behaviour cloning's action noise (`ActiveConfig.bc_noise`), as
                the training rollout acts when asked for demonstrations: what phase 1 clones;
  policy        a freshly initialised policy sampling with its full noise, as the training
                step's parts were timed (`profile_step.py --stages parts`);
  clone         the policy behaviour cloning aims at (`Trainer.clone`: mean arctanh of the
                expert's label clipped to +-bc_clip, pre-tanh std bc_std), sampled as the
                rollout samples: what phase 3 starts from, without training one;
  gripper_noise, tcp_noise  the demonstrator's noise (the same draws) on the gripper command
                alone or on the TCP displacement alone: which of the two makes the solver work.
OUT gets iterations.npz (actor -> (envs, control steps, physics steps) iterations), summary.json
and table.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mjx_dlo.cli import _atomic_write, _Parser, _positive  # noqa: E402
from mjx_dlo.data import _atomic_json  # noqa: E402
from mjx_dlo.preset import _write  # noqa: E402
from mjx_dlo.config import SCENES  # noqa: E402

ACTORS = ("mode1", "mode2", "mode3", "expert", "demonstrator", "policy", "clone", "gripper_noise", "tcp_noise")


def _actors(text: str) -> list[str]:
    names = [a for a in text.split(",") if a]
    unknown = [a for a in names if a not in ACTORS]
    if unknown or not names:
        raise argparse.ArgumentTypeError(f"unknown actor {', '.join(unknown) or '(none)'}: choose from "
                                         f"{', '.join(ACTORS)}")
    return names


def measure(envs: int, seconds: float, scene: str, impl: str, actors: list[str], seed: int = 0,
            tolerance: float | None = None, bc_std: float | None = None, log=print) -> dict[str, np.ndarray]:
    """actor -> Newton iterations (envs, control steps, physics steps) of every world, in the
    named scene with its solver tolerance replaced by `tolerance` if given, the clone's pre-tanh
    std by `bc_std` (default `ActiveConfig.bc_std`)."""
    import jax
    import jax.numpy as jnp

    from mjx_dlo import probes
    from mjx_dlo.active import ActiveConfig, Trainer
    from mjx_dlo.config import E_MAX, E_MIN
    from mjx_dlo.env import ActiveProbe, physical_action

    settings = SCENES[scene] if tolerance is None else dataclasses.replace(SCENES[scene], tolerance=tolerance)
    env = ActiveProbe(impl=impl, nworld=envs, scene=settings)
    sim = env.sim
    steps = max(1, int(round(seconds * sim.scene.control_hz)))
    iterations = lambda data: data._impl.solver_niter  # noqa: E731  MJX's Data, either implementation

    @jax.jit
    @jax.vmap
    def scripted_step(state, action):
        return sim.step_recorded(state, action, iterations)

    @jax.jit
    @jax.vmap
    def env_step(state, action):  # the environment's step, with the records
        sim_state, rec = sim.step_recorded(state.pipeline_state, physical_action(action), iterations)
        return state.replace(pipeline_state=sim_state, obs=env.observation(sim_state)), rec

    config = ActiveConfig(envs=envs, episodes_per_update=envs, minibatch=envs, estimator_batch=envs, buffer=envs,
                          scene=scene)
    if bc_std is not None:
        config = dataclasses.replace(config, bc_std=bc_std)
    trainer = Trainer(env, config)
    dist = trainer.network.parametric_action_distribution
    key = jax.random.key(seed)
    k_learner, k_reset, k_act = jax.random.split(key, 3)
    learner = trainer.init(k_learner)

    @functools.partial(jax.jit, static_argnums=0)
    def act(name, obs, k):
        """Actor `name`'s actions (envs, 4) in [-1, 1] (an env actor of ACTORS; each compiles its own)."""
        label = jax.vmap(env.expert)(obs)
        if name == "expert":
            return label
        if name == "policy":
            gaussian = dist.create_dist(trainer.network.policy_network.apply(learner.normaliser, learner.agent.policy,
                                                                             obs))
            return dist.postprocess(gaussian.loc + gaussian.scale * jax.random.normal(k, gaussian.loc.shape))
        if name == "clone":
            loc = jnp.arctanh(jnp.clip(label, -config.bc_clip, config.bc_clip))
            return dist.postprocess(loc + config.bc_std * jax.random.normal(k, label.shape))
        noise = config.bc_noise * jax.random.normal(k, label.shape)
        gripper = jnp.arange(label.shape[-1]) == 0
        noise = {"demonstrator": noise, "gripper_noise": jnp.where(gripper, noise, 0.0),
                 "tcp_noise": jnp.where(gripper, 0.0, noise)}[name]
        # as the rollout's demonstrations: tanh(arctanh(clip(label + noise))), the clip alone
        return jnp.clip(label + noise, -0.999, 0.999)

    env_reset = jax.jit(jax.vmap(env.reset))  # once for all the env actors: it compiles a physics step

    out = {}
    for name in actors:
        t0 = time.perf_counter()
        records = []
        if name.startswith("mode"):
            plan = probes.plan(int(name[4:]), scene=sim.scene)
            stiffness = jnp.geomspace(E_MIN, E_MAX, envs).astype(jnp.float32)
            state = sim.batched["init"](stiffness, plan["q0"], plan["tcp0"], plan["pinned"])
            # `Simulator.reset` through the step compiled already (reset's own would compile another)
            state = sim.batched["mark_rest"](scripted_step(state, jnp.zeros((envs, 4)))[0])
            actions = np.asarray(plan["actions"])
            for k in range(steps):
                state, rec = scripted_step(state, jnp.broadcast_to(actions[k], (envs, 4)))
                records.append(np.asarray(rec))
        else:
            state = env_reset(jax.random.split(k_reset, envs))
            k = k_act
            for _ in range(steps):
                k, k_step = jax.random.split(k)
                state, rec = env_step(state, act(name, state.obs, k_step))
                records.append(np.asarray(rec))
        out[name] = np.stack(records, axis=1).astype(np.int16)
        log(f"{name}: {time.perf_counter() - t0:.0f} s")
    return out


def summarise(its: np.ndarray, limit: int, control_hz: float) -> dict:
    """One actor's iterations (envs, control steps, physics steps) -> the summary row."""
    batch = its.max(axis=0)  # (control steps, physics steps): what the batched loop runs
    per_s = int(round(control_hz))
    seconds = [float(batch[s:s + per_s].mean()) for s in range(0, batch.shape[0], per_s)]
    return {"world_mean": float(its.mean()), "batch_max_mean": float(batch.mean()),
            "batch_over_world_mean": float(batch.mean() / its.mean()),
            "world_steps_at_limit": float((its >= limit).mean()), "batch_steps_at_limit": float((batch >= limit).mean()),
            "batch_max_by_second": seconds}


def table(rows: dict[str, dict], envs: int, scene: str, impl: str, limit: int) -> str:
    lines = [f"# Newton iterations per physics step: every world and the batch's slowest ({envs} envs, {scene}, "
             f"impl {impl}, limit {limit})", "",
             "| actor | world mean | batch max, mean over steps | batch max / world mean | world steps at the limit "
             "| batch steps at the limit | batch max by simulated second |", "|---|---:|---:|---:|---:|---:|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['world_mean']:.2f} | {r['batch_max_mean']:.2f} | {r['batch_over_world_mean']:.2f} "
                     f"| {100 * r['world_steps_at_limit']:.2f} % | {100 * r['batch_steps_at_limit']:.1f} % | "
                     + " / ".join(f"{x:.2f}" for x in r["batch_max_by_second"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="directory for iterations.npz, summary.json and table.md")
    p.add_argument("--envs", type=_positive(int), default=16)
    p.add_argument("--seconds", type=_positive(float), default=4.0, help="simulated seconds of each episode")
    p.add_argument("--scene", choices=tuple(SCENES), default="implicit_2ms")
    p.add_argument("--impl", choices=("jax", "warp"), default="warp")
    p.add_argument("--actors", type=_actors, default=list(ACTORS), help=f"comma-separated, of {', '.join(ACTORS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tolerance", type=_positive(float), default=None, help="solver tolerance (default: the scene's)")
    p.add_argument("--bc-std", type=_positive(float), default=None,
                   help="the clone actor's pre-tanh std (default: ActiveConfig.bc_std): how exploration's width "
                        "drives the solver")
    args = p.parse_into_out(argv)
    if args is None:
        return 2
    scene = SCENES[args.scene]
    its = measure(args.envs, args.seconds, args.scene, args.impl, args.actors, args.seed, args.tolerance, args.bc_std)
    rows = {name: summarise(x, scene.iterations, scene.control_hz) for name, x in its.items()}
    meta = {"envs": args.envs, "seconds": args.seconds, "scene": args.scene, "impl": args.impl, "seed": args.seed,
            "limit": scene.iterations, "tolerance": args.tolerance or scene.tolerance, "bc_std": args.bc_std}
    label = args.scene if args.tolerance is None else f"{args.scene}, tolerance {args.tolerance:g}"
    if args.bc_std is not None:
        label += f", clone std {args.bc_std:g}"
    text = table(rows, args.envs, label, args.impl, scene.iterations)
    # each file whole or not at all: a killed run leaves no table that looks finished
    _atomic_write(os.path.join(args.out, "iterations.npz"), lambda tmp: np.savez_compressed(tmp, **its))
    _atomic_json(os.path.join(args.out, "summary.json"), {**meta, "actors": rows})
    _write(os.path.join(args.out, "table.md"), text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
