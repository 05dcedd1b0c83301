"""The implicit bending step's block tridiagonal solve as one Warp kernel (`rod.SOLVERS`' "warp").

`rod.solve_banded` eliminates M + a K over 25 vertex pairs (6 x 6 blocks). In JAX the block
Thomas recursion is two 25-trip `lax.scan`s, and vmapped over the worlds it compiles to ~1,100
kernel launches per physics step: 1.4 ms of a 4,096-world step on one H200, the largest piece
of a step outside MuJoCo Warp (README, "MuJoCo Warp's step on the GPU"). Here the same
recursion runs in one kernel, one thread per world, launched through Warp's JAX FFI
(`warp.jax_kernel`, which works on Warp's CPU and CUDA devices, inside jit
and inside the CUDA graphs XLA builds).

The FFI call knows nothing of `vmap`, so the solve is a `jax.custom_batching.custom_vmap`
function of explicitly batched blocks (worlds first): a `vmap` over it folds the new batch axis
into the worlds and calls it again, so any nesting of vmaps ends in one launch over all worlds.
Derivatives go through `jax.lax.custom_linear_solve` (in `rod.solve_banded`), which
differentiates the matrix-vector product and calls this solve again on tangents, never
differentiating the kernel itself. The kernel is float32 only, the simulator's precision.
"""


import functools

import jax
import jax.numpy as jnp

BLOCK = 6
"""Rows of a block: one vertex pair of 3 dofs each."""
THREADS_PER_BLOCK = 64
"""CUDA threads per block: one thread per world, so 4,096 worlds fill 64 of a GPU's ~130
multiprocessors where Warp's default 256 would leave most of them idle."""


@functools.cache
def _solver():
    """The Warp kernel and its JAX wrapper, built on first use (importing Warp is slow)."""
    import warp as wp

    mat = wp.types.matrix(shape=(BLOCK, BLOCK), dtype=wp.float32)
    vec = wp.types.vector(length=BLOCK, dtype=wp.float32)

    @wp.func
    def solve_into(s: mat, u: mat, r: vec):
        """s^{-1} [u | r] by Gaussian elimination without pivoting (s is positive definite,
        a Schur complement of M + a K); s, u and r are this thread's copies."""
        # Every range is constant, so Warp unrolls the loops and the entries stay in registers.
        for p in range(BLOCK):
            inv = 1.0 / s[p, p]
            for i in range(BLOCK):
                if i > p:
                    f = s[i, p] * inv
                    for j in range(BLOCK):
                        if j > p:
                            s[i, j] = s[i, j] - f * s[p, j]
                        u[i, j] = u[i, j] - f * u[p, j]
                    r[i] = r[i] - f * r[p]
        for ii in range(BLOCK):
            i = BLOCK - 1 - ii
            inv = 1.0 / s[i, i]
            for j in range(BLOCK):
                acc = u[i, j]
                for k in range(BLOCK):
                    if k > i:
                        acc = acc - s[i, k] * u[k, j]
                u[i, j] = acc * inv
            acc = r[i]
            for k in range(BLOCK):
                if k > i:
                    acc = acc - s[i, k] * r[k]
            r[i] = acc * inv
        return u, r

    @wp.kernel(enable_backward=False, module="unique")
    def thomas(diag: wp.array2d(dtype=mat), lower: wp.array2d(dtype=mat), rhs: wp.array2d(dtype=vec),
               x: wp.array2d(dtype=vec), c: wp.array2d(dtype=mat)):
        """x[w] solves lower[p] x[p-1] + diag[p] x[p] + lower[p+1]^T x[p+1] = rhs[p] (lower[0]
        = 0); c[w] is the recursion's C_p = S_p^{-1} U_p, kept for the back substitution (x
        holds d_p until then)."""
        w = wp.tid()
        pairs = diag.shape[1]
        c_prev = mat()
        d_prev = vec()
        for p in range(pairs):
            lp = lower[w, p]
            s = diag[w, p] - lp * c_prev
            u = mat()
            if p + 1 < pairs:
                u = wp.transpose(lower[w, p + 1])
            cp, dp = solve_into(s, u, rhs[w, p] - lp * d_prev)
            c[w, p] = cp
            x[w, p] = dp
            c_prev = cp
            d_prev = dp
        x_next = vec()
        for q in range(pairs):
            p = pairs - 1 - q
            xp = x[w, p] - c[w, p] * x_next
            x[w, p] = xp
            x_next = xp

    return wp.jax_kernel(thomas, num_outputs=2, block_dim=THREADS_PER_BLOCK)


@jax.custom_batching.custom_vmap
def thomas_worlds(diag: jax.Array, lower: jax.Array, rhs: jax.Array) -> jax.Array:
    """x (W, P, 6) for W worlds' block tridiagonal systems: diag, lower (W, P, 6, 6) float32 as
    `rod._pair_blocks` makes them (lower[:, 0] = 0, the super-diagonal lower[:, p+1]^T), rhs
    (W, P, 6)."""
    worlds, pairs = rhs.shape[:2]
    # One thread per world: left to itself, `jax_kernel` launches over the first argument's
    # whole (W, P) shape, and `wp.tid()` gives each of a world's P threads the same w, so P
    # threads raced through one world's recursion (on the GPU, 0.54 relative error against a
    # dense solve on one H200, README; on the CPU they run one after another and agree).
    x, _ = _solver()(diag, lower, rhs, launch_dims=(worlds,), output_dims=(worlds, pairs))
    return x


@thomas_worlds.def_vmap
def _thomas_worlds_vmap(axis_size: int, in_batched, diag, lower, rhs):
    args = [a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip((diag, lower, rhs), in_batched)]
    worlds = args[0].shape[1]
    folded = [a.reshape((axis_size * worlds,) + a.shape[2:]) for a in args]
    return thomas_worlds(*folded).reshape(axis_size, worlds, -1, BLOCK), True


def thomas(diag: jax.Array, lower: jax.Array, rhs: jax.Array) -> jax.Array:
    """x (P, 6) of one world's system (`thomas_worlds` without the world axis): under vmap, one
    kernel launch for all worlds."""
    if diag.dtype != jnp.float32:
        raise TypeError(f"the Warp bending solve is float32 only, got {diag.dtype}")
    return thomas_worlds(diag[None], lower[None], rhs[None])[0]
