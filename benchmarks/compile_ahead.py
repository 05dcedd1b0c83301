"""Phase 3's training step compiled ahead (on a host thread while phases 1-2 run, the default)
against compiled after them (`train.py --no-compile-ahead`): one fresh `active.train` each way.

    python benchmarks/compile_ahead.py OUT.jsonl [--impl jax] [--envs 2] [--order ahead,after]

Each way runs in a process of its own (so that neither reuses the other's compiles) on the
same small configuration and `config.SHORT_PROBE`, with 2 evaluation episodes per policy. One
JSON line per way, appended as it ends: the stage seconds `train` records, their sum, and the
process's wall time. What compile-ahead saves is the difference of the sums of cloning,
pretraining and compile: the compile moves into phases 1-2 and lengthens them by what it takes
from their threads. On a 2-core CPU the compile and phases 1-2 share the cores; on a GPU host
phases 1-2 are device work and the host mostly waits.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def one(way: str, impl: str, envs: int) -> dict:
    import jax

    from mjx_dlo import active
    from mjx_dlo.config import SHORT_PROBE
    from mjx_dlo.env import ActiveProbe

    env = ActiveProbe(impl=impl, probe=SHORT_PROBE)
    config = active.ActiveConfig(envs=envs, episodes=2 * envs, bc_episodes=envs, bc_steps=20, pretrain_episodes=envs,
                                 pretrain_steps=5, buffer=4 * envs, estimator_batch=envs, estimator_replay=1,
                                 episodes_per_update=2, minibatch=8, checkpoint_every=envs)
    with tempfile.TemporaryDirectory() as out:
        t0 = time.time()
        summary = active.train(os.path.join(out, "run"), config, env=env, quiet=True, devices=jax.devices()[:1],
                               eval_episodes=2, compile_ahead=way == "ahead")
        wall = time.time() - t0
    seconds = summary["seconds"]
    before_loop = sum(seconds.get(k, 0.0) for k in ("behaviour_cloning", "estimator_pretraining", "compile_iteration"))
    return {"way": way, "impl": impl, "envs": envs, "seconds": seconds, "phases_1_2_and_compile": before_loop,
            "train_wall": wall, "eval": summary["eval"]["seconds"], "backend": jax.default_backend()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"))
    p.add_argument("--envs", type=int, default=2)
    p.add_argument("--order", default="ahead,after", help="the ways, in the order they run")
    p.add_argument("--way", choices=("ahead", "after"), help=argparse.SUPPRESS)  # one way, in this process
    args = p.parse_args()
    if args.way:
        print(json.dumps(one(args.way, args.impl, args.envs)))
        return
    for way in args.order.split(","):
        if way not in ("ahead", "after"):
            p.error(f"--order: unknown way {way!r} (ahead, after)")
        run = subprocess.run([sys.executable, __file__, args.out, "--impl", args.impl, "--envs", str(args.envs),
                              "--way", way], capture_output=True, text=True)
        if run.returncode:
            last = (run.stderr.strip().splitlines() or ["no output"])[-1]
            print(f"error: the {way} run failed: {last}", file=sys.stderr)
            sys.exit(2)
        row = run.stdout.strip().splitlines()[-1]
        with open(args.out, "a") as f:
            f.write(row + "\n")
        print(row, flush=True)


if __name__ == "__main__":
    main()
