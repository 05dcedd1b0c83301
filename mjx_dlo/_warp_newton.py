"""A structured factorization for MuJoCo Warp's Newton solver on this scene.

MuJoCo Warp 3.17 factorizes the Newton Hessian H = M + J' D J of every world as a dense
nv x nv matrix (a blocked tile Cholesky for nv > 32) at each solver iteration, and once more
when the solve starts: ~nv^3 / 3 = 1.3M multiply-adds for this scene's 156 dofs. On Warp's CPU
device that factorization and the kernel filling the dense H are 63-73 % of a whole physics
step's kernel time (`benchmarks/warp_profile.py --device cpu`, its `kernels_ms`). Yet H has
almost no entries: the rod's vertices
carry three slide dofs each and couple only through the edge equalities to their neighbours,
so the rod's 147 dofs form a band of half-width 5, and only the 9 arm dofs (last in dof order)
couple to everything (through the finger contacts). Such an "arrow" matrix has a Cholesky
factor with no entries outside that pattern: ~17k multiply-adds instead of 1.3M.

`install(mjm)` derives the pattern H can ever have from the model's structure (the dof tree,
every equality, tendon and collidable geom pair), and if it is a band plus an arrow of trailing
dofs, replaces MuJoCo Warp's `solver._cholesky_factorize_solve` with a kernel that factorizes
only that pattern and solves for the Newton direction: the same search direction, search·search
and Newton decrement, to float32 rounding. Worlds, models or solver paths it was not planned for
(another nv, the incremental Hessian of pyramidal cones, sleeping-dof compaction) go to MuJoCo
Warp's own code. The factor's band rows live in MuJoCo Warp's own `hfactor` workspace, read as
(entry, world) so that the worlds' threads touch adjacent addresses on a GPU.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

FACTORIZATIONS = ("dense", "structured")
"""How MuJoCo Warp's Newton solver factorizes its Hessian (`Simulator`'s `factorization`); the
first is the default. Dense stays the default until the structured one is timed on a GPU: on
Warp's CPU device it makes a whole step 1.5-1.8x faster, but a GPU runs the dense one as a tile
Cholesky with a thread block per world and this one with a thread per world, so the ratio
need not carry over (README, "A structured Newton factorization")."""

_ORIGINAL = None
_PLANS: dict[int, "ArrowBand"] = {}
_DENSE_FRACTION = 0.25
"""Install only where the structured factorization costs at most this share of the dense one."""


@dataclasses.dataclass(frozen=True)
class ArrowBand:
    """H's pattern: dofs [0, band_dofs) a band of half-width `bandwidth`, the rest dense."""

    nv: int
    band_dofs: int
    bandwidth: int

    @property
    def arrow_dofs(self) -> int:
        return self.nv - self.band_dofs

    @property
    def workspace_entries(self) -> int:
        """Per world: the band rows of the upper factor (diagonal, band, arrow), then the forward
        solve's band entries."""
        return self.band_dofs * (self.bandwidth + 2 + self.arrow_dofs)

    def flops(self) -> int:
        """Multiply-adds of one factorization (the solves are smaller)."""
        nb, b, k = self.band_dofs, self.bandwidth, self.arrow_dofs
        return nb * (b + 1 + k) * b + k * k * self.nv // 2

    def covers(self, pattern: np.ndarray) -> bool:
        i, j = np.nonzero(np.triu(pattern))
        return bool(np.all((j >= self.band_dofs) | (j - i <= self.bandwidth)))


def _body_dofs(mjm: mujoco.MjModel) -> list[set[int]]:
    """Per body, the dofs whose motion moves it: its own joints' and its ancestors'."""
    chains: list[set[int]] = []
    for b in range(mjm.nbody):
        own = set(range(mjm.body_dofadr[b], mjm.body_dofadr[b] + mjm.body_dofnum[b]))
        chains.append(own | (chains[mjm.body_parentid[b]] if b else set()))
    return chains


def _tendon_dofs(mjm: mujoco.MjModel, chains: list[set[int]]) -> list[set[int]]:
    out = []
    for t in range(mjm.ntendon):
        dofs: set[int] = set()
        for w in range(mjm.tendon_adr[t], mjm.tendon_adr[t] + mjm.tendon_num[t]):
            kind, obj = mjm.wrap_type[w], mjm.wrap_objid[w]
            if kind == mujoco.mjtWrap.mjWRAP_JOINT:
                dofs.add(int(mjm.jnt_dofadr[obj]))
            elif kind == mujoco.mjtWrap.mjWRAP_SITE:
                dofs |= chains[mjm.site_bodyid[obj]]
            elif kind in (mujoco.mjtWrap.mjWRAP_SPHERE, mujoco.mjtWrap.mjWRAP_CYLINDER):
                dofs |= chains[mjm.geom_bodyid[obj]]
        out.append(dofs)
    return out


def _joint_dofs(mjm: mujoco.MjModel, j: int) -> set[int]:
    return set(np.flatnonzero(mjm.dof_jntid == j).tolist())


def hessian_pattern(mjm: mujoco.MjModel) -> np.ndarray:
    """Every (i, j) where H = M + J' D J can be nonzero in some state: M's (dofs on one chain)
    and each possible constraint row's support squared. Conservative: every geom pair whose
    contype / conaffinity match counts as a possible contact, exclusions ignored."""
    nv = mjm.nv
    pattern = np.eye(nv, dtype=bool)
    for i in range(nv):
        j = mjm.dof_parentid[i]
        while j >= 0:
            pattern[i, j] = pattern[j, i] = True
            j = mjm.dof_parentid[j]
    chains = _body_dofs(mjm)
    tendons = _tendon_dofs(mjm, chains)

    def row(dofs):
        d = sorted(dofs)
        pattern[np.ix_(d, d)] = True

    for e in range(mjm.neq):
        kind, a, b = mjm.eq_type[e], mjm.eq_obj1id[e], mjm.eq_obj2id[e]
        if kind in (mujoco.mjtEq.mjEQ_CONNECT, mujoco.mjtEq.mjEQ_WELD):
            if mjm.eq_objtype[e] == mujoco.mjtObj.mjOBJ_SITE:
                a, b = mjm.site_bodyid[a], mjm.site_bodyid[b]
            row(chains[a] | chains[max(b, 0)])
        elif kind == mujoco.mjtEq.mjEQ_JOINT:
            row(_joint_dofs(mjm, a) | (_joint_dofs(mjm, b) if b >= 0 else set()))
        elif kind == mujoco.mjtEq.mjEQ_TENDON:
            row(tendons[a] | (tendons[b] if b >= 0 else set()))
        else:  # flex and others: no structure assumed
            pattern[:] = True
    for dofs in tendons:  # limits and friction loss of tendons
        row(dofs)
    g1, g2 = np.triu_indices(mjm.ngeom, 1)
    fits = (mjm.geom_contype[g1] & mjm.geom_conaffinity[g2]) | (mjm.geom_contype[g2] & mjm.geom_conaffinity[g1])
    for a, b in zip(g1[fits != 0], g2[fits != 0]):
        row(chains[mjm.geom_bodyid[a]] | chains[mjm.geom_bodyid[b]])
    for p in range(mjm.npair):
        row(chains[mjm.geom_bodyid[mjm.pair_geom1[p]]] | chains[mjm.geom_bodyid[mjm.pair_geom2[p]]])
    return pattern


def plan(pattern: np.ndarray) -> ArrowBand | None:
    """The cheapest band-plus-trailing-arrow split covering `pattern` (dofs in model order), or
    None when none costs under `_DENSE_FRACTION` of a dense factorization."""
    nv = len(pattern)
    upper = np.triu(pattern)
    best = None
    for nb in range(nv, -1, -1):
        i, j = np.nonzero(upper[:nb, :nb])
        split = ArrowBand(nv, nb, int(np.max(j - i)) if len(i) else 0)
        if best is None or split.flops() < best.flops():
            best = split
    return best if best.flops() <= _DENSE_FRACTION * nv ** 3 / 3 else None


def _kernel(bandwidth: int, arrow: int):
    """The factorize-and-solve kernel for a band of half-width `bandwidth` and `arrow` dense
    trailing dofs (static: the rows in flight live in thread-local arrays of those sizes).

    One thread per world streams down the band: row i of the upper factor U (H = U' U) needs
    only the `bandwidth` rows above it, kept in a ring, while each row's contribution to the
    arrow block's Schur complement and to the forward solve's arrow entries is accumulated as it
    goes; the band rows are written once to the workspace (as (entry, world), so that a GPU's
    threads store adjacent addresses) and read once more by the back substitution."""
    import warp as wp

    b, k = bandwidth, arrow
    ring = b + 1
    row = ring + k  # a band row's stored entries: U[i, i..i+b], then U[i, arrow]
    band_t = wp.types.matrix(shape=(ring, ring), dtype=wp.float32)  # ring slot, offset from the diagonal
    arrow_t = wp.types.matrix(shape=(ring, k), dtype=wp.float32)
    ring_t = wp.types.vector(length=ring, dtype=wp.float32)
    square_t = wp.types.matrix(shape=(k, k), dtype=wp.float32)
    side_t = wp.types.vector(length=k, dtype=wp.float32)

    @wp.kernel(enable_backward=False)
    def factorize_solve(
        nb: int,
        done: wp.array[bool], h: wp.array3d[float], grad: wp.array2d[float],
        u: wp.array2d[float],  # (nb * (b + 1 + k) + nb, nworld): the band rows of U, then y
        search: wp.array2d[float], search_dot: wp.array[float], newton_decrement: wp.array[float],
    ):
        w = wp.tid()
        if done[w]:
            return
        y0 = nb * row
        ub = band_t()
        ua = arrow_t()
        yr = ring_t()
        schur = square_t()  # sum over band rows p of U[p, arrow]' U[p, arrow]
        fwd = side_t()  # sum over band rows p of U[p, arrow] y[p]
        for i in range(nb):
            si = i % ring
            lo = wp.max(0, i - b)
            # the diagonal, from the rows above that reach column i
            s = h[w, i, i]
            for p in range(lo, i):
                v = ub[p % ring, i - p]
                s -= v * v
            dii = wp.sqrt(wp.max(s, 1.0e-30))
            inv = 1.0 / dii
            # the rest of row i: band columns i+1..i+b, then the arrow
            for d in range(1, ring):
                val = float(0.0)
                if i + d < nb:
                    s = h[w, i, i + d]
                    for p in range(wp.max(lo, i + d - b), i):
                        s -= ub[p % ring, i - p] * ub[p % ring, i + d - p]
                    val = s * inv
                ub[si, d] = val  # rows past the band's end get zeros: nothing reads them as nonzero
            for a in range(k):
                s = h[w, i, nb + a]
                for p in range(lo, i):
                    s -= ub[p % ring, i - p] * ua[p % ring, a]
                ua[si, a] = s * inv
            ub[si, 0] = dii
            # forward substitution U' y = grad, as far as row i
            s = grad[w, i]
            for p in range(lo, i):
                s -= ub[p % ring, i - p] * yr[p % ring]
            yi = s * inv
            yr[si] = yi
            for a in range(k):
                fwd[a] = fwd[a] + ua[si, a] * yi
                for c in range(a, k):
                    schur[a, c] = schur[a, c] + ua[si, a] * ua[si, c]
            base = i * row
            for d in range(ring):
                u[base + d, w] = ub[si, d]
            for a in range(k):
                u[base + ring + a, w] = ua[si, a]
            u[y0 + i, w] = yi
        # the arrow: dense Cholesky of its Schur complement, then its forward and back substitution
        ux = square_t()
        for a in range(k):
            s = h[w, nb + a, nb + a] - schur[a, a]
            for p in range(a):
                s -= ux[p, a] * ux[p, a]
            daa = wp.sqrt(wp.max(s, 1.0e-30))
            ux[a, a] = daa
            for c in range(a + 1, k):
                s = h[w, nb + a, nb + c] - schur[a, c]
                for p in range(a):
                    s -= ux[p, a] * ux[p, c]
                ux[a, c] = s / daa
        ya = side_t()
        for a in range(k):
            s = grad[w, nb + a] - fwd[a]
            for p in range(a):
                s -= ux[p, a] * ya[p]
            ya[a] = s / ux[a, a]
        xa = side_t()
        sd = float(0.0)
        nd = float(0.0)
        for r in range(k):
            a = k - 1 - r
            s = ya[a]
            for c in range(a + 1, k):
                s -= ux[a, c] * xa[c]
            x = s / ux[a, a]
            xa[a] = x
            search[w, nb + a] = -x
            sd += x * x
            nd += grad[w, nb + a] * x
        # back substitution through the band, its last b solutions in a ring
        xr = ring_t()
        for r in range(nb):
            i = nb - 1 - r
            base = i * row
            s = u[y0 + i, w]
            for d in range(1, ring):
                if i + d < nb:
                    s -= u[base + d, w] * xr[(i + d) % ring]
            for a in range(k):
                s -= u[base + ring + a, w] * xa[a]
            x = s / u[base, w]
            xr[i % ring] = x
            search[w, i] = -x
            sd += x * x
            nd += grad[w, i] * x
        search_dot[w] = sd
        newton_decrement[w] = nd

    return factorize_solve


_KERNELS: dict[tuple[int, int], object] = {}


def _factorize_solve(m, d, ctx, skip_unchanged: bool = False, skip_noflip: bool = False):
    """MuJoCo Warp's `_cholesky_factorize_solve`, structured where a plan fits."""
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    split = _PLANS.get(m.nv)
    if (split is None or skip_unchanged or solver._use_incremental(m) or ctx.compact_m_full is not None
            or ctx.hfactor.shape[1] * ctx.hfactor.shape[2] < split.workspace_entries):
        return _ORIGINAL(m, d, ctx, skip_unchanged, skip_noflip)
    nworld = ctx.hfactor.shape[0]
    workspace = ctx.hfactor.reshape((ctx.hfactor.shape[1] * ctx.hfactor.shape[2], nworld))
    factorize_solve(split, ctx.done, ctx.h, ctx.grad, workspace, ctx.search, ctx.search_dot, ctx.newton_decrement)


def factorize_solve(split: ArrowBand, done, h, grad, workspace, search, search_dot, newton_decrement) -> None:
    """For each world not `done`: factorize h (nworld, >= nv, >= nv; upper triangle read) in the
    pattern of `split` into `workspace` (>= workspace_entries, nworld), then search = -h^-1 grad,
    search_dot = |h^-1 grad|^2, newton_decrement = grad . h^-1 grad (Warp arrays)."""
    import warp as wp

    key = (split.bandwidth, split.arrow_dofs)
    if key not in _KERNELS:
        _KERNELS[key] = _kernel(*key)
    wp.launch(_KERNELS[key], dim=h.shape[0],
              inputs=[split.band_dofs, done, h, grad, workspace],
              outputs=[search, search_dot, newton_decrement])


def install(mjm: mujoco.MjModel) -> ArrowBand | None:
    """Use the structured factorization for models of `mjm`'s dof count; returns the plan, or
    None (MuJoCo Warp's own factorization stays) where the structure does not pay."""
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    split = plan(hessian_pattern(mjm))
    if split is None:
        return None
    if _PLANS.get(mjm.nv, split) != split:
        raise ValueError(f"a different Hessian structure is already installed for nv = {mjm.nv}")
    global _ORIGINAL
    if _ORIGINAL is None:
        _ORIGINAL = solver._cholesky_factorize_solve
        solver._cholesky_factorize_solve = _factorize_solve
    _PLANS[mjm.nv] = split
    return split


def use(mjm: mujoco.MjModel, factorization: str) -> ArrowBand | None:
    """Make MuJoCo Warp factorize as `factorization` (one of FACTORIZATIONS) says: the
    structured plan for `mjm`'s models (`install`), or its own dense one for all (`uninstall`)."""
    if factorization == "structured":
        return install(mjm)
    uninstall()
    return None


def uninstall() -> None:
    """MuJoCo Warp's own dense factorization for every model again."""
    global _ORIGINAL
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    if _ORIGINAL is not None:
        solver._cholesky_factorize_solve = _ORIGINAL
        _ORIGINAL = None
    _PLANS.clear()
