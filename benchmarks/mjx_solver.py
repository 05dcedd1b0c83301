"""MJX 3.17's own constraint solver against the vendored 4.1 one (mjx_dlo._mjx_fix), each under
XLA:CPU's default and classic emitters, on the episodes where 3.17's diverged: Mode 2 on the
1.2 s SHORT_PROBE, a batch of one at E = 1e6 and a batch of two at E = 1e4, 1e6, compared with
MuJoCo's C engine (float64) on the same plan.

    python benchmarks/mjx_solver.py OUT.json

Per run: the largest |qpos| reached, the largest difference of a tracked node's displacement
(any coordinate) from C's over the episode, and control-step throughput (of whatever CPU runs
it; ratios only).
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
from mujoco.mjx._src import solver as installed_solver

from mjx_dlo import _mjx_fix, _mjx_solver, _xla, probes
from mjx_dlo.config import SHORT_PROBE
from mjx_dlo.native import NativeSimulator
from mjx_dlo.sim import Simulator

SOLVERS = {"mjx_3.17": installed_solver, "vendored_4.1": _mjx_solver}
EMITTERS = {"default": None, "classic": _xla.CLASSIC_EMITTERS}
BATCHES = ([1e6], [1e4, 1e6])


def c_features(plan: dict) -> dict[float, np.ndarray]:
    native = NativeSimulator(probe=SHORT_PROBE)
    return {e: native.episode(e, **plan)["features"] for e in sorted({e for b in BATCHES for e in b})}


def mjx_run(sim: Simulator, plan: dict, stiffness: list[float], options) -> dict:
    actions = jnp.asarray(plan["actions"], jnp.float32)
    b = len(stiffness)
    state = sim.batched["init"](jnp.asarray(stiffness, jnp.float32), plan["q0"], plan["tcp0"], plan["pinned"])
    t0 = time.perf_counter()
    step = jax.jit(jax.vmap(sim.step), compiler_options=options).lower(state, jnp.zeros((b, 4))).compile()
    compile_s = time.perf_counter() - t0
    state = sim.batched["mark_rest"](step(state, jnp.zeros((b, 4))))  # reset: settle, then t = 0
    feats, largest = [np.asarray(sim.batched["observe"](state)[0])], 0.0
    t0 = time.perf_counter()
    for k in range(actions.shape[0] - 1):
        state = step(state, jnp.broadcast_to(actions[k], (b, 4)))
        largest = max(largest, float(jnp.abs(state.data.qpos).max()))
        feats.append(np.asarray(sim.batched["observe"](state)[0]))
    seconds = time.perf_counter() - t0
    return {"compile_s": compile_s, "env_steps_per_s": b * (actions.shape[0] - 1) * sim.scene.substeps / seconds,
            "max_abs_qpos": largest, "features": np.stack(feats, axis=1)}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out")
    args = parser.parse_args(argv)
    plan = probes.plan(2, probe=SHORT_PROBE)
    reference = c_features(plan)
    sim = Simulator(impl="jax", probe=SHORT_PROBE)
    rows = []
    try:
        for solver_name, solver in SOLVERS.items():
            _mjx_fix.use(solver)
            for emit_name, options in EMITTERS.items():
                for stiffness in BATCHES:
                    run = mjx_run(sim, plan, stiffness, options)
                    feats = run.pop("features")
                    err = [float(np.abs(feats[i] - reference[e]).max()) for i, e in enumerate(stiffness)]
                    row = {"solver": solver_name, "emitters": emit_name, "stiffness": stiffness,
                           "max_feature_error_vs_c_m": err, **run}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    finally:
        _mjx_fix.install()
    with open(args.out, "w") as f:
        json.dump({"jax": jax.__version__, "probe": "SHORT_PROBE", "mode": 2, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
