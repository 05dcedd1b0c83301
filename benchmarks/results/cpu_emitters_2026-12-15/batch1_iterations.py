"""The script behind batch1_iterations.jsonl (run from the repo root, 2026-12-15): MJX's JAX
implementation, a batch of one Mode-2 episode at E = 1e6 on SHORT_PROBE, with 8 / 16 / 50 Newton
iterations (classic emitters) and 8 (default emitters): the largest |qpos| after each control
step. All four diverge at the fifth step, the 16 and 50 runs bit for bit as the 8. Run with MJX 3.17's
own solver: the line search's NaN (mjx_dlo._mjx_fix); importing mjx_dlo.sim now installs 4.1's."""
import dataclasses, sys, json, numpy as np, jax, jax.numpy as jnp
from mjx_dlo import probes
from mjx_dlo.config import SHORT_PROBE, SCENE
from mjx_dlo.sim import Simulator
CLASSIC = {"xla_cpu_use_fusion_emitters": False}
plan = probes.plan(2, probe=SHORT_PROBE)
actions = jnp.asarray(plan["actions"], jnp.float32)
for iters, ls in ((8, 20), (16, 20), (50, 50)):
  for emit in ("classic", "default"):
    if emit == "default" and iters != 8: continue
    sim = Simulator(impl="jax", probe=SHORT_PROBE, scene=dataclasses.replace(SCENE, iterations=iters, ls_iterations=ls))
    e = jnp.asarray([1e6], jnp.float32)
    state = sim.batched["init"](e, plan["q0"], plan["tcp0"], plan["pinned"])
    low = jax.jit(jax.vmap(sim.step)).lower(state, jnp.zeros((1, 4)))
    step = low.compile(compiler_options=CLASSIC) if emit == "classic" else low.compile()
    state = step(state, jnp.zeros((1, 4)))
    big = []
    for k in range(actions.shape[0] - 1):
        state = step(state, actions[None, k]); big.append(round(float(jnp.abs(state.data.qpos).max()), 3))
    print(json.dumps({"iterations": iters, "ls_iterations": ls, "emitters": emit, "max_abs_qpos_per_step": big}), flush=True)
