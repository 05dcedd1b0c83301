"""XLA:CPU's two code generators on this project's CPU work (mjx_dlo._xla): the controller's
solve, a whole C-engine episode, and MJX's full-scene control step, each compiled with XLA's
default fusion emitters and with its classic emitters (per computation, jax.jit's
compiler_options), in one process so that the ratios are of one machine.

    python benchmarks/cpu_emitters.py OUT.json [--skip-mjx]

MJX part: a batch of two (E = 1e4, 1e6; Mode 2 on the 1.2 s SHORT_PROBE) timed per control
step under both, and a batch of one at E = 1e6 stepped through the probe under both, with the
largest |qpos| reached (measured 2026-12-15 with MJX 3.17's own solver: it diverged when the
fingers close, under either emitter; that was the solver's line search, and importing
mjx_dlo.sim now gives MJX 4.1's solver, see mjx_dlo._mjx_fix and benchmarks/mjx_solver.py).
Times are of whatever CPU runs it.
"""

from __future__ import annotations

import argparse
import functools
import json
import time

import jax
import jax.numpy as jnp

from mjx_dlo import _xla, controller, probes
from mjx_dlo.config import SHORT_PROBE
from mjx_dlo.native import NativeSimulator

CLASSIC = _xla.CLASSIC_EMITTERS  # whatever the jaxlib: measuring it is the point


def _timed(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))
    t0 = time.perf_counter()
    for _ in range(repeats):
        jax.block_until_ready(fn(*args))
    return (time.perf_counter() - t0) / repeats


def _compile(fn, args, options):
    t0 = time.perf_counter()
    compiled = jax.jit(fn, compiler_options=options).lower(*args).compile()
    return compiled, time.perf_counter() - t0


def controller_rows() -> dict:
    kin = controller.arm_kinematics()
    command = functools.partial(controller.command, kin)
    plan = probes.plan(2)
    args = (jnp.asarray(plan["tcp0"], jnp.float32), jnp.asarray(plan["q0"], jnp.float32),
            jnp.asarray([1.0, 0.01, 0.0, -0.01], jnp.float32))
    out = {}
    for name, options in (("default", None), ("classic", CLASSIC)):
        compiled, compile_s = _compile(command, args, options)
        out[name] = {"compile_s": compile_s, "command_ms": 1e3 * _timed(compiled, *args, repeats=20)}
    return out


def native_rows() -> dict:
    """An 8 s Mode-2 episode in the C engine with the controller compiled either way."""
    out = {}
    for name, options in (("default", None), ("classic", CLASSIC)):
        sim = NativeSimulator()
        sim._command = jax.jit(functools.partial(controller.command, sim.kinematics),
                               compiler_options=options)
        sim.run(2, 1e4)  # compiles
        t0 = time.perf_counter()
        sim.run(2, 1e6)
        out[name] = {"episode_s": time.perf_counter() - t0}
    return out


def mjx_rows() -> dict:
    from mjx_dlo.sim import Simulator

    sim = Simulator(impl="jax", probe=SHORT_PROBE)
    plan = probes.plan(2, probe=SHORT_PROBE)
    actions = jnp.asarray(plan["actions"], jnp.float32)
    step = jax.vmap(sim.step)
    out = {}
    for name, options in (("default", None), ("classic", CLASSIC)):
        row = {}
        for stiffness in ([1e4, 1e6], [1e6]):
            e = jnp.asarray(stiffness, jnp.float32)
            state = sim.batched["init"](e, plan["q0"], plan["tcp0"], plan["pinned"])
            compiled, compile_s = _compile(step, (state, jnp.zeros((len(stiffness), 4))), options)
            state = compiled(state, jnp.zeros((len(stiffness), 4)))  # settle
            largest, t0 = 0.0, time.perf_counter()
            for k in range(actions.shape[0] - 1):
                state = compiled(state, jnp.broadcast_to(actions[k], (len(stiffness), 4)))
                largest = max(largest, float(jnp.abs(state.data.qpos).max()))
            seconds = time.perf_counter() - t0
            row[f"batch{len(stiffness)}"] = {
                "compile_s": compile_s, "control_step_s": seconds / (actions.shape[0] - 1),
                "env_steps_per_s": len(stiffness) * (actions.shape[0] - 1) * sim.scene.substeps / seconds,
                "max_abs_qpos": largest, "finite": bool(jnp.isfinite(state.data.qpos).all())}
        out[name] = row
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out")
    parser.add_argument("--skip-mjx", action="store_true", help="only the controller and the C engine")
    args = parser.parse_args(argv)
    report = {"jax": jax.__version__, "classic_jit_options": _xla.classic_options(),
              "controller": controller_rows(), "native": native_rows()}
    print(json.dumps(report), flush=True)
    if not args.skip_mjx:
        report["mjx"] = mjx_rows()
    with open(args.out, "w") as f:
        json.dump(report, f, indent=1)
    print(json.dumps(report))


if __name__ == "__main__":
    main()
