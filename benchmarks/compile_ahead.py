"""Phase 3's training step compiled ahead (on a host thread while phases 1-2 run, the default)
against compiled after them (`train.py --no-compile-ahead`): one fresh `active.train` each way.

    python benchmarks/compile_ahead.py OUT.jsonl [--impl jax] [--envs 2] [--order ahead,after]
                                       [--compile-cache DIR]

Each way runs in a process of its own (so that neither reuses the other's compiles) on the
same small configuration and `config.SHORT_PROBE`, with 2 evaluation episodes per policy. One
JSON line per way, appended as it ends: the stage seconds `train` records, their sum, and the
process's wall time. What compile-ahead saves is the difference of the sums of cloning,
pretraining and compile: the compile moves into phases 1-2 and lengthens them by what it takes
from their threads. On a 2-core CPU the compile and phases 1-2 share the cores; on a GPU host
phases 1-2 are device work and the host mostly waits.

`--compile-cache DIR` runs every way with JAX's persistent compilation cache in DIR
(`JAX_COMPILATION_CACHE_DIR`), so that `--order after,after` on an empty DIR times a cold and a
warm process, as a resumed run on a lent machine's next call would be.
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

from mjx_dlo.cli import UsageError, _Parser, _positive  # noqa: E402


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
    return {"way": way, "impl": impl, "envs": envs, "compile_cache": os.environ.get("JAX_COMPILATION_CACHE_DIR"),
            "seconds": seconds, "phases_1_2_and_compile": before_loop, "train_wall": wall,
            "eval": summary["eval"]["seconds"], "backend": jax.default_backend()}


def main(argv=None) -> int:
    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out", help="JSON lines, one per way, appended")
    p.add_argument("--impl", default="jax", choices=("jax", "warp"))
    p.add_argument("--envs", type=_positive(int), default=2)
    p.add_argument("--order", default="ahead,after", help="the ways, in the order they run")
    p.add_argument("--compile-cache", metavar="DIR", help="JAX's persistent compilation cache for every way")
    p.add_argument("--way", choices=("ahead", "after"), help=argparse.SUPPRESS)  # one way, in this process
    try:
        args = p.parse_args(argv)
        ways = args.order.split(",")
        if unknown := sorted(set(ways) - {"ahead", "after"}):
            raise UsageError(f"--order: unknown way {unknown[0]!r} (ahead, after)")
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.way:
        print(json.dumps(one(args.way, args.impl, args.envs)))
        return 0
    env = dict(os.environ, **({"JAX_COMPILATION_CACHE_DIR": args.compile_cache} if args.compile_cache else {}))
    for way in ways:
        run = subprocess.run([sys.executable, __file__, args.out, "--impl", args.impl, "--envs", str(args.envs),
                              "--way", way], capture_output=True, text=True, env=env)
        if run.returncode:
            last = (run.stderr.strip().splitlines() or ["no output"])[-1]
            print(f"error: the {way} run failed: {last}", file=sys.stderr)
            return 2
        row = run.stdout.strip().splitlines()[-1]
        with open(args.out, "a") as f:
            f.write(row + "\n")
        print(row, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
