"""Where MuJoCo Warp's physics step spends its time in the full Panda + cable scene, and what
the solver and collision settings cost (issue 5, items 2 and 3), on the GPU.

    python benchmarks/warp_profile.py OUT [--settings NAME,...] [--envs N] [--steps K] [--at T,...]
                                          [--variants V,...] [--mjx] [--device cuda|cpu]

The worlds start from states that MuJoCo's C engine reached in the scripted episodes (modes
1-3 x E = 1e4 / 1e5 / 1e6, at each probe time of --at: descent, closing, drag, holding), the
nine tiled over --envs worlds, each with that instant's bending forces and controls held. For
each variant (`VARIANTS`: the scene's settings, then one change each) and each time, MuJoCo
Warp's step is captured in a CUDA graph as MuJoCo Warp's own `testspeed` does and launched K
times (ms per step, env-steps/s), then K more launches under its EventTracer (ms per function,
nested as MuJoCo Warp's `event_scope`s are: collision, constraint, solver, ...), then a few
steps (`KERNEL_STEPS` at most) uncaptured under Warp's CUDA activity timing (GPU ms and launches
per kernel: the uncaptured launches', whose sum need not match the graph's step). Beside it the
JAX side of a step: the rod's bending forces (`mjx_dlo.rod`, jitted and vmapped) at the same
batch, and with --mjx MJX's whole `Simulator.physics_step` (bending + MuJoCo Warp through
JAX's FFI) from the same states, so that the share of each is measured, not guessed.

`--device cpu` runs the same on Warp's CPU device, each step called directly and each function
and kernel timed by the host clock (a launch returns when its kernel is done): where the work
is (kernels there run one after another over the worlds), not what a GPU step costs, and
without the JAX side's MJX step.

Writes OUT/profile.jsonl (one row per variant and time, the trace included) and OUT/profile.md.
Needs warp-lang (MJX's `[warp]` extra) and, but for --device cpu, a CUDA GPU; a setting name is
`warp_accuracy`'s.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import re
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from warp_accuracy import MODES, SETTINGS, STIFFNESS, setting_list  # noqa: E402

from mjx_dlo.errors import InputError  # noqa: E402

AT = (1.0, 2.0, 4.0, 7.0)
"""Probe times [s] whose states are timed: descent, pads closing, drag, holding still."""

KERNEL_STEPS = 10
"""Uncaptured steps (at most; --steps if fewer) whose kernels are timed one by one on CUDA."""

KERNELS_SHOWN = 25
"""Kernels in profile.md's table (the heaviest by their mean over the probe times); all are in
profile.jsonl."""


VARIANTS = {  # the most telling first: a call that runs out of time still has them
    "scene": {},
    # MuJoCo Warp's own dense Newton factorization instead of mjx_dlo._warp_newton's structured one
    "dense_factorization": {"factorization": "dense"},
    # Diagnostics, not candidates: what the constraint solver and the contacts cost at all.
    "no_constraint": {"disable": "mjDSBL_CONSTRAINT"},
    "no_contact": {"disable": "mjDSBL_CONTACT"},
    # does float32 reach the scene's 1e-6 late (the CPU run says no: same iterations at 1e-4)?
    "tolerance_1e-4": {"scene": {"tolerance": 1e-4}},
    "iterations_16": {"scene": {"iterations": 16}},
    "iterations_4": {"scene": {"iterations": 4}},
    "ls_iterations_8": {"scene": {"ls_iterations": 8}},
    "no_graph_conditional": {"warp": {"graph_conditional": False}},
    "broadphase_sap_tile": {"warp": {"broadphase": "SAP_TILE"}},
    "solver_cg": {"scene": {"solver": "cg"}},
    "ls_iterations_50": {"scene": {"ls_iterations": 50}},
}
"""name -> changes: "scene" `Scene` fields (the model built by `scene.build_model`, as every run
builds it), "warp" MuJoCo Warp's own option fields, "disable" one of MuJoCo's disable bits,
"factorization" the Newton Hessian's (`Simulator`'s, whose default the others keep)."""


def warp_model(scene, changes: dict):
    """The MjModel of `scene` with a variant's changes, and MuJoCo Warp's model of it."""
    import dataclasses

    import mujoco
    from mujoco.mjx.third_party import mujoco_warp as mjw
    from mujoco.mjx.third_party.mujoco_warp._src import types

    from mjx_dlo import _warp_newton
    from mjx_dlo._warp_newton import FACTORIZATIONS
    from mjx_dlo.scene import build_model

    mjm = build_model(scene=dataclasses.replace(scene, **changes.get("scene", {})))
    if "disable" in changes:
        mjm.opt.disableflags |= int(getattr(mujoco.mjtDisableBit, changes["disable"]))
    _warp_newton.use(mjm, changes.get("factorization", FACTORIZATIONS[0]))
    m = mjw.put_model(mjm)
    for k, v in changes.get("warp", {}).items():
        setattr(m.opt, k, getattr(types.BroadphaseType, v) if k == "broadphase" else v)
    return mjm, m


def c_states(scene, at: tuple[float, ...]) -> dict[float, dict[str, np.ndarray]]:
    """MjData fields of the nine scripted episodes at each time in `at` (C engine)."""
    import jax

    from mjx_dlo.native import NativeSimulator

    fields = ("qpos", "qvel", "ctrl", "qfrc_applied", "qacc_warmstart", "eq_active")
    with jax.default_device(jax.devices("cpu")[0]):  # the C engine's JAX parts: no GPU round trips
        return _c_states(NativeSimulator(scene=scene), scene, at, fields)


def _c_states(native, scene, at, fields):
    from mjx_dlo import probes

    steps = {int(round(t * scene.control_hz)): t for t in at}
    states = {t: {f: [] for f in fields} for t in at}
    for mode in MODES:
        plan = probes.plan(mode, scene=scene)
        for e in STIFFNESS:
            data, ctl = native.reset(e, plan["q0"], plan["tcp0"], plan["pinned"])
            for k in range(1, max(steps) + 1):
                native.control_step(data, ctl, e, plan["actions"][k - 1])
                if k in steps:
                    for f in fields:
                        states[steps[k]][f].append(np.array(getattr(data, f)))
    return {t: {f: np.stack(v) for f, v in s.items()} for t, s in states.items()}


def _tile(x: np.ndarray, envs: int) -> np.ndarray:
    return np.resize(x, (envs,) + x.shape[1:])  # world w gets episode w % 9


def _flatten(trace: dict, prefix: str = "") -> dict[str, list[float]]:
    """EventTracer's nested {name: (times, sub)} as {"a/b": times} (ms)."""
    out = {}
    for name, (times, sub) in trace.items():
        path = f"{prefix}{name}"
        out[path] = list(times)
        out.update(_flatten(sub, path + "/"))
    return out


class _LaunchCounter:
    """Counts the kernel launches MuJoCo Warp issues while it is active (`wp.launch` and
    `wp.launch_tiled`, patched on the warp module): on a GPU each one is a node of the step's
    graph, with a fixed cost however little it does. With `timed` (Warp's CPU device, where a
    launch returns when its kernel is done) it also sums the host time and counts the launches
    per kernel (by its `key`)."""

    def __init__(self, wp, timed: bool = False):
        self._wp, self.count, self._timed = wp, 0, timed
        self.seconds: dict[str, float] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self):
        self._saved = {name: getattr(self._wp, name) for name in ("launch", "launch_tiled")}
        for name, f in self._saved.items():
            setattr(self._wp, name, self._counted(f))
        return self

    def _counted(self, f):
        def launch(kernel, *args, **kwargs):
            self.count += 1
            if not self._timed:
                return f(kernel, *args, **kwargs)
            t0 = time.perf_counter()
            try:
                return f(kernel, *args, **kwargs)
            finally:
                name = getattr(kernel, "key", str(kernel))
                self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
                self.counts[name] = self.counts.get(name, 0) + 1
        return launch

    def __exit__(self, *exc):
        for name, f in self._saved.items():
            setattr(self._wp, name, f)


class _HostEvents:
    """The `warp` module as MuJoCo Warp's EventTracer sees it, but with host-clock events: on
    Warp's CPU device, where kernels run synchronously in the caller and CUDA events do not
    exist, a scope's time is the host time between its two events."""

    class Event:
        def __init__(self, enable_timing: bool = True):
            self.t = None

    def __init__(self, wp):
        self._wp = wp

    def __getattr__(self, name):
        return getattr(self._wp, name)

    @staticmethod
    def record_event(event):
        event.t = time.perf_counter()

    @staticmethod
    def get_event_elapsed_time(beg, end) -> float:
        return (end.t - beg.t) * 1e3


def _kernel_key(name: str) -> str:
    """A kernel's name as `wp.timing_end` gives it ("forward kernel <key>_<hash>", from the CUDA
    function's mangled name) as its `key`, the name the CPU path records."""
    for prefix in ("forward kernel ", "backward kernel "):
        name = name.removeprefix(prefix)
    return re.sub(r"_[0-9a-f]{8}$", "", name.removesuffix("_cuda_kernel_forward"))


def _by_kernel(ms: dict[str, float], launches: dict[str, int], steps: int) -> dict:
    """Totals over `steps` steps as the row's per-step `kernels_ms` (the heaviest first) and
    `kernel_launch_counts`, in the same order."""
    order = sorted(ms, key=lambda k: -ms[k])
    return {"kernels_ms": {k: ms[k] / steps for k in order},
            "kernel_launch_counts": {k: launches.get(k, 0) / steps for k in order}}


def gpu_kernels(wp, load, step, steps: int) -> dict:
    """GPU ms and launches per step by kernel over `steps` uncaptured calls of `step` (after
    `load`), by Warp's CUDA activity timing (`wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)`:
    a CUDA event pair around each kernel launch, read at `wp.timing_end`). Uncaptured, the
    solver's loop runs from the host (a condition read back per iteration), so the kernels' sum
    is not the graph's step time: it leaves out the launch gaps, memsets and copies. Any failure
    is the row's `kernels_error`, not the row's end."""
    try:
        load()
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
        try:
            for _ in range(steps):
                step()
        finally:
            results = wp.timing_end()  # also pops the timing state after a failed step
        ms: dict[str, float] = {}
        launches: dict[str, int] = {}
        for r in results:
            if r.filter != wp.TIMING_KERNEL:
                continue
            k = _kernel_key(r.name)
            ms[k] = ms.get(k, 0.0) + float(r.elapsed)
            launches[k] = launches.get(k, 0) + 1
        if not ms:
            return {"kernels_error": f"no kernel launches timed over {steps} uncaptured steps"}
        return {**_by_kernel(ms, launches, steps), "kernel_steps": steps}
    except Exception as e:  # noqa: BLE001 - the rest of the row stands without it
        return {"kernels_error": f"{type(e).__name__}: {e}".strip()}


def warp_step(scene, changes: dict, state: dict, envs: int, steps: int, nconmax: int, njmax: int,
              kernels: bool = True) -> dict:
    """MuJoCo Warp's step from `state` (tiled): ms per step and per function. On a CUDA
    device the step is graph-captured and timed by CUDA events, as MuJoCo Warp's testspeed
    does; on Warp's CPU device it is called directly and timed by the host clock. Per kernel
    (`kernels_ms`, `kernel_launch_counts`, the heaviest first): on CUDA the GPU time of a few
    uncaptured steps (`gpu_kernels`, only with `kernels`: they cost steps of their own), on the
    CPU the host time of the timed steps."""
    import mujoco
    import warp as wp
    from mujoco.mjx.third_party import mujoco_warp as mjw
    from mujoco.mjx.third_party.mujoco_warp._src import warp_util

    mjm, m = warp_model(scene, changes)
    d = mjw.put_data(mjm, mujoco.MjData(mjm), nworld=envs, naconmax=envs * nconmax, njmax=njmax)
    cuda = wp.get_device().is_cuda

    def load():
        for f, x in state.items():
            arr = getattr(d, f)
            arr.assign(_tile(x, envs).astype(wp.dtype_to_numpy(arr.dtype)))
        wp.synchronize()

    def stepper():
        """A function that runs one step: a captured graph's launch on CUDA."""
        if not cuda:
            return lambda: mjw.step(m, d)
        with wp.ScopedCapture() as capture:
            mjw.step(m, d)
        return lambda: wp.capture_launch(capture.graph)

    load()
    mjw.step(m, d)  # compiles the kernels
    wp.synchronize()
    load()
    # Counted while the graph is captured (its conditional solver loop's body once) or, on the
    # CPU, over the timed steps (each with the iterations its slowest world took).
    with _LaunchCounter(wp, timed=not cuda) as launches:
        launch = stepper()
    if cuda:
        t0 = time.perf_counter()
        for _ in range(steps):
            launch()
        wp.synchronize()
        step_ms = (time.perf_counter() - t0) / steps * 1e3
    else:  # synchronous calls on a shared host: the median step, not the mean, resists the neighbours
        per = []
        with launches:
            for _ in range(steps):
                t0 = time.perf_counter()
                launch()
                per.append(time.perf_counter() - t0)
        step_ms = float(np.median(per)) * 1e3
    finite = bool(np.isfinite(d.qpos.numpy()).all())
    nefc = d.nefc.numpy()
    niter = d.solver_niter.numpy()

    load()
    times: dict[str, list[float]] = {}
    saved = warp_util.wp
    if not cuda:
        warp_util.wp = _HostEvents(wp)
    try:
        with warp_util.EventTracer() as tracer:
            launch = stepper()  # on CUDA the events are recorded into the graph, once
            for _ in range(steps):
                launch()
                wp.synchronize()
                if cuda:  # each launch re-records the graph's events: read them after each
                    for k, v in _flatten(tracer.trace()).items():
                        times.setdefault(k, []).extend(v)
            if not cuda:  # each call added its own events
                times = _flatten(tracer.trace())
    finally:
        warp_util.wp = saved
    # ms per step by function: the mean on CUDA, the median on the host (as step_ms)
    per_step = {k: float(np.sum(v)) / steps if cuda else float(np.median(v)) * len(v) / steps
                for k, v in times.items()}
    if not cuda:  # host ms per step by kernel (the mean over the timed steps)
        kernels = _by_kernel({k: v * 1e3 for k, v in launches.seconds.items()}, launches.counts, steps)
    elif kernels:  # each kernel's GPU time, from uncaptured steps (their own launches, not the graph's)
        kernels = gpu_kernels(wp, load, lambda: mjw.step(m, d), min(steps, KERNEL_STEPS))
    else:
        kernels = {}
    return {
        "step_ms": step_ms, "env_steps_per_s": envs / step_ms * 1e3,
        "simulated_s_per_wall_s": envs / step_ms * 1e3 * float(mjm.opt.timestep), "finite": finite,
        "nefc_mean": float(nefc.mean()), "nefc_max": int(nefc.max()),
        "solver_iterations_mean": float(np.mean(niter)), "solver_iterations_max": int(np.max(niter)),
        # the share of worlds that stopped at the limit: the batch's loop runs as long as its slowest
        "solver_at_limit": float(np.mean(niter >= mjm.opt.iterations)),
        "kernel_launches": launches.count if cuda else launches.count / steps,
        **kernels,
        "trace_ms": per_step,
    }


def _worlds(sim, state: dict, envs: int):
    """MJX data of `envs` worlds at `state` (tiled) and each world's stiffness [Pa]."""
    import jax.numpy as jnp

    from mjx_dlo import probes

    e = jnp.asarray(_tile(np.tile(np.asarray(STIFFNESS), len(MODES)), envs), jnp.float32)
    plan = probes.plan(2, scene=sim.scene)
    d = sim.batched["init"](e, plan["q0"], plan["tcp0"], plan["pinned"]).data
    return d.replace(**{f: jnp.asarray(_tile(x, envs), getattr(d, f).dtype)
                        for f, x in state.items() if f != "qfrc_applied"}), e


def _per_call_ms(f, *args, calls: int) -> float:
    """ms per call of a jitted `f` once compiled (one warm-up call)."""
    import jax

    jax.block_until_ready(f(*args))
    t0 = time.perf_counter()
    for _ in range(calls):
        out = f(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t0) / calls * 1e3


def bending_step(sim, state: dict, envs: int, steps: int) -> float:
    """ms per batched call of the rod's bending forces (`Simulator.bending_forces`, JAX)."""
    import jax

    data, e = _worlds(sim, state, envs)
    return _per_call_ms(jax.jit(jax.vmap(sim.bending_forces)), data, e, calls=steps)


@functools.cache
def _mjx_scan(sim, steps: int):
    """`steps` batched physics steps in one jitted scan, compiled once per simulator."""
    import jax

    @jax.jit
    def run(data, e):
        def body(d, _):
            return jax.vmap(sim.physics_step)(d, e), None
        return jax.lax.scan(body, data, None, length=steps)[0]
    return run


def mjx_step(sim, state: dict, envs: int, steps: int) -> float:
    """ms per physics step of MJX's whole `Simulator.physics_step` (bending + MuJoCo Warp via
    JAX's FFI), `steps` of them in one jitted scan, from `state`."""
    return _per_call_ms(_mjx_scan(sim, steps), *_worlds(sim, state, envs), calls=1) / steps


def _num(x: float) -> str:
    """Rates as read: thousands separated, three figures below ten (a CPU's)."""
    return f"{x:,.0f}" if x >= 10 else f"{x:.3g}"


def table(rows: list[dict]) -> str:
    """profile.md: per setting, step time per variant and time and the scene's split by function."""
    return "\n".join(_setting_table([r for r in rows if r["setting"] == s], s)
                     for s in dict.fromkeys(r["setting"] for r in rows))


def _setting_table(rows: list[dict], setting: str) -> str:
    lines = [f"### {setting} ({rows[0]['envs']} worlds, {rows[0]['device']})", "","| variant | t [s] | ms / step | env-steps/s | sim s / wall s | nefc mean / max "
             "| Newton iterations mean / max (worlds at the limit) | kernel launches | finite |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['variant']} | {r['t']} | {r['step_ms']:.3f} | {_num(r['env_steps_per_s'])} | "
                     f"{_num(r['simulated_s_per_wall_s'])} | {r['nefc_mean']:.0f} / {r['nefc_max']} | "
                     f"{r['solver_iterations_mean']:.2f} / {r['solver_iterations_max']} "
                     f"({100 * r.get('solver_at_limit', float('nan')):.1f} %) | "
                     f"{_num(r['kernel_launches']) if 'kernel_launches' in r else '-'} | {r['finite']} |")
    base = [r for r in rows if r["variant"] == "scene"]
    if base:
        names = sorted({k for r in base for k in r["trace_ms"]})  # tree order
        lines += ["", "MuJoCo Warp's functions, the scene's settings (ms per step under the EventTracer; "
                  "nested names include their children; on the CPU the parents also hold the tracer's "
                  "own host time, the leaves do not):", "",
                  "| function | " + " | ".join(f"t = {r['t']} s" for r in base) + " |",
                  "|---|" + "---|" * len(base)]
        for k in names:
            if k.count("/") > 3:  # deeper ones are in profile.jsonl
                continue
            lines.append(f"| {k} | " + " | ".join(f"{r['trace_ms'].get(k, 0):.3f}" for r in base) + " |")
        lines += _kernel_table(base)
        jax_rows = [r for r in base if "bending_ms" in r]
        if jax_rows:
            lines += ["", "| t [s] | MuJoCo Warp step [ms] | bending forces, JAX [ms] | MJX physics_step [ms] |",
                      "|---|---|---|---|"]
            for r in jax_rows:
                lines.append(f"| {r['t']} | {r['step_ms']:.3f} | {r['bending_ms']:.3f} | "
                             f"{r.get('mjx_step_ms', float('nan')):.3f} |")
    return "\n".join(lines) + "\n"


def _kernel_table(base: list[dict]) -> list[str]:
    """profile.md's lines for the scene rows' `kernels_ms`: the `KERNELS_SHOWN` heaviest kernels
    by their mean over the probe times (a time without the kernel counts 0), and their sum."""
    timed = [r for r in base if r.get("kernels_ms")]
    lines = []
    if timed:
        mean = {}
        for r in timed:
            for k, v in r["kernels_ms"].items():
                mean[k] = mean.get(k, 0.0) + v / len(timed)
        top = sorted(mean, key=lambda k: -mean[k])[:KERNELS_SHOWN]
        gpu = [r for r in timed if "kernel_steps" in r]  # CUDA's: timed by CUDA events
        how = ("GPU time of uncaptured launches (each kernel between CUDA events, over "
               f"{gpu[0]['kernel_steps']} steps called directly, not through the step's graph: "
               "their sum leaves out the launch gaps, memsets and copies, so it can differ from "
               "the graph's step time)" if gpu else
               "host time on Warp's CPU device, where a launch returns when its kernel is done")
        lines += ["", f"MuJoCo Warp's kernels (the scene's settings, ms per step, top {KERNELS_SHOWN}; "
                  f"{how}; all of them, and launches per step, in profile.jsonl):", "",
                  "| kernel | " + " | ".join(f"t = {r['t']} s" for r in timed) + " |",
                  "|---|" + "---|" * len(timed)]
        for k in top:
            lines.append(f"| {k} | " + " | ".join(f"{r['kernels_ms'].get(k, 0):.3f}" for r in timed) + " |")
        lines.append("| sum of all kernels | "
                     + " | ".join(f"{sum(r['kernels_ms'].values()):.3f}" for r in timed) + " |")
    for r in base:
        if r.get("kernels_error"):
            lines += ["", f"Kernel timing failed at t = {r['t']} s: {r['kernels_error']}"]
    return lines


def main(argv=None) -> int:
    from mjx_dlo.cli import UsageError, _Parser, _positive

    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("--settings", type=setting_list(SETTINGS), default=["explicit_1ms"],
                   help=f"comma-separated, of {', '.join(SETTINGS)}")
    p.add_argument("--envs", type=_positive(int), default=4096)
    p.add_argument("--steps", type=_positive(int), default=50, help="graph launches timed per variant and time")
    p.add_argument("--at", type=_times, default=AT, help="probe times [s] whose C-engine states are timed")
    p.add_argument("--variants", type=setting_list(VARIANTS), default=list(VARIANTS),
                   help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--mjx", action="store_true", help="also time MJX's whole physics_step from the same states")
    p.add_argument("--device", choices=("cuda", "cpu"), default="cuda",
                   help="cpu: MuJoCo Warp's CPU device, host-timed: the work by function, not GPU time")
    try:
        args = p.parse_args(argv)
        import jax

        if args.device == "cuda" and jax.default_backend() != "gpu":
            raise InputError("warp_profile needs a CUDA GPU (MuJoCo Warp's CUDA graphs and events), "
                             "or --device cpu")
        if args.device == "cpu" and args.mjx:
            raise InputError("--mjx times MJX's Warp step through JAX on the GPU: not with --device cpu")
        if args.device == "cpu":
            import importlib.util

            if importlib.util.find_spec("warp") is None:
                raise InputError("--device cpu needs warp-lang (pip install 'mujoco-mjx[warp]')")
    except (UsageError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    profile(args.out, args.settings, args.envs, args.steps, args.at, args.variants, args.mjx, args.device)
    return 0


def _times(text: str) -> tuple[float, ...]:
    """An argparse type: comma-separated probe times inside the episode."""
    from mjx_dlo.config import PROBE

    try:
        times = tuple(float(t) for t in text.split(",") if t)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of times: {text!r}") from None
    if not times or not all(0 < t <= PROBE.duration for t in times):
        raise argparse.ArgumentTypeError(f"times must lie in (0, {PROBE.duration}] s: {text!r}")
    return times


def profile(out: str, settings: list[str], envs: int, steps: int, at: tuple[float, ...], variants: list[str],
            mjx: bool, device: str = "cuda") -> list[dict]:
    import jax
    import warp as wp

    from mjx_dlo.sim import Simulator

    os.makedirs(out, exist_ok=True)
    wp.set_device("cpu" if device == "cpu" else "cuda:0")
    # On the CPU the JAX side runs MJX's JAX implementation (its bending forces are the same code).
    impl = "jax" if device == "cpu" else "warp"
    name_device = str(jax.devices()[0]) if device == "cuda" else f"warp cpu ({os.cpu_count()} cores)"
    rows = []
    for name in settings:
        scene = SETTINGS[name].scene()
        t0 = time.perf_counter()
        states = c_states(scene, at)
        print(f"{name}: C states at {at} s in {time.perf_counter() - t0:.1f} s", flush=True)
        sim = Simulator(impl=impl, scene=scene, nworld=envs)
        for variant in variants:
            for t in at:
                # profile.md tabulates the scene's kernels only: the GPU's extra steps for it alone
                r = warp_step(scene, VARIANTS[variant], states[t], envs, steps,
                              sim.contacts_per_world(), sim.constraints_per_world(), kernels=variant == "scene")
                row = {"setting": name, "variant": variant, "t": t, "envs": envs, "steps": steps,
                       "device": name_device, **r}
                if variant == "scene":
                    row["bending_ms"] = bending_step(sim, states[t], envs, steps)
                    if mjx:
                        row["mjx_step_ms"] = mjx_step(sim, states[t], envs, steps)
                print(json.dumps({k: v for k, v in row.items()
                                  if k not in ("trace_ms", "kernels_ms", "kernel_launch_counts")}), flush=True)
                rows.append(row)
                with open(os.path.join(out, "profile.jsonl"), "a") as f:
                    f.write(json.dumps(row) + "\n")
            with open(os.path.join(out, "profile.md"), "w") as f:
                f.write(table(rows))
    return rows


if __name__ == "__main__":
    sys.exit(main())
