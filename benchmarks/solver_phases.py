"""Where in an episode the constraint solver works (issue 5): MuJoCo's C engine steps the
scripted episodes of every mode at E = 1e4 / 1e5 / 1e6 and records, per physics step, the
Newton iterations, line-search evaluations, constraint rows (nefc) and contacts; summarised
per simulated second of the 8 s episode.

    python benchmarks/solver_phases.py OUT_DIR [--modes 1,2,3] [--stiffness 1e4,1e5,1e6]

Why: a batched GPU solver (MuJoCo Warp, MJX) runs its iteration loop until the slowest world
of the batch has converged, so its cost per step follows the batch's worst world, and a
throughput benchmark over one part of the episode measures that part's solver work only.
"max over episodes" below is that worst world within this small batch (9 episodes; a batch
of thousands has a worse one). OUT_DIR/steps.npz holds the raw per-step arrays,
OUT_DIR/summary.json and OUT_DIR/table.md the table.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mjx_dlo import timestep  # noqa: E402
from mjx_dlo.timestep import SOLVER_FIELDS as FIELDS  # noqa: E402


def summarise(steps: np.ndarray, steps_per_second: int, limit: int) -> list[dict]:
    """steps (episodes, physics steps, FIELDS) -> one row per simulated second."""
    episodes, n, _ = steps.shape
    per_s = steps[:, : n - n % steps_per_second].reshape(episodes, -1, steps_per_second, len(FIELDS))
    rows = []
    for s in range(per_s.shape[1]):
        block = per_s[:, s]
        it, ls, nefc = block[..., 0], block[..., 1], block[..., 2]
        rows.append({"second": s, "iterations_mean": float(it.mean()), "iterations_max_over_episodes": float(it.max(0).mean()),
                     "steps_with_an_episode_at_limit": float((it.max(0) >= limit).mean()),
                     "line_search_mean": float(ls.mean()), "line_search_max_over_episodes": float(ls.max(0).mean()),
                     "nefc_mean": float(nefc.mean()), "nefc_max": int(nefc.max())})
    return rows


def table(rows: list[dict], whole: dict) -> str:
    lines = ["| simulated second | Newton iterations, mean | max over episodes (mean over steps) | steps with an "
             "episode at the limit | line-search evaluations, mean | max over episodes | constraint rows, mean / max |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in [*rows, whole]:
        lines.append(f"| {r['second']} | {r['iterations_mean']:.2f} | {r['iterations_max_over_episodes']:.2f} | "
                     f"{100 * r['steps_with_an_episode_at_limit']:.1f} % | {r['line_search_mean']:.1f} | "
                     f"{r['line_search_max_over_episodes']:.1f} | {r['nefc_mean']:.0f} / {r['nefc_max']} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    from mjx_dlo.cli import UsageError, _list, _mode, _Parser, _stiffness
    from mjx_dlo.config import SCENE

    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("--modes", type=_list(_mode), default=(1, 2, 3))
    p.add_argument("--stiffness", type=_list(_stiffness), default=(1e4, 1e5, 1e6))
    try:
        args = p.parse_args(argv)
        os.makedirs(args.out, exist_ok=True)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"error: {args.out} is not a writable directory ({e.strerror or e})", file=sys.stderr)
        return 2
    runs = {}
    for mode in args.modes:
        for e in args.stiffness:
            one = runs[f"mode{mode}_E{e:g}"] = timestep.episode(mode, e, SCENE)["solver_steps"]
            print(f"mode {mode}, E {e:g}: mean iterations {one[:, 0].mean():.2f}", flush=True)
    steps = np.stack(list(runs.values()))
    np.savez_compressed(os.path.join(args.out, "steps.npz"), fields=np.asarray(FIELDS), **runs)
    rows = summarise(steps, int(round(1.0 / SCENE.timestep)), SCENE.iterations)
    whole = summarise(steps, steps.shape[1], SCENE.iterations)[0] | {"second": "whole episode"}
    with open(os.path.join(args.out, "summary.json"), "w") as f:
        json.dump({"episodes": list(runs), "per_second": rows, "whole": whole,
                   "iteration_limit": SCENE.iterations, "timestep": SCENE.timestep}, f, indent=1)
    text = table(rows, whole)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
