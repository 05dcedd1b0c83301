"""Bending of a twist-free, isotropic discrete elastic rod (Bergou et al. 2008), in JAX.

For vertices x_0..x_n with edges e_i = x_{i+1} - x_i, the curvature binormal at interior
vertex i is kb_i = 2 (e_{i-1} x e_i) / (|e_{i-1}||e_i| + e_{i-1}.e_i), |kb_i| = 2 tan(theta_i/2),
and the bending energy of a naturally straight rod is

    V = sum_i EI |kb_i|^2 / (l_{i-1} + l_i),

the discrete form of (1/2) EI int kappa^2 ds over the Voronoi length (l_{i-1} + l_i)/2, with
l the rest edge lengths (the rod is inextensible). Forces are -grad V by `jax.grad`;
damping is stiffness-proportional (Rayleigh), -beta H v, with H v by `jax.jvp` of the
gradient, so it damps bending modes by their own frequency and leaves rigid translation
(and rigid rotation of an unloaded rod) alone.

Why twist-free: for a naturally straight rod with an isotropic (circular) cross-section,
twist decouples from bending (Kirchhoff): the twist is uniform along the rod and equals the
axial end torque over GJ. What remains of twist on a table is rolling: friction acts one
radius below the axis, so a rod that resists no twist rolls across the table instead of
sliding. The particle rod's vertices carry no rotation at all, so it cannot roll: it is the
limit of a twist-stiff rod. Measured in C MuJoCo with its capsule-chain cable plugin on the
same drag (`mjx_dlo.reference.twist_effect`): with the paper's twisting stiffness G = 1e6 the
chain stays within 2.4 mm (mean) of the particle rod at E = 1e5 and 2.1 mm at E = 1e6, while a
nearly twist-free chain (G = 1e3) rolls and ends 37-120 mm (mean) away. So the paper's
G = 1e6 has no effect the particle rod misses, and its own twist may be left out.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def curvature_binormals(x: jax.Array) -> jax.Array:
    """kb_i at the n-1 interior vertices of a polyline x (n+1, 3)."""
    e = x[1:] - x[:-1]
    a, b = e[:-1], e[1:]
    denom = jnp.linalg.norm(a, axis=-1) * jnp.linalg.norm(b, axis=-1) + jnp.sum(a * b, axis=-1)
    return 2.0 * jnp.cross(a, b) / denom[:, None]


def bending_energy(x: jax.Array, bending_stiffness: jax.Array, rest_lengths: jax.Array) -> jax.Array:
    """V(x) [J] for vertex positions x (n+1, 3), EI [N m^2] and rest edge lengths (n,)."""
    kb = curvature_binormals(x)
    voronoi = rest_lengths[:-1] + rest_lengths[1:]
    return bending_stiffness * jnp.sum(jnp.sum(kb * kb, axis=-1) / voronoi)


def bending_forces(
    x: jax.Array, v: jax.Array, bending_stiffness: jax.Array, rest_lengths: jax.Array, damping: float
) -> jax.Array:
    """Elastic plus Rayleigh-damping forces on each vertex (n+1, 3) [N]."""
    grad = jax.grad(bending_energy)
    g, hv = jax.jvp(lambda y: grad(y, bending_stiffness, rest_lengths), (x,), (v,))
    return -(g + damping * hv)


# -- linearly implicit bending (Baraff & Witkin 1998) ---------------------------------------
#
# With f(x, v) = -grad V(x) - beta K(x) v, K the bending Hessian, M the (diagonal) vertex
# masses and MuJoCo's semi-implicit Euler, v_{n+1} = v + dv, x_{n+1} = x + h v_{n+1}, the
# elastic force taken at x + h (theta v_{n+1} - gamma v) and the damping at v_{n+1},
# linearised about (x, v), give
#
#     (M + (theta h^2 + h beta) K) dv = h (f + f_o - (theta - gamma) h K v),
#
# Baraff-Witkin's backward Euler for theta = 1, gamma = 0. The force handed to MuJoCo is
# f_eff = M dv / h - f_o, which MuJoCo integrates with its constraint, contact and gravity
# forces (f_eff -> f as h -> 0). f_o is those other forces as MuJoCo found them in the last
# step (`sim.other_vertex_forces`), or 0: with f_o = 0 the rod is at rest when
# M (M + a K)^-1 f balances the constraint and contact forces, not f itself, so a grasped
# rod settled 1-3 mm (dt 1-4 ms, E = 1e6, mode 2) away from the explicit reference; with the
# last step's f_o it is within 0.08-0.72 mm (`mjx_dlo.timestep`, numbers in config.Scene).
#
# K is banded: vertex i's energy term couples vertices i-1..i+1, so K[i, j] = 0 for
# |i - j| > 2. It is indefinite at bent states (the curvature of kb), which the Gauss-Newton
# option removes.

BAND = 2
"""Half bandwidth of K in vertices."""


def banded_hessian(x: jax.Array, bending_stiffness: jax.Array, rest_lengths: jax.Array):
    """grad V (n+1, 3) and the exact Hessian in band form (n+1, 5, 3, 3), where
    band[i, d] = d^2 V / dx_i dx_{i+d-2} (zero where i+d-2 is off the rod), in closed form.

    Hinge e's term is w |kb|^2 = 4 w (p - q) / (p + q) with a, b its two edges, p = |a||b|
    and q = a.b (since |a x b|^2 = p^2 - q^2), so its gradient and Hessian in (a, b) follow
    from f(p, q) by the chain rule through p and q (p's Hessian: two scaled projections and
    an outer product of the edges' directions; q's: an identity between a and b);
    a = x_{e+1} - x_e and b = x_{e+2} - x_{e+1} map them onto the three vertices. The
    gradient is written through a x b (no difference of nearly equal p and q).
    Tests compare both with `jax.grad` and `jax.hessian` of `bending_energy`; it replaced 15
    Hessian-vector products of autodiff (vertices coloured by i mod 5), 3.95x slower on the
    CPU at 4,096 rods (2026-12-21, `benchmarks/implicit_solve.py`, which keeps them).
    """
    weight = bending_stiffness / (rest_lengths[:-1] + rest_lengths[1:])  # (n-1,)
    a, b = x[1:-1] - x[:-2], x[2:] - x[1:-1]
    la, lb = jnp.linalg.norm(a, axis=-1), jnp.linalg.norm(b, axis=-1)
    p, q = la * lb, jnp.sum(a * b, axis=-1)
    c = jnp.cross(a, b)
    s = p + q
    # f = 4 w (p - q) / s and its derivatives in p and q (p - q = |c|^2 / s).
    fp, fq = 8 * weight * q / s**2, -8 * weight * p / s**2
    fpp, fqq, fpq = -16 * weight * q / s**3, 16 * weight * p / s**3, 8 * weight * jnp.sum(c * c, -1) / s**4
    ga = (8 * weight * lb / (la * s**2))[:, None] * jnp.cross(a, c)
    gb = -(8 * weight * la / (lb * s**2))[:, None] * jnp.cross(b, c)
    ua, ub = a / la[:, None], b / lb[:, None]
    pa, pb = lb[:, None] * ua, la[:, None] * ub  # grad p; grad q is (b, a)

    def outer(u, w):
        return u[:, :, None] * w[:, None, :]

    def col(k):
        return k[:, None, None]

    def chain(px, py, qx, qy):  # the (p, q) second-derivative part of d^2 f / dx dy
        return col(fpp) * outer(px, py) + col(fqq) * outer(qx, qy) + col(fpq) * (outer(px, qy) + outer(qx, py))

    eye = jnp.eye(3, dtype=x.dtype)
    haa = chain(pa, pa, b, b) + col(fp * lb / la) * (eye - outer(ua, ua))
    hbb = chain(pb, pb, a, a) + col(fp * la / lb) * (eye - outer(ub, ub))
    hab = chain(pa, pb, b, a) + col(fp) * outer(ua, ub) + col(fq) * eye
    hba = hab.swapaxes(-1, -2)
    # Vertex e moves a by -dx, vertex e+1 moves a by +dx and b by -dx, vertex e+2 moves b by +dx.
    local = [[haa, hab - haa, -hab],
             [hba - haa, haa - hab - hba + hbb, hab - hbb],
             [-hba, hba - hbb, hbb]]
    return _hinge_sum([-ga, ga - gb, gb], x.shape[0]), _hinge_band(local, x.shape[0])


def _hinge_sum(local: list, n1: int) -> jax.Array:
    """Per-vertex sums (n+1, ...) of per-hinge terms: local[k] (n-1, ...) belongs to vertex e+k."""
    return sum(_shifted(local[k], k, n1) for k in range(3))


def _hinge_band(local: list, n1: int) -> jax.Array:
    """The band (n+1, 5, 3, 3) of per-hinge blocks: local[k][m] (n-1, 3, 3) couples vertices
    e+k and e+m of hinge e."""
    return jnp.stack([sum(_shifted(local[k][k + d - BAND], k, n1) for k in range(3) if 0 <= k + d - BAND < 3)
                      for d in range(2 * BAND + 1)], axis=1)


def _shifted(t: jax.Array, k: int, n1: int) -> jax.Array:
    """t (n-1, ...) of hinges e placed at rows e+k of an (n+1, ...) array, zero elsewhere."""
    return jnp.pad(t, ((k, n1 - t.shape[0] - k),) + ((0, 0),) * (t.ndim - 1))


def gauss_newton_band(x: jax.Array, bending_stiffness: jax.Array, rest_lengths: jax.Array):
    """grad V and the Gauss-Newton Hessian 2 sum_i w_i J_i^T J_i of V = sum_i w_i |kb_i|^2
    (J_i = d kb_i / d(x_{i-1}, x_i, x_{i+1})), positive semidefinite by construction, in the
    band form of `banded_hessian`."""
    n1 = x.shape[0]
    weights = bending_stiffness / (rest_lengths[:-1] + rest_lengths[1:])  # (n-1,)

    def kb(triple):  # (3, 3) -> (3,)
        return curvature_binormals(triple)[0]

    triples = jnp.stack([x[:-2], x[1:-1], x[2:]], axis=1)  # (n-1, 3 vertices, 3)
    kbs = jax.vmap(kb)(triples)
    jac = jax.vmap(jax.jacfwd(kb))(triples)  # (n-1, 3 kb, 3 vertices, 3)
    g_local = 2.0 * weights[:, None, None] * jnp.einsum("ek,ekvc->evc", kbs, jac)
    h_local = 2.0 * weights[:, None, None, None, None] * jnp.einsum("ekac,ekbd->eabcd", jac, jac)
    return (_hinge_sum([g_local[:, a] for a in range(3)], n1),
            _hinge_band([[h_local[:, a, b] for b in range(3)] for a in range(3)], n1))


def band_matvec(band: jax.Array, v: jax.Array) -> jax.Array:
    """K v (n+1, 3) for K in band form (n+1, 5, 3, 3)."""
    n1 = v.shape[0]
    padded = jnp.pad(v, ((BAND, BAND), (0, 0)))
    windows = jnp.stack([padded[d:d + n1] for d in range(2 * BAND + 1)], axis=1)  # (n+1, 5, 3)
    return jnp.einsum("idab,idb->ia", band, windows)


def band_to_dense(band: jax.Array) -> jax.Array:
    """The (3 (n+1), 3 (n+1)) matrix of a band (for tests)."""
    n1 = band.shape[0]
    dense = jnp.zeros((n1, 3, n1, 3), band.dtype)
    for d in range(2 * BAND + 1):
        i = np.arange(n1)
        j = i + d - BAND
        ok = (j >= 0) & (j < n1)
        dense = dense.at[i[ok], :, j[ok], :].set(band[ok, d])
    return dense.reshape(3 * n1, 3 * n1)


def _pair_blocks(masses: jax.Array, scale: jax.Array, band: jax.Array):
    """M + scale K as a block tridiagonal matrix of vertex pairs (pad 49 -> 50 vertices with
    an identity vertex): diagonal blocks D (P, 6, 6) and sub-diagonal blocks L (P, 6, 6),
    L[p] = A[p, p-1] (L[0] = 0); the super-diagonal is L[p+1]^T."""
    n1 = band.shape[0]
    pad = n1 % 2
    band = jnp.pad(band, ((0, pad), (0, 0), (0, 0), (0, 0))) * scale
    mass = jnp.pad(masses, (0, pad), constant_values=1.0)
    npairs = (n1 + pad) // 2
    b = band.reshape(npairs, 2, 2 * BAND + 1, 3, 3)
    eye = jnp.eye(3, dtype=band.dtype)
    m = mass.reshape(npairs, 2)
    # Vertex 2p (row 0 of the pair) couples to 2p + c - 2; vertex 2p + 1 to 2p + 1 + c - 2.
    d00 = b[:, 0, 2] + m[:, 0, None, None] * eye
    d01 = b[:, 0, 3]
    d10 = b[:, 1, 1]
    d11 = b[:, 1, 2] + m[:, 1, None, None] * eye
    diag = jnp.concatenate([jnp.concatenate([d00, d01], -1), jnp.concatenate([d10, d11], -1)], -2)
    l00, l01 = b[:, 0, 0], b[:, 0, 1]  # (2p, 2p-2), (2p, 2p-1)
    l10, l11 = jnp.zeros_like(l00), b[:, 1, 0]  # (2p+1, 2p-2) is 3 apart: zero; (2p+1, 2p-1)
    lower = jnp.concatenate([jnp.concatenate([l00, l01], -1), jnp.concatenate([l10, l11], -1)], -2)
    return diag, lower.at[0].set(0.0)


def _solve_small(a: jax.Array, b: jax.Array) -> jax.Array:
    """a^{-1} b for a small (k, k) a and (k, m) b by Gaussian elimination without pivoting,
    unrolled into elementwise operations (a is symmetric positive definite here): under
    vmap it becomes a few fused kernels, where a batched LU is a library call per step."""
    k = a.shape[-1]
    a = [[a[i, j] for j in range(k)] for i in range(k)]
    b = [b[i] for i in range(k)]
    for p in range(k):
        inv = 1.0 / a[p][p]
        for i in range(p + 1, k):
            factor = a[i][p] * inv
            for j in range(p + 1, k):
                a[i][j] = a[i][j] - factor * a[p][j]
            b[i] = b[i] - factor * b[p]
    x = [None] * k
    for i in reversed(range(k)):
        acc = b[i]
        for j in range(i + 1, k):
            acc = acc - a[i][j] * x[j]
        x[i] = acc / a[i][i]
    return jnp.stack(x)


SOLVERS = ("thomas", "cyclic_reduction", "warp", "warp_fused")
"""How `solve_banded` eliminates the block tridiagonal system (the same solution but for
rounding): "thomas", block Thomas recursion, 25 steps forward and 25 back in `lax.scan`s (the
fewest operations: the faster one on a CPU; vmapped, ~1,100 kernel launches, which took 1.4 ms
of a 4,096-world step on one H200, README); "cyclic_reduction", five levels each eliminating
every other block at once and five back (~2.5x the arithmetic in ~300 launches: 1.3-2.1x slower
on this CPU); "warp", the same Thomas recursion in one Warp kernel for all worlds
(`mjx_dlo._warp_rod`, float32 only, one launch per physics step however the solve is vmapped;
differentiable through `jax.lax.custom_linear_solve`); "warp_fused", the whole implicit force
(band, right-hand side, blocks and that recursion) in one Warp kernel
(`_warp_rod.implicit_forces`, float32, exact Hessian only; its derivatives are JAX's, of the
"warp" force; for `solve_banded` alone it is "warp")."""


def solve_banded(masses: jax.Array, scale: jax.Array, band: jax.Array, rhs: jax.Array,
                 solver: str = "thomas") -> jax.Array:
    """(M + scale K)^{-1} rhs (n+1, 3) over vertex pairs: 25 blocks of 6 x 6, eliminated as
    `solver` (one of SOLVERS) says."""
    if solver not in SOLVERS:
        raise ValueError(f"unknown banded solver {solver!r}: choose one of {', '.join(SOLVERS)}")
    if solver in ("warp", "warp_fused"):
        return _solve_banded_warp(masses, scale, band, rhs)
    diag, lower = _pair_blocks(masses, scale, band)
    npairs = diag.shape[0]
    r = _to_pairs(rhs, npairs)
    upper = jnp.concatenate([lower[1:].swapaxes(-1, -2), jnp.zeros_like(lower[:1])])  # A[p, p+1]
    if solver == "thomas":
        x = _block_thomas(diag, lower, upper, r)
    else:
        pad = (1 << (npairs - 1).bit_length()) - npairs  # decoupled identity blocks up to a power of 2
        eye = jnp.broadcast_to(jnp.eye(6, dtype=diag.dtype), (pad, 6, 6))
        lower, upper = (jnp.pad(a, ((0, pad), (0, 0), (0, 0))) for a in (lower, upper))
        x = _cyclic_reduction(jnp.concatenate([diag, eye]), lower, upper, jnp.pad(r, ((0, pad), (0, 0))))[:npairs]
    return _from_pairs(x, rhs.shape[0])


def _to_pairs(v: jax.Array, npairs: int) -> jax.Array:
    """Vertex rows (n+1, 3) as `_pair_blocks`' pair rows (P, 6), padded with a zero vertex."""
    return jnp.pad(v, ((0, 2 * npairs - v.shape[0]), (0, 0))).reshape(npairs, 6)


def _from_pairs(x: jax.Array, n1: int) -> jax.Array:
    """`_to_pairs` undone: (P, 6) -> (n+1, 3)."""
    return x.reshape(-1, 3)[:n1]


def _solve_banded_warp(masses: jax.Array, scale: jax.Array, band: jax.Array, rhs: jax.Array) -> jax.Array:
    """`solve_banded`'s "warp": the Warp kernel's Thomas recursion inside a
    `custom_linear_solve`, so that JAX differentiates M + scale K through its product with a
    vector (symmetric: the transposed solve is the solve) and never the kernel."""
    from mjx_dlo import _warp_rod

    def matvec(v):
        return masses[:, None] * v + scale * band_matvec(band, v)

    def solve(_, b):
        diag, lower = _pair_blocks(masses, scale, band)
        return _from_pairs(_warp_rod.thomas(diag, lower, _to_pairs(b, diag.shape[0])), b.shape[0])

    return jax.lax.custom_linear_solve(matvec, rhs, solve, symmetric=True)


def _block_thomas(diag: jax.Array, lower: jax.Array, upper: jax.Array, r: jax.Array) -> jax.Array:
    """x (P, k) of the block tridiagonal system of `_cyclic_reduction` by Thomas recursion."""
    k = diag.shape[-1]

    def forward(carry, blocks):
        c_prev, d_prev = carry
        dp, lp, up, rp = blocks
        s = dp - lp @ c_prev
        sol = _solve_small(s, jnp.concatenate([up, (rp - lp @ d_prev)[:, None]], axis=1))
        c, d = sol[:, :k], sol[:, k]
        return (c, d), (c, d)

    zero = (jnp.zeros((k, k), r.dtype), jnp.zeros(k, r.dtype))
    _, (c, d) = jax.lax.scan(forward, zero, (diag, lower, upper, r))

    def backward(x_next, cd):
        cp, dp = cd
        x = dp - cp @ x_next
        return x, x

    _, x = jax.lax.scan(backward, jnp.zeros(k, r.dtype), (c, d), reverse=True)
    return x


def _cyclic_reduction(diag: jax.Array, lower: jax.Array, upper: jax.Array, r: jax.Array) -> jax.Array:
    """x (Q, k) with lower[p] x[p-1] + diag[p] x[p] + upper[p] x[p+1] = r[p] for a block
    tridiagonal system of Q = 2^m blocks (lower[0] = upper[Q-1] = 0) whose diagonal blocks stay
    positive definite under elimination (as for a symmetric positive definite system). Each level
    eliminates the even blocks, p = 2j, from the equations of the odd ones, p = 2j + 1, whose
    neighbours they are; back substitution runs the levels in reverse."""

    def shifted(a):  # a[j + 1], zero past the end: block 2j + 2 of the odd block 2j + 1
        return jnp.concatenate([a[1:], jnp.zeros_like(a[:1])])

    levels = []
    while diag.shape[0] > 1:
        k = diag.shape[-1]
        sol = jax.vmap(_solve_small)(diag[0::2], jnp.concatenate([lower[0::2], upper[0::2], r[0::2, :, None]], -1))
        el, eu, er = sol[..., :k], sol[..., k:2 * k], sol[..., 2 * k]  # D_e^-1 (L_e, U_e, r_e)
        lo, up, ro = lower[1::2], upper[1::2], r[1::2]
        diag = diag[1::2] - lo @ eu - up @ shifted(el)
        r = ro - jnp.einsum("pab,pb->pa", lo, er) - jnp.einsum("pab,pb->pa", up, shifted(er))
        lower, upper = -lo @ el, -up @ shifted(eu)
        levels.append((el, eu, er))
    x = _solve_small(diag[0], r[0][:, None])[:, 0][None]
    for el, eu, er in reversed(levels):
        before = jnp.concatenate([jnp.zeros_like(x[:1]), x[:-1]])  # odd block 2j - 1 of the even block 2j
        even = er - jnp.einsum("pab,pb->pa", el, before) - jnp.einsum("pab,pb->pa", eu, x)
        x = jnp.stack([even, x], axis=1).reshape(-1, x.shape[-1])
    return x


HESSIANS = ("exact", "gauss_newton")


def implicit_bending_forces(
    x: jax.Array, v: jax.Array, bending_stiffness: jax.Array, rest_lengths: jax.Array, damping: float,
    masses: jax.Array, timestep: float, hessian: str = "exact", theta: float = 1.0, gamma: float = 0.0,
    other: jax.Array | None = None, solver: str = "thomas",
) -> jax.Array:
    """The effective bending force (n+1, 3) [N] of one linearly implicit step of length
    `timestep` (module text above): f_eff = M dv / h - f_o with
    (M + (theta h^2 + h beta) K) dv = h (f + f_o - (theta - gamma) h K v), f_o = `other`
    (the other forces on the vertices, (n+1, 3), or None for 0). `hessian` "exact" uses
    K = the Hessian of V (in the damping too), "gauss_newton" its positive semidefinite
    Gauss-Newton part. The step is unconditionally stable for a positive semidefinite K
    when gamma <= theta and theta + gamma >= 1/2. Its numerical damping adds about
    (theta - gamma) h to the Rayleigh coefficient beta of the slow modes: h for the default
    theta = 1, gamma = 0, none for theta = gamma. `solver`: `solve_banded`'s."""
    if hessian not in HESSIANS:
        raise ValueError(f"unknown hessian {hessian!r}: choose one of {', '.join(HESSIANS)}")
    if solver == "warp_fused":
        if hessian != "exact":
            raise ValueError(f"the warp_fused bending solver computes the exact Hessian only, not {hessian!r}")
        from mjx_dlo import _warp_rod

        return _warp_rod.implicit_forces(x, v, bending_stiffness, rest_lengths, damping, masses, timestep, theta,
                                         gamma, other)
    hess = banded_hessian if hessian == "exact" else gauss_newton_band
    g, band = hess(x, bending_stiffness, rest_lengths)
    h = jnp.asarray(timestep, x.dtype)
    kv = band_matvec(band, v)
    f = -(g + damping * kv)
    if other is not None:
        f = f + other
    dv = solve_banded(masses.astype(x.dtype), theta * h * h + h * damping, band, h * (f - (theta - gamma) * h * kv),
                      solver)
    f_eff = masses[:, None].astype(x.dtype) * dv / h
    return f_eff if other is None else f_eff - other


INTEGRATIONS = ("explicit", "implicit")


def applied_forces(
    x: jax.Array, v: jax.Array, bending_stiffness: jax.Array, rest_lengths: jax.Array, damping: float,
    masses: jax.Array, timestep: float, integration: str = "implicit", hessian: str = "exact",
    theta: float = 1.0, gamma: float = 0.0, other: jax.Array | None = None, solver: str = "thomas",
) -> jax.Array:
    """The bending force to write into qfrc_applied for one physics step: explicit
    (`bending_forces`) or linearly implicit (`implicit_bending_forces`, whose banded solve is
    `solver`)."""
    if integration == "explicit":
        return bending_forces(x, v, bending_stiffness, rest_lengths, damping)
    if integration == "implicit":
        return implicit_bending_forces(x, v, bending_stiffness, rest_lengths, damping, masses, timestep, hessian,
                                       theta, gamma, other, solver)
    raise ValueError(f"unknown bending integration {integration!r}: choose one of {', '.join(INTEGRATIONS)}")
