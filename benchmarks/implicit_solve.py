"""Cost of the rod's bending step under vmap over many environments, explicit against the
linearly implicit variants, on whatever device jax runs on (meant for the GPU).

Imports `mjx_dlo/rod.py` by path (it needs only jax), so it runs on a machine without
mujoco or brax. One JSON line per (variant, envs): microseconds per batched call.

    [VARIANTS=a,b] [HLO_DIR=DIR] python benchmarks/implicit_solve.py [ENVS ...]

VARIANTS picks some of `VARIANTS`; HLO_DIR also saves each compiled variant's optimised HLO
(`python benchmarks/hlo_launches.py DIR/NAME_ENVS.hlo.txt` counts its kernel launches).
Exit status 1 when a variant's force disagrees with the dense solve's (its time is still printed).
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

_spec = importlib.util.spec_from_file_location("rod", os.path.join(os.path.dirname(__file__), "..", "mjx_dlo", "rod.py"))
rod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(rod)

N, L, R = 48, 0.02, 0.0075
I = np.pi * R**4 / 4
REST = jnp.full(N, L)
MASSES = jnp.full(N + 1, 1000.0 * np.pi * R**2 * L).at[jnp.array([0, N])].multiply(0.5)
BETA, H = 2e-4, 2e-3


AGREEMENT = 1e-5
"""Largest relative difference (against the force's size) from the dense LU solve at which a
variant counts as the same solve: float32 rounding is ~3e-7 here (one H200, 2026-12-19)."""


def _dense_solve(x, v, ei, cholesky: bool):
    g, band = rod.banded_hessian(x, ei, REST)
    kv = rod.band_matvec(band, v)
    f = -(g + BETA * kv)
    a = jnp.diag(jnp.repeat(MASSES, 3)) + (H * H + H * BETA) * rod.band_to_dense(band)
    rhs = (H * (f - H * kv)).reshape(-1)
    if cholesky:
        dv = jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(a), rhs)
    else:
        dv = jnp.linalg.solve(a, rhs)
    return MASSES[:, None] * dv.reshape(-1, 3) / H


def _library_blocks(x, v, ei):
    """Block Thomas with jnp.linalg.solve for each 6 x 6 block instead of the unrolled one."""
    original = rod._solve_small
    rod._solve_small = jnp.linalg.solve
    try:
        return rod.implicit_bending_forces(x, v, ei, REST, BETA, MASSES, H)
    finally:
        rod._solve_small = original


def _product_band(x, ei, rest):
    """grad V and the exact band as `rod.banded_hessian` made them until 2026-12-21: 15
    Hessian-vector products of autodiff, vertices coloured by i mod 5 (no two of a colour
    within 2 of each other), one product per colour and axis, so every row of a product
    holds exactly one column of its band."""
    n1, width = x.shape[0], 2 * rod.BAND + 1
    colour = jnp.arange(n1) % width
    tangents = (colour[None, :, None, None] == jnp.arange(width)[:, None, None, None]) * jnp.eye(3)[None, None]
    tangents = tangents.transpose(0, 3, 1, 2).reshape(width * 3, n1, 3).astype(x.dtype)  # (15, n+1, 3)
    g, hvp = jax.linearize(lambda y: jax.grad(rod.bending_energy)(y, ei, rest), x)
    products = jax.vmap(hvp)(tangents).reshape(width, 3, n1, 3)  # [colour, column axis, row, row axis]
    rows = jnp.arange(n1)[:, None]
    cols = rows + jnp.arange(width)[None, :] - rod.BAND  # (n+1, 5)
    picked = products[cols % width, :, rows, :]  # (n+1, 5, column axis, row axis)
    valid = ((cols >= 0) & (cols < n1))[..., None, None]
    return g, jnp.where(valid, picked.swapaxes(-1, -2), 0.0)


def _with_product_band(x, v, ei):
    """The implicit force (block Thomas) with `_product_band` for the band."""
    original = rod.banded_hessian
    rod.banded_hessian = _product_band
    try:
        return rod.implicit_bending_forces(x, v, ei, REST, BETA, MASSES, H)
    finally:
        rod.banded_hessian = original


def _warp_inputs(x, v, ei):
    """All the implicit force with the Warp solve computes in JAX before its kernel: the band,
    the right-hand side and the pair blocks the kernel reads. implicit_warp's time less this one
    is the kernel's and the effective force's: the split that says what fusing the rest into the
    kernel could save (on one H100 the whole force took 3.16 ms at 32,768 worlds, the band alone
    1.08, 2026-12-21)."""
    g, band = rod.banded_hessian(x, ei, REST)
    kv = rod.band_matvec(band, v)
    f = -(g + BETA * kv)
    diag, lower = rod._pair_blocks(MASSES, H * H + H * BETA, band)
    return diag, lower, rod._to_pairs(H * (f - H * kv), diag.shape[0])


VARIANTS = {
    "explicit": lambda x, v, ei: rod.bending_forces(x, v, ei, REST, BETA),
    "hessian_only": lambda x, v, ei: rod.banded_hessian(x, ei, REST)[1],
    "hessian_products_only": lambda x, v, ei: _product_band(x, ei, REST)[1],
    "gauss_newton_only": lambda x, v, ei: rod.gauss_newton_band(x, ei, REST)[1],
    "implicit_block_thomas": lambda x, v, ei: rod.implicit_bending_forces(x, v, ei, REST, BETA, MASSES, H),
    "implicit_cyclic_reduction": lambda x, v, ei: rod.implicit_bending_forces(x, v, ei, REST, BETA, MASSES, H,
                                                                              solver="cyclic_reduction"),
    "implicit_warp": lambda x, v, ei: rod.implicit_bending_forces(x, v, ei, REST, BETA, MASSES, H, solver="warp"),
    "implicit_warp_inputs": _warp_inputs,
    "implicit_warp_fused": lambda x, v, ei: rod.implicit_bending_forces(x, v, ei, REST, BETA, MASSES, H,
                                                                        solver="warp_fused"),
    "implicit_gauss_newton": lambda x, v, ei: rod.implicit_bending_forces(x, v, ei, REST, BETA, MASSES, H,
                                                                          "gauss_newton"),
    "implicit_block_thomas_lu": _library_blocks,
    "implicit_block_thomas_products": _with_product_band,
    "implicit_dense_lu": lambda x, v, ei: _dense_solve(x, v, ei, False),
    "implicit_dense_cholesky": lambda x, v, ei: _dense_solve(x, v, ei, True),
}


def states(envs: int, key=jax.random.key(0)):
    s = jnp.arange(N + 1) * L
    amp = 0.02 * jax.random.uniform(key, (envs, 1))
    x = jnp.stack([0.5 + amp * jnp.sin(3 * s / 0.96)[None], jnp.broadcast_to(s - 0.48, (envs, N + 1)),
                   jnp.full((envs, N + 1), 0.0075)], axis=-1)
    v = 0.01 * jax.random.normal(key, (envs, N + 1, 3))
    ei = I * 10.0 ** jax.random.uniform(key, (envs,), minval=4.0, maxval=6.0)
    return x, v, ei


def time_variant(name: str, envs: int, repeats: int = 50) -> dict:
    x, v, ei = states(envs)
    t0 = time.perf_counter()
    fn = jax.jit(jax.vmap(VARIANTS[name])).lower(x, v, ei).compile()
    jax.block_until_ready(fn(x, v, ei))
    compile_s = time.perf_counter() - t0
    if os.environ.get("HLO_DIR"):  # the optimised HLO, for benchmarks/hlo_launches.py
        with open(os.path.join(os.environ["HLO_DIR"], f"{name}_{envs}.hlo.txt"), "w") as f:
            f.write(fn.as_text())
    t0 = time.perf_counter()
    for _ in range(repeats):
        out = fn(x, v, ei)
    jax.block_until_ready(out)
    us = (time.perf_counter() - t0) / repeats * 1e6
    return {"variant": name, "envs": envs, "us_per_call": us, "ns_per_env": us * 1e3 / envs,
            "compile_s": compile_s, "device": str(jax.devices()[0])}


if __name__ == "__main__":
    sizes = [int(a) for a in sys.argv[1:]] or [1024, 4096, 16384]
    names = [n for n in VARIANTS if n in os.environ.get("VARIANTS", ",".join(VARIANTS)).split(",")]
    # Agreement of the variants on one batch, before timing them.
    x, v, ei = states(8)
    ref = jax.vmap(VARIANTS["implicit_dense_lu"])(x, v, ei)
    wrong = []
    for n in ("implicit_block_thomas", "implicit_cyclic_reduction", "implicit_warp", "implicit_warp_fused",
              "implicit_block_thomas_lu", "implicit_block_thomas_products", "implicit_dense_cholesky"):
        if n.startswith("implicit_warp") and n not in names:  # the variants that need Warp (and mjx_dlo on the path)
            continue
        err = float(jnp.abs(jax.vmap(VARIANTS[n])(x, v, ei) - ref).max() / jnp.abs(ref).max())
        agrees = err < AGREEMENT
        print(json.dumps({"check": n, "max_rel_diff_to_dense_lu": err, "agrees": agrees}), flush=True)
        if not agrees:
            wrong.append(n)
    for envs in sizes:
        for name in names:
            print(json.dumps(time_variant(name, envs)), flush=True)
    if wrong:  # timed all the same, but a wrong solve's time is no evidence: say so in the status
        print(f"implicit_solve.py: {', '.join(wrong)} disagree with the dense solve", file=sys.stderr)
        sys.exit(1)
