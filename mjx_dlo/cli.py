"""`python -m mjx_dlo COMMAND`: simulate, export-scene, generate, bench, identifiability, identify,
robustness, design-probe.

Bad input gets one line on stderr and exit status 2, and leaves no output file behind.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import tempfile
import time

import numpy as np

from mjx_dlo.config import (DEFAULT_SCENE, E_MAX, E_MIN, GRAPH_MODES, MODES, PROBE, SCENE, SCENES, Scene,
                            phi_from_stiffness)
from mjx_dlo.errors import InputError, report
from mjx_dlo._warp_newton import FACTORIZATIONS
from mjx_dlo.rod import INTEGRATIONS as BENDING
from mjx_dlo.rod import SOLVERS
from mjx_dlo.scene import OPTIONS


class UsageError(Exception):
    """Bad input: reported as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse prints usage and exits; we want one line
        raise UsageError(message)

    def parse_into_out(self, argv=None) -> argparse.Namespace | None:
        """The arguments, with the directory `args.out` made; on bad input one `error:` line on
        stderr and None (the caller exits with status 2)."""
        try:
            args = self.parse_args(argv)
            os.makedirs(args.out, exist_ok=True)
        except (UsageError, OSError) as e:  # an OSError names the directory it could not make
            print(f"error: {e}", file=sys.stderr)
            return None
        return args


def _mode(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value not in MODES:
        raise argparse.ArgumentTypeError(f"unknown mode {text!r}: choose one of {', '.join(map(str, MODES))}")
    return value


def mode_or_designed(text: str):
    """An argparse type: a mode number 1-3, or designed:DIR (the probe of a finished
    `design-probe` run in DIR, as a `probes.Mode`)."""
    if text.startswith("designed:"):
        from mjx_dlo import design

        try:
            return design.load(text.removeprefix("designed:"))
        except InputError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    try:
        return _mode(text)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"unknown mode {text!r}: choose one of "
                                         f"{', '.join(map(str, MODES))} or designed:DIR") from None


def _stiffness(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"stiffness {text!r} is not a number") from None
    if not math.isfinite(value) or not E_MIN <= value <= E_MAX:
        raise argparse.ArgumentTypeError(f"stiffness {text} Pa is outside [{E_MIN:g}, {E_MAX:g}] Pa")
    return value


def _positive(kind: type):
    """An argparse type: a finite number of `kind` greater than zero."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"{text!r} is not a positive {kind.__name__}")
        return value

    return parse


def _output(path: str, suffix: str) -> str:
    parent = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(parent):
        raise UsageError(f"output directory {parent} does not exist")
    if not path.endswith(suffix):
        raise UsageError(f"output {path} should end in {suffix}")
    return path


def _atomic_write(path: str, write) -> None:
    """Writes through a temporary file in the same directory, renamed into place at the end."""
    parent = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(dir=parent, prefix=".tmp-", suffix=os.path.splitext(path)[1])
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


SCENE_HELP = ("the physics of every episode: explicit_1ms (the scene of everything by default) or implicit_2ms "
              "(half the steps; positions within 1 mm, derivatives in E rougher: README); implicit_2ms_warp is "
              "implicit_2ms with its banded solve in one Warp kernel, implicit_2ms_warp_fused with its whole "
              "bending force in one (both for GPUs), implicit_2ms_warp_fused_tol1e-4 that with solver tolerance "
              "1e-4 (MuJoCo Warp only), implicit_2.08ms_warp_fused_tol1e-4 that with 48 steps a control "
              "interval for 50 (within 1 mm too; MuJoCo Warp only; the scene of the preset's measured GPU "
              "run: README)")
"""`--scene`'s help wherever a command runs episodes in a named scene (generate, train.py)."""


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m mjx_dlo", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="one scripted episode to an npz file")
    sim.add_argument("--mode", type=_mode, required=True, help="probing mode 1, 2 or 3")
    sim.add_argument("--stiffness", type=_stiffness, required=True, help="bending Young's modulus E [Pa]")
    sim.add_argument("--seed", type=int, default=0, help="jax.random seed of the tracking noise")
    sim.add_argument("--noise-mm", type=float, default=0.0,
                     help="Gaussian noise added to the recorded node positions [mm] (0: none)")
    sim.add_argument("--impl", choices=("native", "auto", "jax", "warp"), default="native",
                     help="native: MuJoCo's C engine (fast for one episode); jax/warp/auto: MJX")
    sim.add_argument("--out", required=True, help="output .npz")
    sim.add_argument("--video", help="also render an .mp4 (needs an OpenGL backend, e.g. MUJOCO_GL=egl)")

    exp = sub.add_parser("export-scene", help="the scene as a self-contained MJCF file")
    exp.add_argument("--mode", type=_mode, required=True)
    exp.add_argument("--stiffness", type=_stiffness, required=True)
    exp.add_argument("--out", required=True, help="output .xml")

    gen = sub.add_parser("generate", help="a dataset of scripted episodes of one mode (sharded npz + meta.json)")
    gen.add_argument("--mode", type=mode_or_designed, required=True,
                     help="probing mode 1, 2 or 3, or designed:DIR (a design-probe result)")
    gen.add_argument("--episodes", type=_positive(int), required=True, help="valid episodes to store")
    gen.add_argument("--seed", type=int, default=0, help="root of the per-episode jax.random keys")
    gen.add_argument("--out", required=True, help="dataset directory (created; an existing one is continued)")
    gen.add_argument("--envs", type=_positive(int), default=256, help="episodes simulated in parallel (a shard each)")
    gen.add_argument("--impl", choices=("auto", "jax", "warp", "native"), default="auto",
                     help="auto: warp on a GPU, else native (C MuJoCo, one episode at a time: on a CPU "
                          "faster than MJX)")
    gen.add_argument("--scene", choices=tuple(SCENES), default=DEFAULT_SCENE, help=SCENE_HELP)
    gen.add_argument("--max-slip-mm", type=_positive(float), default=5.0,
                     help="an episode whose grasped point slips more than this [mm] is rejected")
    gen.add_argument("--overwrite", action="store_true", help="delete an existing dataset in --out first")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")

    bench = sub.add_parser("bench", help="throughput benchmark (not a test): one JSON line per configuration")
    bench.add_argument("--envs", type=_list(_positive(int)), default=(64,),
                       help="parallel environments, e.g. 1024,4096,16384")
    bench.add_argument("--impl", type=_list(_choice(("auto", "jax", "warp"))), default=("auto",),
                       help="MJX implementations, e.g. jax,warp")
    bench.add_argument("--scene", choices=tuple(SCENES), default=DEFAULT_SCENE,
                       help="the scene whose settings the options below change (their defaults: its own); "
                            "--training runs in it")
    bench.add_argument("--bending", type=_list(_choice(BENDING)),
                       help="bending integration, e.g. explicit,implicit")
    bench.add_argument("--bending-solver", type=_list(_choice(SOLVERS)),
                       help="implicit bending: how its banded system is eliminated, e.g. thomas,cyclic_reduction "
                            "(the same solution but for rounding; a different number of kernel launches; "
                            "warp_fused computes the whole force in one Warp kernel)")
    bench.add_argument("--timestep", type=_list(_timestep),
                       help="physics steps [ms], each dividing the 100 ms control interval, e.g. 1,2")
    bench.add_argument("--jacobian", type=_list(_choice(OPTIONS["jacobian"])), default=(SCENE.jacobian,),
                       help="constraint Jacobian layout, e.g. sparse,dense (the same physics but for rounding; "
                            "MuJoCo Warp 3.17 refuses dense for this scene's 156 dofs)")
    bench.add_argument("--tolerance", type=_list(_positive(float)), default=(SCENE.tolerance,),
                       help="constraint solver tolerance, e.g. 1e-6,1e-4 (whether MuJoCo Warp's float32 solver "
                            "reaches the scene's 1e-6 sooner or later decides how many iterations a batch runs)")
    bench.add_argument("--factorization", type=_list(_choice(FACTORIZATIONS)), default=(FACTORIZATIONS[0],),
                       help="warp: the Newton Hessian's factorization, e.g. structured,dense (the rod's band and "
                            "the arm's arrow only, or MuJoCo Warp's dense one: the same solution but for rounding)")
    bench.add_argument("--finger-solref", type=_list(_positive(float)),
                       help="the finger pads' contact time constant [ms], e.g. 2,8 (the accurate implicit 2 ms "
                            "setting needs 8: MuJoCo clamps a time constant below two steps)")
    bench.add_argument("--seconds", type=_positive(float), default=PROBE.duration,
                       help="simulated seconds per environment to time (after one warm-up step); default the "
                            "whole episode: the solver's work differs by phase (benchmarks/solver_phases.py)")
    bench.add_argument("--mode", type=_mode, default=2)
    bench.add_argument("--graph-mode", choices=GRAPH_MODES,
                       help="warp: how Warp runs MuJoCo Warp's step (default MJX's: warp on a GPU); the same "
                            "physics, other memory and launch costs (one per process: captured graphs stay)")
    bench.add_argument("--njmax", type=_positive(int),
                       help="MuJoCo Warp's constraint rows per world (default: the simulator's bound)")
    bench.add_argument("--training", action="store_true",
                       help="instead: active-perception training episodes/s end to end (a short run per --envs)")
    bench.add_argument("--iterations", type=_positive(int), default=2, help="--training: phase-3 iterations")
    bench.add_argument("--bc-std", type=_list(_positive(float)),
                       help="--training: the policy's exploration std after cloning, e.g. 0.2,0.05 (default "
                            "ActiveConfig.bc_std): the training rollout's solver work grows with it")
    bench.add_argument("--out", help="also append the JSON lines to this file")

    ident = sub.add_parser("identifiability",
                           help="sensitivity of the trajectories to phi, Fisher information and Cramer-Rao bounds")
    ident.add_argument("--modes", type=_list(_mode), default=MODES, help="probing modes, e.g. 1,2,3")
    ident.add_argument("--out", required=True, help="output directory (created; cached episodes in it are reused)")
    ident.add_argument("--method", choices=("fd", "jvp", "both"), default="fd",
                       help="fd: central differences in MuJoCo's C engine; jvp: jax.jvp through MJX (impl jax); "
                            "both: each, and where they disagree")
    ident.add_argument("--impl", choices=("auto", "jax", "warp"), default="auto",
                       help="MJX implementation of the jvp engine (only jax has derivatives)")
    ident.add_argument("--stiffness-points", type=_at_least(2), default=9,
                       help="stiffnesses on a log grid over [1e4, 1e6] Pa")
    ident.add_argument("--sigma-mm", type=_positive(float), default=1.0,
                       help="standard deviation of the Gaussian noise on every node coordinate [mm]")
    ident.add_argument("--h", type=_positive(float), default=0.02, help="central-difference step in phi")
    ident.add_argument("--probe", choices=("paper", "short"), default="paper",
                       help="paper: the 8 s probe; short: the 1.2 s test probe (config.SHORT_PROBE, for MJX on a CPU)")

    from mjx_dlo.config import IDENTIFICATION

    def observed(q, episode_file: bool):
        q.add_argument("--data", help="dataset directory (generate's)")
        if episode_file:
            q.add_argument("--episode", help="instead: one episode file (simulate's .npz)")
            q.add_argument("--mode", type=_mode, help="mode of an --episode file that does not say it")
        q.add_argument("--episodes", type=_positive(int), help="only the first N episodes of --data")
        q.add_argument("--seed", type=int, default=0, help="jax.random seed of the added noise and occlusion")
        q.add_argument("--library", default=os.path.join(os.path.expanduser("~"), ".cache", "mjx_dlo", "identify"),
                       help="directory of the simulated library (created; cached episodes are reused)")
        q.add_argument("--grid-points", type=_at_least(4), default=IDENTIFICATION.grid_points,
                       help="library stiffnesses, evenly in phi over [0, 1]")
        q.add_argument("--impl", choices=("native", "auto", "jax", "warp"), default="native",
                       help="library engine: native (C MuJoCo, one episode at a time) or MJX vmapped (auto: warp "
                            "on a GPU); match the engine the observations came from")
        q.add_argument("--probe", choices=("paper", "short"), default="paper",
                       help="paper: the 8 s probe; short: the 1.2 s test probe (config.SHORT_PROBE)")

    idf = sub.add_parser("identify", help="model-based estimate of phi by matching simulation, with 95 % intervals")
    observed(idf, True)
    idf.add_argument("--noise-mm", type=float, default=1.0,
                     help="Gaussian node noise added to the observations and assumed by the interval [mm] "
                          "(0: none added, sigma estimated from the residual)")
    idf.add_argument("--missing", type=_at_least(0), default=0, help="occluded tracked nodes per episode (of 25)")
    idf.add_argument("--out", help="output .json (per-episode estimates and the summary)")

    rob = sub.add_parser("robustness", help="estimators under node noise and occluded nodes: table and figure")
    observed(rob, False)
    rob.add_argument("--noise-mm", type=_list(float), default=IDENTIFICATION.noise_mm,
                     help="node noise levels [mm], e.g. 0,1,2,5")
    rob.add_argument("--missing", type=_list(_at_least(0)), default=(0,),
                     help="numbers of occluded nodes, e.g. 0,3")
    rob.add_argument("--run", action="append", help="a train.py modes run whose 1D CNN to include (repeatable)")
    rob.add_argument("--held-out", action="store_true",
                     help="only the test split of the first --run's dataset (the episodes its CNN never saw)")
    rob.add_argument("--out", required=True, help="output directory (robustness.json, .md, mae_vs_noise.png)")
    from mjx_dlo import design

    des = sub.add_parser("design-probe", help="the open-loop probe with the largest worst-case Fisher information")
    defaults = design.SearchConfig()
    des.add_argument("--out", required=True, help="output directory (created; a killed run continues in it)")
    des.add_argument("--rounds", type=_positive(int), default=defaults.rounds, help="cross-entropy search rounds")
    des.add_argument("--candidates", type=_at_least(2), default=defaults.candidates, help="designs per round")
    des.add_argument("--phis", type=_list(_unit), default=defaults.phis,
                     help="stiffness grid of the worst case during the search, values of phi")
    des.add_argument("--final-phis", type=_list(_unit), default=defaults.final_phis,
                     help="finer grid on which the finalists and modes 1-3 are compared")
    des.add_argument("--finalists", type=_positive(int), default=defaults.finalists,
                     help="best distinct designs re-measured on --final-phis")
    des.add_argument("--sigma-mm", type=_positive(float), default=defaults.sigma * 1e3,
                     help="node noise of the Fisher information [mm]")
    des.add_argument("--h", type=_positive(float), default=defaults.h, help="central-difference step in phi")
    des.add_argument("--engine", choices=("native", "auto", "jax", "warp"), default="native",
                     help="native: MuJoCo's C engine, one episode at a time (cached); auto/jax/warp: MJX, "
                          "--envs episodes per vmapped rollout (warp on a GPU)")
    des.add_argument("--envs", type=_positive(int), default=256, help="MJX engines: episodes per rollout")
    des.add_argument("--seed", type=int, default=defaults.seed, help="jax.random seed of the search")
    des.add_argument("--probe", choices=("paper", "short"), default=defaults.probe,
                     help="base probe: paper (8 s; a mode for generate) or short (1.2 s, tests)")
    return p


def _unit(text: str) -> float:
    """An argparse type: a number in [0, 1]."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a value of phi in [0, 1]")
    return value


def _at_least(low: int):
    """An argparse type: an integer >= low."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} is less than {low}")
        return value

    return parse


def _list(parse):
    """An argparse type: a comma-separated list of `parse`d values."""

    def parse_list(text: str) -> tuple:
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"{text!r} is an empty list")
        return tuple(parse(t) for t in items)

    return parse_list


def _choice(options: tuple[str, ...]):
    def parse(text: str) -> str:
        if text not in options:
            raise argparse.ArgumentTypeError(f"{text!r}: choose from {', '.join(options)}")
        return text

    return parse


def _timestep(text: str) -> float:
    """A physics step in ms that divides the control interval into whole steps."""
    value = _positive(float)(text)
    substeps = 1e3 / (SCENE.control_hz * value)
    if abs(substeps - round(substeps)) > 1e-9:
        raise argparse.ArgumentTypeError(f"timestep {text} ms does not divide the {1e3 / SCENE.control_hz:g} ms "
                                         "control interval")
    return value


def simulate(args) -> dict:
    out = _output(args.out, ".npz")
    video = _output(args.video, ".mp4") if args.video else None
    if video:
        try:
            import imageio.v2  # noqa: F401
        except ImportError:
            raise UsageError("--video needs imageio with ffmpeg: pip install 'imageio[ffmpeg]'") from None
    if not (math.isfinite(args.noise_mm) and args.noise_mm >= 0):
        raise UsageError(f"--noise-mm {args.noise_mm} must be a non-negative number")
    if args.impl == "native":
        from mjx_dlo.native import NativeSimulator

        episode = NativeSimulator().run(args.mode, args.stiffness)
    else:
        from mjx_dlo.sim import Simulator

        episode = {k: v[0] for k, v in Simulator(impl=args.impl, nworld=1).run(args.mode, [args.stiffness]).items()}
    episode["features"] = add_tracking_noise(episode["features"], args.noise_mm * 1e-3, args.seed)
    if not np.isfinite(episode["features"]).all():
        raise RuntimeError("the episode went non-finite")
    from mjx_dlo.probes import times

    record = {
        "features": episode["features"].astype(np.float32),
        "state": episode["state"].astype(np.float32),
        "action": episode["action"].astype(np.float32),
        "time": times(PROBE, SCENE).astype(np.float32),
        "nodes0": np.asarray(episode["nodes0"], np.float32),
        "stiffness": np.float64(args.stiffness),
        "phi": np.float64(phi_from_stiffness(args.stiffness)),
        "mode": np.int32(args.mode),
        "seed": np.int64(args.seed),
    }
    _atomic_write(out, lambda tmp: np.savez(tmp, **record))
    if video:
        from mjx_dlo.render import render_episode

        _atomic_write(video, lambda tmp: render_episode(args.mode, args.stiffness, tmp))
    return {"out": out, "mode": args.mode, "stiffness": args.stiffness, "phi": float(record["phi"])}


def add_tracking_noise(features: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """Gaussian noise of sigma [m] on every recorded node coordinate, from jax.random."""
    if sigma == 0:
        return features
    import jax

    noise = sigma * jax.random.normal(jax.random.key(seed), features.shape)
    return features + np.asarray(noise)


def export_scene(args) -> dict:
    out = _output(args.out, ".xml")
    from mjx_dlo.export import scene_xml

    xml = scene_xml(args.mode, args.stiffness)

    def write(tmp):
        with open(tmp, "w") as f:
            f.write(xml)

    _atomic_write(out, write)
    return {"out": out, "mode": args.mode, "stiffness": args.stiffness}


def generate(args) -> dict:
    from mjx_dlo import data

    impl = data.resolve_generation_impl(args.impl)
    gen = data.Generation.of(args.mode, seed=args.seed, impl=impl, max_slip=args.max_slip_mm * 1e-3, scene=args.scene)
    meta = data.generate(args.out, gen, args.episodes, envs=args.envs, overwrite=args.overwrite, quiet=args.quiet)
    return {k: meta[k] for k in ("mode", "episodes", "attempted", "rejected", "rejected_by_reason", "impl",
                                 "episodes_per_s")} | {"out": args.out}


def bench(args) -> dict:
    """Every combination of --impl x --bending x --timestep x --envs, one JSON line each as it
    finishes (and to --out); returns them all. Ratios between lines of one run are fair;
    absolute numbers only on the device they name."""
    if args.out and not os.path.isdir(os.path.dirname(os.path.abspath(args.out))):
        raise InputError(f"output directory {os.path.dirname(os.path.abspath(args.out))} does not exist")
    runs = []
    base = SCENES[args.scene]
    if args.training:
        configs = [dict(envs=n, impl=impl, bc_std=std) for impl in args.impl for std in args.bc_std or (None,)
                   for n in args.envs]
    else:
        configs = [dict(envs=n, impl=impl, bending=b, timestep=dt * 1e-3, jacobian=j, tolerance=tol, factorization=fz,
                        finger_solref=tc * 1e-3, bending_solver=bs)
                   for impl in args.impl for b in args.bending or (base.bending_integration,)
                   # the banded solver is implicit bending's: explicit runs once
                   for bs in ((args.bending_solver or (base.bending_solver,)) if b == "implicit"
                              else (base.bending_solver,))
                   for dt in args.timestep or (base.timestep * 1e3,) for j in args.jacobian
                   for tol in args.tolerance for tc in args.finger_solref or (base.finger_solref[0] * 1e3,)
                   for fz in args.factorization for n in args.envs]
    for config in configs:
        result = bench_training(**config, iterations=args.iterations, scene=args.scene) if args.training else \
            bench_physics(**config, seconds=args.seconds, mode=args.mode, njmax=args.njmax, base=base,
                          graph_mode=args.graph_mode)
        line = json.dumps(result)
        print(line, flush=True)
        if args.out:
            with open(args.out, "a") as f:
                f.write(line + "\n")
        runs.append(result)
    return {"runs": runs}


def bench_physics(envs: int, impl: str, bending: str, timestep: float, seconds: float, mode: int,
                  base: Scene = SCENE, njmax: int | None = None, jacobian: str | None = None,
                  tolerance: float | None = None, factorization: str = FACTORIZATIONS[0],
                  finger_solref: float | None = None, bending_solver: str | None = None,
                  graph_mode: str | None = None) -> dict:
    """Physics throughput of the full Panda-and-cable scene under Mode `mode`'s script; `base`
    gives every scene field but the bending integration, the time step and (if given) the
    Jacobian layout, solver tolerance, finger contacts' time constant [s] and implicit bending's
    banded solver; `njmax` MuJoCo Warp's constraint rows per world,
    `factorization` its Newton factorization and `graph_mode` how Warp runs its step (all
    `Simulator`'s). The line ends with the device's memory (`device_memory`)."""
    import jax
    import jax.numpy as jnp

    from mjx_dlo import probes
    from mjx_dlo.sim import Simulator

    scene = dataclasses.replace(base, timestep=timestep, bending_integration=bending,
                                jacobian=jacobian or base.jacobian, tolerance=tolerance or base.tolerance,
                                finger_solref=(finger_solref or base.finger_solref[0], base.finger_solref[1]),
                                bending_solver=bending_solver or base.bending_solver)
    try:
        sim = Simulator(impl=impl, scene=scene, nworld=envs, njmax=njmax, factorization=factorization,
                        graph_mode=graph_mode)
    except ValueError as e:  # the engine refuses a setting (MuJoCo Warp: no dense Jacobian for nv > 60)
        raise InputError(f"{impl} cannot run this scene: {e}") from None
    plan = probes.plan(mode, scene=scene, probe=PROBE)
    steps = max(1, int(round(seconds * scene.control_hz)))
    stiffness = jnp.geomspace(E_MIN, E_MAX, envs).astype(jnp.float32)
    f = sim.batched
    t0 = time.perf_counter()
    state = f["init"](stiffness, plan["q0"], plan["tcp0"], plan["pinned"])
    state = f["step"](state, jnp.zeros((envs, 4)))  # warm-up: compiles
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    actions = jnp.asarray(plan["actions"])
    t0 = time.perf_counter()
    for k in range(steps):
        state = f["step"](state, jnp.broadcast_to(actions[k % (len(actions) - 1)], (envs, 4)))
    jax.block_until_ready(state)
    wall = time.perf_counter() - t0
    env_steps = envs * steps * scene.substeps
    return {
        "what": "physics", "env_steps_per_s": env_steps / wall,
        "episodes_per_s": env_steps / wall / (PROBE.duration / timestep),
        "simulated_s_per_wall_s": env_steps * timestep / wall,
        "envs": envs, "impl": sim.impl, "bending": bending, "bending_solver": scene.bending_solver,
        "timestep": timestep, "jacobian": scene.jacobian, "tolerance": scene.tolerance,
        "finger_solref": scene.finger_solref[0], "factorization": sim.factorization, "device": str(jax.devices()[0]),
        "seconds": steps / scene.control_hz, "wall_s": wall,
        "warmup_s": compile_s, "finite": bool(np.isfinite(np.asarray(state.data.qpos)).all()),
        **({"njmax": njmax} if njmax else {}), "graph_mode": sim.graph_mode, **device_memory(),
    }


def device_memory() -> dict:
    """Where the device's memory went, for the batch-size limit: JAX's peak in its own pool, Warp's
    stream-ordered pool's peak (the captured graphs' memory is not in it) and the number of CUDA
    graphs Warp has captured for JAX (on one H100 they shared their temporaries); on a CPU, empty."""
    import jax

    device = jax.devices()[0]
    if device.platform != "gpu":
        return {}
    import warp as wp
    from warp._src.jax import ffi as warp_ffi

    stats = device.memory_stats() or {}
    return {"jax_peak_bytes": stats.get("peak_bytes_in_use"), "jax_limit_bytes": stats.get("bytes_limit"),
            "warp_pool_peak_bytes": wp.get_mempool_used_mem_high("cuda:0"),
            "warp_graphs": sum(len(c.captures) for c in list(warp_ffi._FFI_CALLABLE_REGISTRY.values()))}


def bench_training(envs: int, impl: str, iterations: int, scene: str = DEFAULT_SCENE,
                   bc_std: float | None = None) -> dict:
    """Active-perception training, end to end (phases 1-2, compile, `iterations` phase-3
    iterations of `envs` episodes) in `scene` (a `config.SCENES` name), with the cloned
    policy's exploration std `bc_std` (default `ActiveConfig`'s), in a temporary run directory."""
    import jax

    from mjx_dlo.active import ActiveConfig, train

    optional = {"bc_std": bc_std} if bc_std is not None else {}  # else ActiveConfig's own default
    config = ActiveConfig(envs=envs, episodes=envs * iterations, scene=scene, **optional)
    with tempfile.TemporaryDirectory() as run:
        t0 = time.perf_counter()
        summary = train(os.path.join(run, "bench"), config, impl=impl, quiet=True, eval_episodes=0)
        wall = time.perf_counter() - t0
    return {"what": "training", "envs": envs, "impl": impl, "scene": scene, "bc_std": config.bc_std,
            "iterations": iterations, "episodes": summary["episodes"], "end_to_end_s": wall,
            "seconds": summary["seconds"],
            **{k: summary.get(k) for k in ("episodes_per_s", "episodes_per_s_end_to_end", "env_steps_per_s",
                                           "physics_steps_per_s")}, "device": str(jax.devices()[0])}


def identifiability(args) -> dict:
    from mjx_dlo.identifiability import command

    return command(args)


def identify(args) -> dict:
    from mjx_dlo.identify import command

    return command(args)


def robustness(args) -> dict:
    from mjx_dlo.identify import robustness_command

    return robustness_command(args)


def design_probe(args) -> dict:
    from mjx_dlo.design import command

    return command(args)


COMMANDS = {"simulate": simulate, "export-scene": export_scene, "generate": generate, "bench": bench,
            "identifiability": identifiability, "identify": identify, "robustness": robustness,
            "design-probe": design_probe}

def main(argv: list[str] | None = None) -> int:
    try:
        args = parser().parse_args(argv)
        result = COMMANDS[args.command](args)
    except (UsageError, InputError, RuntimeError) as e:  # report() re-raises other RuntimeErrors
        return report(e)
    print(json.dumps(result))
    return 0
