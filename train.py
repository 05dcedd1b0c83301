"""Training entry point.

    python train.py --task modes --data DIR --out RUN      one 1D CNN on one mode's dataset
    python train.py --task compare-modes --episodes N --out RUN [--sizes 250,500,...]
                    [--modes 1,2,3,designed:DIR]           the paper's Sec. III-A, one command
                                                           (and a probe of design-probe beside)
    python train.py --envs 256 [--episodes N --out RUN --seed S --impl warp]
                                                           active perception (PPO, Sec. II-C):
                                                           behaviour cloning, estimator
                                                           pretraining, joint training
    python train.py --envs 256 --out RUN --resume          continue RUN from its last checkpoint
    python train.py --preset paper [--out RUN --scene NAME --time-limit S]
                                                           the paper's whole pipeline: three modes x
                                                           10,000 episodes, three CNNs, 60,000 RL
                                                           episodes; run again to continue

Bad input gets one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import sys

import mjx_dlo
from mjx_dlo.cli import SCENE_HELP, UsageError, _list, _Parser, _positive, mode_or_designed
from mjx_dlo.config import DEFAULT_SCENE, MODES, SCENES
from mjx_dlo.errors import InputError, report
from mjx_dlo.preset import PRESETS


def _sizes(text: str) -> tuple[int, ...]:
    try:
        sizes = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"--sizes {text!r} is not a comma-separated list of integers") from None
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"--sizes {text!r} needs positive integers")
    return tuple(sorted(set(sizes)))


def _drop(text: str) -> float:
    """An argparse type: a factor in (0, 1] for the step size."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 0.0 < value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a factor in (0, 1]")
    return value


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python train.py", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", choices=("modes", "compare-modes", "active"), default="active")
    p.add_argument("--preset", choices=tuple(PRESETS),
                   help="a whole pipeline (paper: Sec. III-A and III-B at the paper's scale) into --out")
    p.add_argument("--out", help="run directory to write (active: default runs/active)")
    p.add_argument("--data", help="dataset directory (--task modes)")
    p.add_argument("--episodes", type=_positive(int),
                   help="episodes per mode (compare-modes); phase-3 training episodes (active, default 20000)")
    p.add_argument("--modes", type=_list(mode_or_designed), default=MODES,
                   help="compare-modes: probing modes, e.g. 1,2,3,designed:DIR (a design-probe result)")
    p.add_argument("--sizes", type=_sizes, default=(), help="training-set sizes for learning curves, e.g. 250,500,1000")
    p.add_argument("--data-root", help="where compare-modes keeps or finds its datasets (default RUN/data)")
    p.add_argument("--data-seed", type=int, default=0, help="seed of the generated datasets")
    p.add_argument("--envs", type=_positive(int),
                   help="parallel simulated episodes (default 256; compare-modes: per mode, MJX simulating the modes' "
                        "batches as one); preset: RL's batch (default the preset's own)")
    p.add_argument("--generation-envs", type=_positive(int),
                   help="preset: parallel scripted episodes of each mode per generation batch (default the preset's own)")
    p.add_argument("--impl", choices=("auto", "jax", "warp", "native"), default="auto", help="physics for generation")
    p.add_argument("--scene", choices=tuple(SCENES), default=DEFAULT_SCENE, help=SCENE_HELP)
    # The supervised options default to TrainConfig's own values (one place for each).
    p.add_argument("--epochs", type=_positive(int), help="most epochs (default TrainConfig.epochs; paper: 400)")
    p.add_argument("--patience", type=_positive(int),
                   help="early-stopping patience (default TrainConfig.patience; paper: 40)")
    p.add_argument("--batch-size", type=_positive(int), help="minibatch size (default TrainConfig.batch_size)")
    p.add_argument("--lr", type=_positive(float), help="Adam step size at the start (default TrainConfig.lr)")
    p.add_argument("--lr-drop", type=_drop,
                   help="multiply the step by this after every --lr-patience epochs without a lower "
                        "validation loss (1: a constant step; default TrainConfig.lr_drop)")
    p.add_argument("--lr-patience", type=_positive(int),
                   help="epochs before each --lr-drop (default TrainConfig.lr_patience)")
    p.add_argument("--seed", type=int, default=0, help="split, initial weights and minibatch order")
    p.add_argument("--resume", action="store_true", help="active: continue the run in --out from its last checkpoint")
    p.add_argument("--checkpoint-every", type=_positive(int), default=2048,
                   help="active: phase-3 episodes between checkpoints")
    p.add_argument("--episodes-per-update", type=_positive(int), default=32,
                   help="active: episodes per PPO update (paper: 32); --envs must be a multiple")
    p.add_argument("--bc-std", type=_positive(float),
                   help="active, preset: the exploration std (pre-tanh) behaviour cloning leaves the policy with "
                        "(default: ActiveConfig.bc_std); a narrower one makes training's physics cheaper "
                        "(README, rollout_iterations)")
    p.add_argument("--flat-optimiser", action="store_const", const=True,
                   help="active, preset: each network's gradient clip and Adam on one flat vector of its "
                        "parameters (ActiveConfig.flat_optimiser; fewer kernel launches per PPO step)")
    p.add_argument("--no-compile-ahead", dest="compile_ahead", action="store_false",
                   help="active, preset: compile the training step after behaviour cloning and pretraining, "
                        "not on a host thread while they run")
    order = p.add_mutually_exclusive_group()
    order.add_argument("--prepare-during-generation", dest="prepare_during_generation", action="store_true",
                       default=None,
                       help="preset: build the RL stage before the generation's first step and start its "
                            "compiles on a host thread while the generation's physics runs (not yet run to its "
                            "end on a GPU: README), not after the generation, beside the CNNs")
    order.add_argument("--prepare-after-generation", dest="prepare_during_generation", action="store_false",
                       default=None,
                       help="preset: the default order, the RL stage built after the generation and compiled "
                            "beside the CNNs")
    p.add_argument("--time-limit", type=_positive(float),
                   help="active, preset: stop with a checkpoint before an iteration that would end after this "
                        "many seconds (the preset's, from the process start)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing run of another config")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    return p


def _given(args, *names: str) -> dict:
    """The named options the command line set; an unset one (None) leaves the config's own default."""
    return {k: v for k in names if (v := getattr(args, k)) is not None}


def _supervised_config(args):
    from mjx_dlo.supervised import TrainConfig

    return TrainConfig(seed=args.seed,
                       **_given(args, "epochs", "patience", "batch_size", "lr", "lr_drop", "lr_patience"))


def _active_config(args, episodes: int):
    if args.impl == "native":
        raise UsageError("--impl native (MuJoCo's C engine) cannot run inside the compiled training step; "
                         "use auto, jax or warp")
    from mjx_dlo.active import ActiveConfig

    return ActiveConfig(envs=args.envs or 256, episodes=episodes, seed=args.seed,
                        checkpoint_every=args.checkpoint_every, episodes_per_update=args.episodes_per_update,
                        scene=args.scene, **_given(args, "bc_std", "flat_optimiser"))


def _active(args) -> dict:
    from mjx_dlo.active import train

    config = _active_config(args, args.episodes or 20000)
    return train(args.out or "runs/active", config, impl=args.impl, resume=args.resume, overwrite=args.overwrite,
                 quiet=args.quiet, time_limit=args.time_limit, compile_ahead=args.compile_ahead)


def _preset(args) -> dict:
    from mjx_dlo.preset import run_paper

    preset = PRESETS[args.preset]
    if args.episodes or args.task != "active" or args.data or args.sizes:
        raise UsageError(f"--preset {preset.name} fixes the tasks and episode counts: "
                         "drop --task, --episodes, --data and --sizes")
    if args.overwrite:
        raise UsageError("--preset continues its run; to start over, remove or change --out")
    # Two batches: RL's (`--envs`) and generation's, whose best size is a mode's episodes in one
    # batch, not RL's (stages.json records the preset as run).
    preset = dataclasses.replace(preset, envs=args.envs or preset.envs,
                                 generation_envs=args.generation_envs or preset.generation_envs)
    args.envs = preset.envs
    return run_paper(args.out or f"runs/{preset.name}", preset, _supervised_config(args),
                     _active_config(args, preset.active_episodes), impl=args.impl, time_limit=args.time_limit,
                     quiet=args.quiet, data_root=args.data_root, compile_ahead=args.compile_ahead,
                     started=mjx_dlo.STARTED, prepare_during_generation=bool(args.prepare_during_generation))


def main(argv: list[str] | None = None) -> int:
    try:
        args = parser().parse_args(argv)
        if args.generation_envs and not args.preset:
            raise UsageError("--generation-envs is the preset's generation batch; elsewhere --envs is the batch")
        if args.prepare_during_generation is not None and not args.preset:
            flag = "during" if args.prepare_during_generation else "after"
            raise UsageError(f"--prepare-{flag}-generation orders the preset's stages; it needs --preset")
        if args.preset:
            result = _preset(args)
        elif args.task == "active":
            result = _active(args)
        elif not args.out:
            raise UsageError("--out RUN is required")
        elif args.task == "modes":
            if args.scene != DEFAULT_SCENE:
                raise UsageError("--task modes trains on --data, whose episodes carry their scene: drop --scene")
            if not args.data:
                raise UsageError("--task modes needs --data DIR (a dataset of `python -m mjx_dlo generate`)")
            from mjx_dlo.supervised import train_run

            result = train_run(args.data, args.out, _supervised_config(args), overwrite=args.overwrite, quiet=args.quiet)
        else:
            if not args.episodes:
                raise UsageError("--task compare-modes needs --episodes N")
            from mjx_dlo.compare import compare_modes

            result = compare_modes(args.out, args.episodes, _supervised_config(args), impl=args.impl, envs=args.envs or 256,
                                   data_root=args.data_root, data_seed=args.data_seed, sizes=args.sizes,
                                   quiet=args.quiet, overwrite=args.overwrite, modes=args.modes, scene=args.scene)
    except (UsageError, InputError, RuntimeError) as e:  # report() re-raises other RuntimeErrors
        return report(e)
    print(json.dumps(result))
    return 0


def exit_now(code: int) -> None:
    """Ends the process without Python's teardown. A process that held the GPU spent ~8 s between
    its last write and its exit (the paper preset, one H100, forty-fourth session: JAX's, Warp's
    and CUDA's teardown); by now every file is closed and every checkpoint written (a run waits for
    its last), so the teardown has nothing left to finish."""
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    exit_now(main())
