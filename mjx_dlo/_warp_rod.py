"""The implicit bending step in Warp kernels: its block tridiagonal solve (`rod.SOLVERS`' "warp")
and, at the end of this module, the whole implicit force (`rod.SOLVERS`' "warp_fused").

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
def _blocks():
    """The 6 x 6 block and 6-vector types and the block elimination both kernels share, built on
    first use (importing Warp is slow)."""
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

    return mat, vec, solve_into


@functools.cache
def _solver():
    """The Thomas kernel and its JAX wrapper, built on first use."""
    import warp as wp

    mat, vec, solve_into = _blocks()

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


def _fold_worlds(fn):
    """A `custom_vmap` rule for fn (worlds-first arguments and result): the new batch axis is
    folded into the worlds (unbatched arguments broadcast), fn runs once, the result unfolds."""
    def rule(axis_size: int, in_batched, *args):
        args = [a if b else jnp.broadcast_to(a, (axis_size,) + a.shape) for a, b in zip(args, in_batched)]
        worlds = args[0].shape[1]
        out = fn(*[a.reshape((axis_size * worlds,) + a.shape[2:]) for a in args])
        return out.reshape(axis_size, worlds, *out.shape[1:]), True

    return rule


thomas_worlds.def_vmap(_fold_worlds(thomas_worlds))


def thomas(diag: jax.Array, lower: jax.Array, rhs: jax.Array) -> jax.Array:
    """x (P, 6) of one world's system (`thomas_worlds` without the world axis): under vmap, one
    kernel launch for all worlds."""
    if diag.dtype != jnp.float32:
        raise TypeError(f"the Warp bending solve is float32 only, got {diag.dtype}")
    return thomas_worlds(diag[None], lower[None], rhs[None])[0]


# -- the whole implicit force in one kernel ---------------------------------------------------
#
# With the "warp" solve, the kernel is a quarter of the force's time on the GPU: the band, K v,
# the right-hand side and the pair blocks around it are XLA kernels of their own, 2.56 of
# 3.34 ms per call at 32,768 worlds on one H200 (2026-12-21, `benchmarks/implicit_solve.py`'s
# implicit_warp_inputs). "warp_fused" computes them in the same thread as the recursion: the
# closed-form band of `rod.banded_hessian` hinge by hinge, then `rod.implicit_bending_forces`'
# right-hand side and `rod._pair_blocks`' blocks pair by pair as the recursion reaches them.
# The kernel's scratch (band, C_p, d_p) is laid out worlds last, so that a warp's 32 threads
# touch 32 neighbouring entries rather than 32 places a world's whole scratch apart.

FORCE_PARAMS = ("bending_stiffness", "damping", "timestep", "theta", "gamma")
"""The implicit force's scalars, in the order `implicit_forces_worlds` takes them."""


@functools.cache
def _fused():
    """The fused kernel and its JAX wrapper, built on first use."""
    import warp as wp

    mat, vec, solve_into = _blocks()

    @wp.func
    def chain(fpp: float, fqq: float, fpq: float, px: wp.vec3, py: wp.vec3, qx: wp.vec3, qy: wp.vec3):
        return fpp * wp.outer(px, py) + fqq * wp.outer(qx, qy) + fpq * (wp.outer(px, qy) + wp.outer(qx, py))

    @wp.func
    def add_block(band: wp.array2d(dtype=wp.mat33), row: int, d: int, w: int, m: wp.mat33):
        band[row * 5 + d, w] = band[row * 5 + d, w] + m

    @wp.func
    def entry(band: wp.array2d(dtype=wp.mat33), n1: int, row: int, d: int, w: int):
        """band[row, d], zero for the padding vertex (row = n1)."""
        m = wp.mat33()
        if row < n1:
            m = band[row * 5 + d, w]
        return m

    @wp.func
    def blocks(a: wp.mat33, b: wp.mat33, c: wp.mat33, e: wp.mat33):
        """[[a, b], [c, e]] as one 6 x 6 matrix."""
        m = mat()
        for i in range(3):
            for j in range(3):
                m[i, j] = a[i, j]
                m[i, j + 3] = b[i, j]
                m[i + 3, j] = c[i, j]
                m[i + 3, j + 3] = e[i, j]
        return m

    @wp.func
    def rhs_at(band: wp.array2d(dtype=wp.mat33), grad: wp.array2d(dtype=wp.vec3), v: wp.array2d(dtype=wp.vec3),
               other: wp.array2d(dtype=wp.vec3), n1: int, i: int, w: int, beta: float, h: float, lag: float):
        """h (f_i - (theta - gamma) h (K v)_i) with f = -(g + beta K v) + f_o; zero past the rod."""
        r = wp.vec3()
        if i < n1:
            kv = wp.vec3()
            for d in range(5):
                j = i + d - 2
                if j >= 0 and j < n1:
                    kv = kv + band[i * 5 + d, w] * v[w, j]
            r = h * (other[w, i] - grad[i, w] - beta * kv - lag * kv)
        return r

    @wp.kernel(enable_backward=False, module="unique")
    def implicit(x: wp.array2d(dtype=wp.vec3), v: wp.array2d(dtype=wp.vec3), other: wp.array2d(dtype=wp.vec3),
                 rest: wp.array2d(dtype=float), masses: wp.array2d(dtype=float), params: wp.array2d(dtype=float),
                 force: wp.array2d(dtype=wp.vec3), band: wp.array2d(dtype=wp.mat33), grad: wp.array2d(dtype=wp.vec3),
                 c: wp.array2d(dtype=mat), dx: wp.array2d(dtype=vec)):
        """force[w]: `rod.implicit_bending_forces` of world w (exact Hessian); band (n1 * 5, W),
        grad (n1, W), c and dx (P, W) are this thread's scratch. The band's five diagonals are
        `rod.BAND` = 2 on either side (a hinge couples three neighbouring vertices)."""
        w = wp.tid()
        n1 = x.shape[1]
        pairs = c.shape[0]
        ei = params[w, 0]
        beta = params[w, 1]
        h = params[w, 2]
        lag = (params[w, 3] - params[w, 4]) * h  # (theta - gamma) h
        scale = params[w, 3] * h * h + h * beta  # theta h^2 + h beta
        for i in range(n1):
            grad[i, w] = wp.vec3()
            for d in range(5):
                band[i * 5 + d, w] = wp.mat33()
        eye = wp.identity(n=3, dtype=float)
        # The band and gradient, hinge by hinge (rod.banded_hessian, line for line).
        for e in range(n1 - 2):
            weight = ei / (rest[w, e] + rest[w, e + 1])
            a = x[w, e + 1] - x[w, e]
            b = x[w, e + 2] - x[w, e + 1]
            la = wp.length(a)
            lb = wp.length(b)
            p = la * lb
            q = wp.dot(a, b)
            cr = wp.cross(a, b)
            s = p + q
            s2 = s * s
            fp = 8.0 * weight * q / s2
            fq = -8.0 * weight * p / s2
            fpp = -16.0 * weight * q / (s2 * s)
            fqq = 16.0 * weight * p / (s2 * s)
            fpq = 8.0 * weight * wp.dot(cr, cr) / (s2 * s2)
            ga = (8.0 * weight * lb / (la * s2)) * wp.cross(a, cr)
            gb = -(8.0 * weight * la / (lb * s2)) * wp.cross(b, cr)
            ua = a / la
            ub = b / lb
            pa = lb * ua
            pb = la * ub
            haa = chain(fpp, fqq, fpq, pa, pa, b, b) + (fp * lb / la) * (eye - wp.outer(ua, ua))
            hbb = chain(fpp, fqq, fpq, pb, pb, a, a) + (fp * la / lb) * (eye - wp.outer(ub, ub))
            hab = chain(fpp, fqq, fpq, pa, pb, b, a) + fp * wp.outer(ua, ub) + fq * eye
            hba = wp.transpose(hab)
            grad[e, w] = grad[e, w] - ga
            grad[e + 1, w] = grad[e + 1, w] + ga - gb
            grad[e + 2, w] = grad[e + 2, w] + gb
            # local[k][m] couples vertices e + k and e + m: band[e + k, m - k + 2].
            add_block(band, e, 2, w, haa)
            add_block(band, e, 3, w, hab - haa)
            add_block(band, e, 4, w, -hab)
            add_block(band, e + 1, 1, w, hba - haa)
            add_block(band, e + 1, 2, w, haa - hab - hba + hbb)
            add_block(band, e + 1, 3, w, hab - hbb)
            add_block(band, e + 2, 0, w, -hba)
            add_block(band, e + 2, 1, w, hba - hbb)
            add_block(band, e + 2, 2, w, hbb)
        # Block Thomas over vertex pairs (rod._pair_blocks' blocks, scaled as they are built;
        # the padding vertex has mass 1 and no band).
        c_prev = mat()
        d_prev = vec()
        low = mat()  # lower[0] = 0
        zero = wp.mat33()
        for p in range(pairs):
            i0 = 2 * p
            i1 = 2 * p + 1
            m0 = masses[w, i0]
            m1 = float(1.0)
            if i1 < n1:
                m1 = masses[w, i1]
            dp = blocks(scale * entry(band, n1, i0, 2, w) + m0 * eye, scale * entry(band, n1, i0, 3, w),
                        scale * entry(band, n1, i1, 1, w), scale * entry(band, n1, i1, 2, w) + m1 * eye)
            up = mat()  # A[p, p+1] = lower[p+1]^T
            nxt = mat()
            if p + 1 < pairs:
                j0 = i0 + 2
                j1 = i0 + 3
                nxt = blocks(scale * entry(band, n1, j0, 0, w), scale * entry(band, n1, j0, 1, w),
                             zero, scale * entry(band, n1, j1, 0, w))
                up = wp.transpose(nxt)
            r0 = rhs_at(band, grad, v, other, n1, i0, w, beta, h, lag)
            r1 = rhs_at(band, grad, v, other, n1, i1, w, beta, h, lag)
            rp = vec(r0[0], r0[1], r0[2], r1[0], r1[1], r1[2])
            cp, xp = solve_into(dp - low * c_prev, up, rp - low * d_prev)
            c[p, w] = cp
            dx[p, w] = xp
            c_prev = cp
            d_prev = xp
            low = nxt
        x_next = vec()
        for q in range(pairs):
            p = pairs - 1 - q
            xp = dx[p, w] - c[p, w] * x_next
            x_next = xp
            for k in range(2):
                i = 2 * p + k
                if i < n1:
                    dv = wp.vec3(xp[3 * k], xp[3 * k + 1], xp[3 * k + 2])
                    force[w, i] = masses[w, i] * dv / h - other[w, i]

    return wp.jax_kernel(implicit, num_outputs=5, block_dim=THREADS_PER_BLOCK)


@jax.custom_batching.custom_vmap
def implicit_forces_worlds(x: jax.Array, v: jax.Array, other: jax.Array, rest: jax.Array, masses: jax.Array,
                           params: jax.Array) -> jax.Array:
    """f_eff (W, n+1, 3) of W worlds: x, v, other (W, n+1, 3), rest (W, n), masses (W, n+1)
    and params (W, 5) as FORCE_PARAMS, all float32."""
    worlds, n1 = x.shape[:2]
    pairs = (n1 + 1) // 2
    dims = {"force": (worlds, n1), "band": (n1 * 5, worlds), "grad": (n1, worlds), "c": (pairs, worlds),
            "dx": (pairs, worlds)}
    force, *_ = _fused()(x, v, other, rest, masses, params, launch_dims=(worlds,), output_dims=dims)
    return force


implicit_forces_worlds.def_vmap(_fold_worlds(implicit_forces_worlds))


@jax.custom_jvp
def _implicit_forces(x, v, rest, masses, other, params):
    return implicit_forces_worlds(x[None], v[None], other[None], rest[None], masses[None], params[None])[0]


@_implicit_forces.defjvp
def _implicit_forces_jvp(primals, tangents):
    # The kernel has no derivative: tangents are JAX's, of the same force with the "warp" solve
    # (whose own derivative is `custom_linear_solve`'s).
    from mjx_dlo import rod

    def reference(x, v, rest, masses, other, params):
        ei, beta, h, theta, gamma = (params[k] for k in range(len(FORCE_PARAMS)))
        return rod.implicit_bending_forces(x, v, ei, rest, beta, masses, h, "exact", theta, gamma, other, "warp")

    return _implicit_forces(*primals), jax.jvp(reference, primals, tangents)[1]


Scalar = float | jax.Array
"""A Python float or a 0-d array (traced, for derivatives with respect to it)."""


def implicit_forces(x: jax.Array, v: jax.Array, bending_stiffness: Scalar, rest_lengths: jax.Array,
                    damping: Scalar, masses: jax.Array, timestep: Scalar, theta: Scalar, gamma: Scalar,
                    other: jax.Array | None) -> jax.Array:
    """`rod.implicit_bending_forces` (exact Hessian) of one world in one kernel: under vmap,
    one launch for all worlds; differentiable (forward and reverse) through JAX's own force."""
    if x.dtype != jnp.float32:
        raise TypeError(f"the fused Warp bending force is float32 only, got {x.dtype}")
    params = jnp.stack([jnp.asarray(a, jnp.float32) for a in (bending_stiffness, damping, timestep, theta, gamma)])
    other = jnp.zeros_like(x) if other is None else other.astype(jnp.float32)
    return _implicit_forces(x, v.astype(jnp.float32), rest_lengths.astype(jnp.float32), masses.astype(jnp.float32),
                            other, params)
