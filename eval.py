"""Evaluation entry point: `python eval.py RUN [--data DIR] [--split S] [--per-episode]`.

An active-perception RUN (`train.py --envs N`) is evaluated on fresh episodes instead:
`python eval.py RUN [--episodes 100] [--seed S] [--impl I]` rolls out the deterministic
(mean-action) and the sampled policy and writes eval_mae / eval_rmse for each to eval.json.

RUN is a `train.py --task modes` run (or a compare-modes run: each mode's estimator on its
own data). Prints and writes MAE / RMSE on phi; by default on the test split of the data the
run was trained on, or on all of another dataset given with --data. `--per-episode` adds
phi and E [Pa], true and estimated, for every episode (printed, and a CSV beside the JSON).
`python eval.py RUN --report [--also RUN2 ...] [--out-dir DIR] [--no-frames]` writes report.md
and report.html (our numbers beside the paper's, Fig. 2, Fig. 3, frame strips, environment and
wall time per stage) for a modes, compare-modes, active or preset run, and prints its tables.

`python eval.py RUN --tracks FILE [--mode M] [--noise-mm S] [--bootstrap B]` estimates E of a
real cable from recorded node tracks (schema: mjx_dlo/tracks.py and the README).

Bad input gets one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from mjx_dlo.cli import UsageError, _Parser, _positive
from mjx_dlo.errors import InputError, report


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python eval.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", help="run directory of train.py")
    p.add_argument("--data", help="dataset directory (default: the run's own)")
    p.add_argument("--split", choices=("test", "val", "train", "all"),
                   help="episodes to evaluate (default: test for the run's own data, all for other data)")
    p.add_argument("--per-episode", action="store_true", help="phi and E per episode")
    p.add_argument("--out", help="JSON to write (default RUN/eval.json)")
    p.add_argument("--episodes", type=_positive(int), default=100, help="active runs: fresh episodes per policy")
    p.add_argument("--seed", type=int, default=12345, help="active runs: seed of the evaluation episodes; --tracks: of the noise replicas")
    p.add_argument("--impl", choices=("auto", "jax", "warp"), default="auto", help="active runs: physics")
    p.add_argument("--video", type=_positive(int), metavar="K",
                   help="active runs: render the first K deterministic episodes (replayed in MuJoCo's C engine) "
                        "to RUN/videos/*.mp4; needs OpenGL (MUJOCO_GL=egl) and imageio[ffmpeg]")
    p.add_argument("--report", action="store_true", help="write RUN/report.md and report.html and print its tables")
    p.add_argument("--also", action="append", default=[], metavar="RUN2",
                   help="--report: another run to include (e.g. an active run beside a modes run); repeatable")
    p.add_argument("--out-dir", help="--report: where to write it (default RUN)")
    p.add_argument("--no-frames", action="store_true", help="--report: skip the rendered frame strips")
    p.add_argument("--tracks", metavar="FILE", help="recorded node tracks (.npz or .csv): print E with an uncertainty")
    p.add_argument("--mode", type=int, choices=(1, 2, 3), help="--tracks: the mode the recording probed with")
    p.add_argument("--noise-mm", type=float, help="--tracks: tracking noise std [mm] (default: estimated)")
    p.add_argument("--bootstrap", type=_positive(int), default=64, help="--tracks: noise replicas")
    return p


def _report(args) -> int:
    from mjx_dlo import report

    result = report.report([args.run, *args.also], args.out_dir, frames=not args.no_frames)
    print(report.tables(result["markdown"]), end="")
    for path in result["paths"]:
        if path.endswith((".md", ".html")):
            print(path)
    return 0


def _tracks(args) -> int:
    from mjx_dlo import tracks

    if args.noise_mm is not None and not (args.noise_mm >= 0 and args.noise_mm < float("inf")):
        raise UsageError(f"--noise-mm {args.noise_mm} must be a non-negative number")
    noise = None if args.noise_mm is None else args.noise_mm * 1e-3
    result = tracks.estimate(args.run, args.tracks, args.mode, noise, args.bootstrap, args.seed)
    print(tracks.describe(result))
    if args.out:
        from mjx_dlo.data import _atomic_json

        _atomic_json(args.out, result)
    return 0


def evaluate_modes_run(run: str, data_dir: str | None, split: str | None, per_episode: bool) -> dict:
    import numpy as np

    from mjx_dlo import data as datasets
    from mjx_dlo import supervised
    from mjx_dlo.config import stiffness_from_phi

    loaded = supervised.load_run(run)
    spec = loaded["spec"]
    own = data_dir is None or os.path.abspath(data_dir) == spec["data"]
    dataset = datasets.load(spec["data"] if own else data_dir, spec["episodes"] if own else None)
    if own and dataset.meta["identity"] != spec["data_identity"]:
        raise InputError(f"the dataset at {spec['data']} changed since {run} was trained on it")
    split = split or ("test" if own else "all")
    if split == "all":
        index = np.arange(len(dataset))
    else:
        if not own:
            raise InputError("--split other than all needs the run's own dataset (its split is seeded by the run)")
        index = datasets.split(len(dataset), spec["train"]["seed"])[split]
    subset = dataset.take(index)
    pred = supervised.predict(loaded["model"], loaded["variables"], loaded["norm"], subset.features)
    scores = supervised.errors_of(pred, subset.phi)
    result = {"run": run, "data": os.path.abspath(data_dir or spec["data"]), "split": split,
              "trained_mode": spec["mode"], "data_mode": dataset.meta["mode"],
              "mae": scores["mae"], "rmse": scores["rmse"], "n": scores["n"]}
    if per_episode:
        result["episodes"] = [
            {"episode": int(e), "phi": float(p), "phi_pred": float(q), "stiffness": float(s),
             "stiffness_pred": float(stiffness_from_phi(float(q)))}
            for e, p, q, s in zip(subset.episode, subset.phi, pred, subset.stiffness, strict=True)]
    return result


def _evaluate_active(args) -> int:
    if args.data or args.split or args.per_episode:
        raise UsageError("--data, --split and --per-episode apply to mode runs; an active run rolls out fresh episodes")
    out = args.out or os.path.join(args.run, "eval.json")
    if not os.path.isdir(os.path.dirname(os.path.abspath(out))):
        raise UsageError(f"output directory of {out} does not exist")
    if args.video:
        if args.video > args.episodes:
            raise UsageError(f"--video {args.video} asks for more episodes than --episodes {args.episodes}")
        try:
            import imageio.v2  # noqa: F401
        except ImportError:
            raise UsageError("--video needs imageio with ffmpeg: pip install 'imageio[ffmpeg]'") from None
    from mjx_dlo import active

    result = active.evaluate(args.run, episodes=args.episodes, seed=args.seed, impl=args.impl, out=out)
    for name in ("deterministic", "sampled"):
        r = result[name]
        print(f"{name} policy, {r['n']} episodes ({r['faults']} failed): MAE {r['eval_mae']:.5f}  "
              f"RMSE {r['eval_rmse']:.5f}  (paper: MAE {active.PAPER['mae']}, RMSE {active.PAPER['rmse']})")
    if args.video:
        for path in active.render_videos(active.episodes_path(out), args.video, os.path.join(args.run, "videos")):
            print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    try:
        args = parser().parse_args(argv)
        if not os.path.isdir(args.run):
            raise UsageError(f"{args.run} is not a run directory")
        if args.report and args.tracks:
            raise UsageError("--report and --tracks are separate commands")
        if not args.report and (args.also or args.out_dir or args.no_frames):
            raise UsageError("--also, --out-dir and --no-frames apply to --report")
        if args.report:
            return _report(args)
        if args.tracks:
            if args.out and not os.path.isdir(os.path.dirname(os.path.abspath(args.out))):
                raise UsageError(f"output directory of {args.out} does not exist")
            return _tracks(args)
        spec_path = os.path.join(args.run, "run.json")
        task = None
        if os.path.exists(spec_path):
            try:
                with open(spec_path) as f:
                    task = json.load(f).get("task")
            except (OSError, json.JSONDecodeError, AttributeError):
                raise UsageError(f"{spec_path} is not a run description") from None
        if task == "active":
            return _evaluate_active(args)
        if task == "compare-modes":
            if args.data:
                raise UsageError("--data applies to one mode's run: give RUN/modeN")
            runs = sorted(d for d in os.listdir(args.run) if d.startswith("mode"))
            results = {d: evaluate_modes_run(os.path.join(args.run, d), None, args.split, args.per_episode)
                       for d in runs}
        else:
            results = {"": evaluate_modes_run(args.run, args.data, args.split, args.per_episode)}
        out = args.out or os.path.join(args.run, "eval.json")
        if not os.path.isdir(os.path.dirname(os.path.abspath(out))):
            raise UsageError(f"output directory of {out} does not exist")
    except (UsageError, InputError, RuntimeError) as e:  # report() re-raises other RuntimeErrors
        return report(e)
    for name, r in results.items():
        label = f"{name}: " if name else ""
        print(f"{label}{r['split']} split of {r['data']} (mode {r['data_mode']}, n={r['n']}): "
              f"MAE {r['mae']:.5f}  RMSE {r['rmse']:.5f}")
        if args.per_episode:
            print(f"{'episode':>8} {'phi':>8} {'phi_pred':>8} {'E [Pa]':>11} {'E_pred [Pa]':>11}")
            for e in r["episodes"]:
                print(f"{e['episode']:>8} {e['phi']:8.4f} {e['phi_pred']:8.4f} {e['stiffness']:11.4g} "
                      f"{e['stiffness_pred']:11.4g}")
    from mjx_dlo.data import _atomic_json

    _atomic_json(out, results if len(results) > 1 else results[""])
    if args.per_episode:
        import csv

        csv_path = os.path.splitext(out)[0] + "_episodes.csv"
        with open(csv_path + ".tmp", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["run", "episode", "phi", "phi_pred", "stiffness_pa", "stiffness_pred_pa"])
            for name, r in results.items():
                for e in r["episodes"]:
                    w.writerow([name, e["episode"], e["phi"], e["phi_pred"], e["stiffness"], e["stiffness_pred"]])
        os.replace(csv_path + ".tmp", csv_path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
