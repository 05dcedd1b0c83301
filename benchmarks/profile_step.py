"""Profiles phase 3's compiled training step (`mjx_dlo.active.Trainer.iteration`, issue 5):

  memory      for each --memory-envs, the step compiled (from abstract values: nothing is
              allocated) and XLA's memory analysis of it -> OUT/memory.jsonl, a line per batch
              as it is measured; a straight line through bytes(envs) and the device's memory
              limit give the largest batch that fits;
  time        --envs: one warm-up iteration, then --iterations timed ones (episodes/s,
              control and physics steps/s);
  trace       one more iteration under `jax.profiler.trace` (OUT/trace: its xplane.pb, and with
              --perfetto a Perfetto JSON too): device time by part of the step (physics,
              policy, estimator inference, rewards, replay, estimator update, PPO update, data
              movement, other; the step's named scopes, read through the HLO's op_name
              metadata; a Warp kernel without one is physics), device busy time against wall
              time (the gap is host overhead), the export's own time;
  split       alone: the trace a trace stage wrote into OUT split again, nothing built or run
              (a call cut off while the split read a large trace is finished by the next);
  host sync   the compiled step's HLO searched for host callbacks, infeed/outfeed, send/recv;
  parts       the step's parts (`Trainer._rollout`, `_score`, `_learn_estimator`,
              `_learn_agent`, which `_iteration` composes) each compiled and timed alone:
              wall seconds per iteration of each, without a trace (a traced iteration
              launches millions of kernels, whose trace may not fit a 10-minute call).

Writes OUT/profile.json (updated after each stage, so a run cut short keeps what it has),
OUT/step.hlo.txt.gz, and prints a markdown summary. The learner is a fresh one (untrained
policy, empty replay buffer): the same computation as in training, not the same numbers.

    PYTHONPATH=. python3 benchmarks/profile_step.py --envs 4096 --impl warp --out DIR \\
        [--iterations 2] [--memory-envs 1024,4096,16384]

`--stages memory` and then `--stages time,trace` into the same --out split a run that would
not fit one sitting (the second keeps the first's memory rows).

Bad input gets one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import gc
import gzip
import json
import math
import os
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mjx_dlo.cli import UsageError, _Parser, _positive  # noqa: E402
from mjx_dlo.config import DEFAULT_SCENE, GRAPH_MODES, SCENES  # noqa: E402
from mjx_dlo.errors import InputError  # noqa: E402


def _envs_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of integers") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} needs positive integers")
    return tuple(sorted(set(values)))


STAGES = ("memory", "time", "trace", "split", "parts")
DEFAULT_STAGES = ("memory", "time", "trace")


def _stages(text: str) -> tuple[str, ...]:
    stages = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [s for s in stages if s not in STAGES]
    if unknown or not stages:
        raise argparse.ArgumentTypeError(f"unknown stage {', '.join(unknown) or text!r}: choose from {','.join(STAGES)}")
    if "split" in stages and len(stages) > 1:
        raise argparse.ArgumentTypeError("split runs alone (the trace stage splits its own trace)")
    if "trace" in stages and "time" not in stages:  # (parts needs neither)
        stages += ("time",)
    return stages


PARTS = ("rollout", "score", "estimator", "ppo")


def _parts(text: str) -> tuple[str, ...]:
    parts = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [s for s in parts if s not in PARTS]
    if unknown or not parts:
        raise argparse.ArgumentTypeError(f"unknown part {', '.join(unknown) or text!r}: choose from {','.join(PARTS)}")
    return parts


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python3 benchmarks/profile_step.py", description=__doc__,
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", type=_positive(int), required=True, help="batch of the timed and traced step")
    p.add_argument("--impl", choices=("auto", "jax", "warp"), default="auto", help="MJX implementation")
    p.add_argument("--out", required=True, help="directory for profile.json, memory.jsonl, trace/")
    p.add_argument("--iterations", type=_positive(int), default=2, help="timed iterations after the warm-up")
    p.add_argument("--memory-envs", type=_envs_list, help="batches of the memory sweep (default: --envs)")
    p.add_argument("--episodes-per-update", type=_positive(int),
                   help="episodes per PPO update (default: 32, or the largest divisor of 32 that divides every batch)")
    p.add_argument("--minibatch", type=_positive(int),
                   help="transitions per PPO minibatch (default: 64, or the largest divisor of 64 that splits an "
                        "update's transitions)")
    p.add_argument("--buffer", type=_positive(int), default=20000,
                   help="replay buffer [episodes] (a batch larger than it gets a buffer of its size)")
    p.add_argument("--stages", type=_stages, default=DEFAULT_STAGES,
                   help=f"which of {','.join(STAGES)} to run (default {','.join(DEFAULT_STAGES)}; time is needed by "
                        "trace)")
    p.add_argument("--parts", type=_parts, default=PARTS,
                   help=f"which parts the parts stage times (default all: {','.join(PARTS)}; without the rollout "
                        "the others read zero episodes of its shapes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--scene", choices=tuple(SCENES), default=DEFAULT_SCENE,
                   help="the physics of the episodes (config.SCENES)")
    p.add_argument("--perfetto", action="store_true",
                   help="also write the trace as perfetto_trace.json.gz (slow on a GPU's millions of kernel events)")
    p.add_argument("--graph-trace", action="store_true",
                   help="GPU: CUPTI records a CUDA graph's launch as one event, not one per node "
                        "(gpu_enable_cupti_activity_graph_trace): far fewer events where Warp and XLA replay "
                        "graphs, but a graph's kernels share one scope. On one H200 (256 envs, MuJoCo Warp) the "
                        "process segfaulted inside the traced iteration, with --host-tracer-level 1 and with the "
                        "default level (fifty-fifth and fifty-sixth sessions)")
    p.add_argument("--graph-mode", choices=GRAPH_MODES,
                   help="how Warp runs MuJoCo Warp's step (config.GRAPH_MODES; default MJX's, \"warp\" on a GPU: "
                        "CUDA graphs captured and replayed). \"jax\" with XLA_FLAGS=--xla_gpu_enable_command_buffer= "
                        "should run the step with no CUDA graph, for a trace (not yet run on a GPU; \"none\" ran on an "
                        "H100 at 0.67x); the untraced iteration says what it costs")
    p.add_argument("--host-tracer-level", type=int, choices=(0, 1, 2, 3),
                   help="ProfileOptions.host_tracer_level (default the profiler's, 2). On a GPU the split reads "
                        "only the device's events, so a lower level can only drop host events it does not read "
                        "(how many, on a GPU, is not measured; XLA:CPU records its thunks at 1 as at 2)")
    p.add_argument("--flat-optimiser", action="store_true",
                   help="ActiveConfig.flat_optimiser: each network's clip and Adam on one flat vector")
    return p


def _writable(out: str) -> str:
    try:
        os.makedirs(out, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out):
            pass
    except OSError as e:
        raise InputError(f"--out {out} is not a writable directory ({e.strerror or e})") from None
    return out


def _write_json(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=1)
    os.replace(tmp, path)


def memory_row(compiled, envs: int) -> dict:
    """XLA's memory analysis of a compiled step (per device); peak = arguments + outputs -
    aliased (the donated learner's buffers are reused for the new one) + temporaries."""
    stats = compiled.memory_analysis()
    if isinstance(stats, (list, tuple)):
        stats = stats[0] if stats else None
    if stats is None:
        return {"memory_analysis": None}
    row = {k: int(getattr(stats, f"{k}_size_in_bytes", 0) or 0)
           for k in ("temp", "argument", "output", "alias", "generated_code")}
    row["peak_bytes"] = row["argument"] + row["output"] - row["alias"] + row["temp"]
    row["bytes_per_env"] = row["peak_bytes"] / envs
    return row


def _warp_ffi_targets() -> set[str]:
    """The FFI targets MuJoCo Warp registered in this process (`wp.jax_callable` names them
    QUALIFIED_NAME_i). Each is a ctypes callback into Python that XLA calls on the host when
    the step reaches it, to launch Warp's kernels (or its CUDA graph): host work inside the
    step, though no wait for the device's results."""
    for where in ("warp._src.jax.ffi", "warp.jax_experimental.ffi"):
        try:
            module = __import__(where, fromlist=["ffi_name_counts"])
        except ImportError:
            continue
        counts = getattr(module, "ffi_name_counts", {})
        return {f"{k}_{i}" for k, n in counts.items() for i in range(n)}
    return set()


def _bytes_limit():
    import jax

    try:
        stats = jax.devices()[0].memory_stats()
    except Exception:  # noqa: BLE001  backends without allocator statistics
        return None
    return int(stats["bytes_limit"]) if stats and stats.get("bytes_limit") else None


def largest_batch(rows: list[dict], limit: int | None, buffer: int, buffer_bytes_per_episode: float, granule: int):
    """bytes(envs) = intercept + slope * envs + buffer_bytes(max(buffer, envs)) (the fit is
    made on the peak less the buffer, whose size is known), solved for the limit; rounded
    down to whole PPO groups x devices."""
    from mjx_dlo.profiling import linear_fit

    ok = [r for r in rows if r.get("peak_bytes")]
    if not ok:
        return {"largest_envs": None}
    xs = [r["envs"] for r in ok]
    ys = [r["peak_bytes"] - r["buffer"] * buffer_bytes_per_episode for r in ok]
    intercept, slope = linear_fit(xs, ys)
    fit = {"intercept_bytes": intercept, "bytes_per_env": slope, "buffer_bytes_per_episode": buffer_bytes_per_episode,
           "points": len(ok), "limit_bytes": limit, "largest_envs": None}
    if limit and slope > 0:
        envs = (limit - intercept - buffer * buffer_bytes_per_episode) / slope
        if envs > buffer:  # the buffer must then grow with the batch
            envs = (limit - intercept) / (slope + buffer_bytes_per_episode)
        fit["largest_envs"] = max(0, int(envs // granule * granule))
    return fit


def split_trace(out: str, report: dict, hlo_text: str) -> dict:
    """report["trace"]: the newest trace under OUT/trace split by scope (`profiling.summarise`)
    against the step's HLO, with the traced iteration's wall time from the report."""
    from mjx_dlo import profiling

    trace_dir = os.path.join(out, "trace")
    t0 = time.perf_counter()
    trace, trace_file = profiling.load_trace(trace_dir)
    summary = profiling.summarise(trace, profiling.parse_hlo(hlo_text), profiling.hlo_module_name(hlo_text))
    perfetto = [os.path.join(r, f) for r, _, fs in os.walk(trace_dir) for f in fs if f == "perfetto_trace.json.gz"]
    traced = report["traced_iteration_s"]
    summary.update(file=os.path.relpath(trace_file, out), parse_s=time.perf_counter() - t0,
                   perfetto_trace=os.path.relpath(perfetto[0], out) if perfetto else None, wall_seconds=traced,
                   host_gap_seconds=traced - summary["busy_seconds"],
                   busy_fraction=summary["busy_seconds"] / traced if traced else None)
    report["trace"] = summary
    _write_json(os.path.join(out, "profile.json"), report)
    return report


def split_only(out: str) -> dict:
    """`--stages split`: the trace an earlier `trace` stage wrote into OUT split again, without
    building or running anything (a call cut off while the split read a large trace is
    finished by the next one on the same machine)."""
    path, hlo_path = os.path.join(out, "profile.json"), os.path.join(out, "step.hlo.txt.gz")
    if not (os.path.exists(path) and os.path.exists(hlo_path) and os.path.isdir(os.path.join(out, "trace"))):
        raise InputError(f"{out} holds no trace stage's output (profile.json, step.hlo.txt.gz, trace/)")
    with open(path) as f:
        report = json.load(f)
    if "traced_iteration_s" not in report:
        raise InputError(f"{path} has no traced iteration (its trace stage stopped before the trace)")
    with gzip.open(hlo_path, "rt") as f:
        hlo_text = f.read()
    try:
        return split_trace(out, report, hlo_text)
    except FileNotFoundError as e:
        raise InputError(str(e)) from None


def run(args, env_for=None) -> dict:
    """The whole profile; `env_for(envs_per_device)` builds the environment (default: the
    real one, as `mjx_dlo.active.train` does)."""
    out = _writable(args.out)
    if args.stages == ("split",):
        return split_only(out)
    batches = tuple(sorted(set(args.memory_envs or (args.envs,))))
    per_update = args.episodes_per_update or math.gcd(32, args.envs, *batches)

    import jax
    import numpy as np

    from mjx_dlo import active, profiling

    devices = jax.devices()
    env_for = env_for or (lambda n: active.make_env(args.impl, n, args.scene, args.graph_mode))

    ndev = len(devices)
    for what, value in (("--envs", args.envs), *(("--memory-envs", n) for n in batches),
                        ("episodes per update", per_update)):
        if value % ndev:
            raise InputError(f"{what} ({value}) must be a multiple of the {ndev} devices")
    env = env_for(args.envs // ndev)
    transitions = per_update // ndev * env.episode_steps  # of one PPO update, per device
    minibatch = args.minibatch or math.gcd(64, transitions) * ndev
    if minibatch % ndev or transitions % (minibatch // ndev):
        raise InputError(f"--minibatch {minibatch} does not split an update's {transitions} transitions per device "
                         f"into whole minibatches over {ndev} devices")

    def config(envs: int) -> active.ActiveConfig:
        return active.ActiveConfig(envs=envs, episodes=envs, seed=args.seed, episodes_per_update=per_update,
                                   minibatch=minibatch, buffer=max(args.buffer, envs), scene=args.scene,
                                   flat_optimiser=args.flat_optimiser)

    for n in {args.envs, *batches}:  # every batch checked before anything is compiled
        if config(n).buffer % ndev:
            raise InputError(f"the replay buffer ({config(n).buffer}) must be a multiple of the {ndev} devices")

    def trainer(envs: int) -> active.Trainer:
        return active.Trainer(env if envs == args.envs else env_for(envs // ndev), config(envs), devices)

    say = lambda msg: print(msg, file=sys.stderr, flush=True)  # noqa: E731
    main = trainer(args.envs)
    sim = getattr(env, "sim", None)  # a surrogate environment has none
    report = {"envs": args.envs, "impl": getattr(sim, "impl", None) or args.impl,
              "environment": getattr(env, "spec", {}), "platform": devices[0].platform,
              "device_kind": devices[0].device_kind, "devices": len(devices), "jax": jax.__version__,
              "episodes_per_update": per_update, "minibatch": minibatch, "buffer": main.config.buffer,
              "control_steps_per_episode": env.episode_steps, "substeps": getattr(env, "substeps", 1),
              "graph_mode": getattr(sim, "graph_mode", None),
              "xla_flags": os.environ.get("XLA_FLAGS", "")}  # which may turn off XLA's command buffers
    path = os.path.join(out, "profile.json")
    if "memory" not in args.stages and os.path.exists(path):  # an earlier memory stage into this --out
        with open(path) as f:
            earlier = json.load(f)
        if "memory" in earlier and earlier.get("device_kind") == report["device_kind"]:
            report["memory"] = earlier["memory"]
    _write_json(path, report)

    # -- memory: compiled from abstract values, nothing allocated --------------------------------
    rows, compiled_main = [], None
    with open(os.path.join(out, "memory.jsonl"), "w" if "memory" in args.stages else "a") as jsonl:
        for n in (batches if "memory" in args.stages else ()):
            t = main if n == args.envs else trainer(n)
            row, compiled = {"envs": n, "buffer": t.config.buffer, "devices": len(devices)}, None
            try:
                t0 = time.perf_counter()
                compiled = t.iteration.lower(t.abstract()).compile()
                row["compile_s"] = time.perf_counter() - t0
                row.update(memory_row(compiled, n))
                if n == args.envs:
                    compiled_main = compiled
            except Exception as e:  # noqa: BLE001  a batch that does not compile is a result too
                row["error"] = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"[:500]
            say(f"memory: {json.dumps(row)}")
            jsonl.write(json.dumps(row) + "\n")
            jsonl.flush()
            rows.append(row)
            if t is not main:
                del t, compiled
                gc.collect()
    abstract = main.abstract()
    buffer_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(abstract.buffer)) / len(devices)
    if rows:
        report["memory"] = {"rows": rows, "fit": largest_batch(rows, _bytes_limit(), args.buffer,
                                                               buffer_bytes / main.config.buffer,
                                                               math.lcm(per_update, len(devices)))}
    _write_json(path, report)
    if "parts" in args.stages:
        report["parts"] = time_parts(main, args.seed, say, lambda: _write_json(path, report), report, args.parts)
        _write_json(path, report)
    if "time" not in args.stages:
        return report

    # -- time --------------------------------------------------------------------------------------
    learner = main.place(main.init(jax.random.key(args.seed)))
    t0 = time.perf_counter()
    compiled = compiled_main or main.iteration.lower(learner).compile()
    report["compile_s"] = time.perf_counter() - t0 if compiled_main is None else \
        next(r["compile_s"] for r in rows if r["envs"] == args.envs)
    hlo_text = compiled.as_text()
    with gzip.open(os.path.join(out, "step.hlo.txt.gz"), "wt") as f:
        f.write(hlo_text)
    targets = profiling.custom_call_targets(hlo_text)
    warp_targets = _warp_ffi_targets()
    report["host_sync"] = {"offending_ops": profiling.host_sync_ops(hlo_text), "custom_call_targets": targets,
                           "warp_python_ffi_call_sites": {t: n for t, n in targets.items() if t in warp_targets}}
    _write_json(path, report)
    say(f"compiled in {report['compile_s']:.1f} s; host-sync ops: {report['host_sync']['offending_ops']}")

    def step(learner):
        t0 = time.perf_counter()
        learner, metrics = compiled(learner)
        jax.block_until_ready((learner, metrics))
        return learner, metrics, time.perf_counter() - t0

    learner, metrics, report["warmup_s"] = step(learner)
    times = []
    for _ in range(args.iterations):
        learner, metrics, dt = step(learner)
        times.append(dt)
        say(f"iteration: {dt:.3f} s")
    per_iteration = float(np.median(times))
    report.update(iteration_seconds=times, faults=float(metrics["faults"]),
                  episodes_per_s=args.envs / per_iteration,
                  control_steps_per_s=args.envs * env.episode_steps / per_iteration)
    report["physics_steps_per_s"] = report["control_steps_per_s"] * report["substeps"]  # as active.summarise
    _write_json(path, report)
    if "trace" not in args.stages:
        return report

    # -- profile -------------------------------------------------------------------------------------
    trace_dir = os.path.join(out, "trace")
    options = jax.profiler.ProfileOptions()
    options.python_tracer_level = 0
    if args.host_tracer_level is not None:
        options.host_tracer_level = args.host_tracer_level
    advanced = {}
    if devices[0].platform == "gpu":  # an iteration launches millions of kernels; the default keeps 2M
        advanced = {"gpu_max_activity_api_events": 1 << 25, "gpu_max_callback_api_events": 1 << 25,
                    "gpu_max_annotation_strings": 1 << 22}
        if args.graph_trace:
            advanced["gpu_enable_cupti_activity_graph_trace"] = True
        options.advanced_configuration = advanced
    report["trace_options"] = {"host_tracer_level": options.host_tracer_level, "advanced_configuration": advanced}
    # The Perfetto file is opt-in: jax writes it by loading the whole exported JSON trace into
    # Python and dumping it again, minutes on millions of kernel events, and the split reads
    # xplane.pb. (On one H100 at 1,024 envs the traced iteration, 20-21 s untraced, ran more
    # than 73 s under the profiler; with the export, more than ~6.5 min. On one H200 at 256 envs,
    # 15.2 s untraced, it had not ended after ~340 s.)
    with jax.profiler.trace(trace_dir, create_perfetto_trace=args.perfetto, profiler_options=options):
        learner, metrics, report["traced_iteration_s"] = step(learner)
        say(f"traced iteration: {report['traced_iteration_s']:.3f} s; exporting the trace")  # a run cut short says where
        _write_json(path, report)
        t0 = time.perf_counter()
    report["trace_export_s"] = time.perf_counter() - t0
    say(f"trace written in {report['trace_export_s']:.1f} s; splitting it (--stages split repeats this alone)")
    _write_json(path, report)
    return split_trace(out, report, hlo_text)


def time_parts(trainer, seed: int, say, save, report: dict, which: tuple[str, ...] = PARTS) -> dict:
    """Each part of the step compiled alone and run twice on the same inputs (the second run
    timed; the first pays one-time costs such as loading CUDA modules): wall seconds of
    one iteration's rollout (physics and policy), scoring (estimator inference, rewards),
    estimator learning (replay and its minibatch steps) and PPO learning (every update
    of the iteration, observation statistics). Results land in report["parts"] as they come.
    The parts after the rollout read its episodes: without the rollout they get zeros of its
    shapes (every episode valid), and scoring runs, untimed, when a learning part needs it.
    On a GPU each row ends with the device's memory after the part (`cli.device_memory`)."""
    import jax
    import jax.numpy as jnp
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    from mjx_dlo.active import AXIS
    from mjx_dlo.cli import device_memory

    learner = trainer.place(trainer.init(jax.random.key(seed)))
    spec = trainer._spec(learner)
    key = jax.random.key_data(jax.random.key(seed + 1))
    dev_key = trainer._device_key
    fns = {
        "rollout": (trainer.collect, lambda: (learner.agent, learner.normaliser, key,
                                               jnp.ones(trainer.config.envs, jnp.float32), jnp.asarray(False))),
        "score": (trainer._sharded(lambda lr, ep: trainer._score(lr, ep)[:2], (spec, P(AXIS)), (P(AXIS), P(AXIS))),
                  lambda: (learner, parts["ep"])),
        "estimator": (trainer._sharded(lambda lr, traj, ep, k: trainer._learn_estimator(lr, traj, ep, dev_key(k)),
                                       (spec, P(AXIS), P(AXIS), P()), (spec, P())),
                      lambda: (learner, parts["traj"], parts["ep"], key)),
        "ppo": (trainer._sharded(lambda lr, ep, reward, k: trainer._learn_agent(lr, ep, reward, dev_key(k)),
                                 (spec, P(AXIS), P(AXIS), P()), (spec, P())),
                lambda: (learner, parts["ep"], parts["reward"], key)),
    }
    parts, rows = {}, report.setdefault("parts", {})
    if "rollout" not in which:  # episodes of the right shapes, without physics
        shapes = jax.eval_shape(trainer.collect, *fns["rollout"][1]())
        sharding = NamedSharding(trainer.mesh, P(AXIS))
        parts["ep"] = {k: jax.device_put(jnp.ones(v.shape, v.dtype) if k == "valid" else jnp.zeros(v.shape, v.dtype),
                                         sharding) for k, v in shapes.items()}
    for name, (fn, inputs) in fns.items():
        timed = name in which
        if not timed and not (name == "score" and {"estimator", "ppo"} & set(which)):
            continue
        args = inputs()
        t0 = time.perf_counter()
        compiled = fn.lower(*args).compile()
        row = {"compile_s": time.perf_counter() - t0}
        for run in ("first_s", "seconds") if timed else ("first_s",):
            t0 = time.perf_counter()
            out = jax.block_until_ready(compiled(*args))
            row[run] = time.perf_counter() - t0
        row.update(device_memory())  # peaks so far, this part's included: what nvidia-smi cannot split
        if name == "rollout":
            parts["ep"] = out
        elif name == "score":
            parts["reward"], parts["traj"] = out
        if timed:
            rows[name] = row
            say(f"part {name}: {json.dumps(row)}")
            save()
        del compiled, out
    rows["sum_seconds"] = sum(r["seconds"] for r in rows.values() if isinstance(r, dict))
    return rows


def markdown(report: dict) -> str:
    lines = [f"## Training step: {report['envs']} envs, impl {report['impl']}, {report['devices']} x "
             f"{report['device_kind']}", ""]
    if "iteration_seconds" in report:
        lines += [f"iteration {min(report['iteration_seconds']):.3f}-{max(report['iteration_seconds']):.3f} s "
                  f"(compile {report['compile_s']:.1f} s): {report['episodes_per_s']:.1f} episodes/s, "
                  f"{report['control_steps_per_s']:.0f} control steps/s, "
                  f"{report['physics_steps_per_s']:.0f} physics steps/s", ""]
    tr = report.get("trace")
    if tr:
        lines += [f"traced iteration: wall {tr['wall_seconds']:.3f} s, device busy {tr['busy_seconds']:.3f} s "
                  f"({100 * (tr['busy_fraction'] or 0):.0f}%), gap (host) {tr['host_gap_seconds']:.3f} s; "
                  f"{tr['events']} device events ({tr['source']}), {100 * tr['scoped_fraction']:.0f}% of op time "
                  "in a scope" + (f" (of it {tr['warp_kernels_by_name_seconds']:.3f} s of Warp kernels without an "
                                  "HLO annotation, counted as physics)" if tr.get("warp_kernels_by_name_seconds") else ""),
                  "", "| part | s / iteration | % of op time |", "|---|---:|---:|"]
        lines += [f"| {k} | {v['seconds']:.4f} | {v['percent']:.1f} |" for k, v in tr["categories"].items()
                  if v["seconds"] > 0]
        if tr["scoped_fraction"] < 0.5:
            lines += ["", "few events carry a scope; top instructions:", "", "| hlo_op | opcode | s |", "|---|---|---:|"]
            lines += [f"| {o['hlo_op']} | {o['opcode']} | {o['seconds']:.4f} |" for o in tr["top_ops"]]
        lines.append("")
    parts = report.get("parts")
    if parts:
        total = parts.get("sum_seconds") or sum(r["seconds"] for r in parts.values() if isinstance(r, dict))
        lines += ["| part (compiled alone) | s / iteration | % of the parts' sum | compile s |", "|---|---:|---:|---:|"]
        lines += [f"| {k} | {r['seconds']:.3f} | {100 * r['seconds'] / total:.1f} | {r['compile_s']:.1f} |"
                  for k, r in parts.items() if isinstance(r, dict)]
        lines.append("")
    if "host_sync" in report:
        sync = report["host_sync"]
        lines += [f"host synchronisation inside the step: {sync['offending_ops'] or 'none'}"]
        if sync.get("warp_python_ffi_call_sites"):
            lines += [f"Warp FFI call sites (a Python ctypes callback on the host each time one runs): "
                      f"{sum(sync['warp_python_ffi_call_sites'].values())} in the HLO, "
                      f"{len(sync['warp_python_ffi_call_sites'])} targets"]
        lines.append("")
    mem = report.get("memory")
    if mem:
        lines += ["| envs | compile s | peak MiB / device | temp MiB | argument MiB | bytes / env |",
                  "|---:|---:|---:|---:|---:|---:|"]
        mib = lambda b: f"{b / 2**20:.0f}" if b is not None else "-"  # noqa: E731
        for r in mem["rows"]:
            if "peak_bytes" in r:
                lines.append(f"| {r['envs']} | {r['compile_s']:.1f} | {mib(r['peak_bytes'])} | {mib(r['temp'])} | "
                             f"{mib(r['argument'])} | {r['bytes_per_env']:.0f} |")
            else:
                lines.append(f"| {r['envs']} | {r.get('compile_s', float('nan')):.1f} | "
                             f"{r.get('error', 'no memory analysis')} | | | |")
        fit = mem["fit"]
        if fit.get("bytes_per_env") is not None:
            lines += ["", f"fit: {fit['intercept_bytes'] / 2**20:.0f} MiB + {fit['bytes_per_env'] / 2**10:.1f} KiB "
                      f"x envs + replay buffer; device limit "
                      f"{mib(fit['limit_bytes'])} MiB -> largest batch {fit['largest_envs']}"]
    return "\n".join(lines)


def main(argv: list[str] | None = None, env_for=None) -> int:
    try:
        args = parser().parse_args(argv)
        report = run(args, env_for)
    except (UsageError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
