"""Is phase 3's rollout a scripted episode plus a policy, or does training change the physics'
compiled loop? Compiles, on whatever device jax runs on, one scripted control step
(`Simulator.batched["step"]`, what `python -m mjx_dlo bench` times) and the training rollout
(`Trainer.collect`: 80 control steps with the policy, the expert and the records), saves both
optimised HLO modules and prints their kernel launches per loop (`hlo_launches.py`).

    python benchmarks/rollout_launches.py OUT [--envs 16] [--scene implicit_2ms] [--impl warp]

Equal launches per control step rule out the training step's structure as the cause of the
rollout's extra wall time on a GPU; what is left is the physics' own, data-dependent work under
the policy's actions (solver iterations, contacts). OUT gets scripted.hlo.txt.gz, rollout.hlo.txt.gz
and launches.md.
"""

from __future__ import annotations

import argparse
import gzip
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from mjx_dlo.cli import _Parser, _positive  # noqa: E402
from mjx_dlo.config import SCENES  # noqa: E402
from mjx_dlo.preset import _write  # noqa: E402


def compiled_texts(envs: int, scene: str, impl: str) -> dict[str, str]:
    """{'scripted': HLO of one control step, 'rollout': HLO of one training rollout}, at `envs`."""
    import jax
    import jax.numpy as jnp

    from mjx_dlo import probes
    from mjx_dlo.active import ActiveConfig, Trainer, make_env
    from mjx_dlo.config import E_MAX, E_MIN

    env = make_env(impl, envs, scene)
    sim, plan = env.sim, probes.plan(2, scene=SCENES[scene])
    # Shapes are all that compiling needs: nothing is initialised or run.
    state = jax.eval_shape(sim.batched["init"], jnp.geomspace(E_MIN, E_MAX, envs).astype(jnp.float32), plan["q0"],
                           plan["tcp0"], plan["pinned"])
    scripted = sim.batched["step"].lower(state, jnp.zeros((envs, 4))).compile().as_text()
    # The smallest config of this batch: PPO and the buffer are not part of the rollout.
    config = ActiveConfig(envs=envs, episodes_per_update=envs, minibatch=envs, estimator_batch=envs,
                          buffer=envs, scene=scene)
    trainer = Trainer(env, config)
    learner = trainer.abstract()
    rollout = trainer.collect.lower(learner.agent, learner.normaliser, jax.random.key_data(jax.random.key(1)),
                                    jnp.float32(1.0), jnp.float32(0.0)).compile().as_text()
    return {"scripted": scripted, "rollout": rollout}


def main(argv=None) -> int:
    import hlo_launches

    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="directory for the HLO modules and launches.md")
    p.add_argument("--envs", type=_positive(int), default=16)
    p.add_argument("--scene", choices=tuple(SCENES), default="implicit_2ms")
    p.add_argument("--impl", choices=("jax", "warp"), default="warp")
    args = p.parse_into_out(argv)
    if args is None:
        return 2
    report = [f"# Kernel launches: one scripted control step and one training rollout "
              f"({args.envs} envs, {args.scene}, impl {args.impl})\n"]
    for name, text in compiled_texts(args.envs, args.scene, args.impl).items():
        with gzip.open(os.path.join(args.out, f"{name}.hlo.txt.gz"), "wt") as f:
            f.write(text)
        comps, entry = hlo_launches.computations(text)
        report += [f"\n## {name}\n\n", hlo_launches.table(hlo_launches.loops(comps, entry))]
    text = "".join(report)
    _write(os.path.join(args.out, "launches.md"), text)
    print(text, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
