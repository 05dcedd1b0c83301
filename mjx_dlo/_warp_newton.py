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
(entry, world) so that the worlds' threads touch adjacent addresses on a GPU; the rows in flight
are indexed by constants only, so that a GPU keeps them in registers (sm_90: 165 registers, no
stack frame, no spills: `benchmarks/kernel_resources.py`).

Where the plan takes every solve, the solver's context holds `hfactor` at the size of that
workspace only (`_create_solver_context`): MuJoCo Warp sizes it for its dense factor, nv_pad^2
floats per world (100 kB here, 8.4 GB at 81,920 worlds; on one H100 the bench at 81,920 worlds
ran out of memory allocating it, nvidia-smi's samples having risen by 16.8 GB, h and hfactor, at
the context before; with it small, the allocation of h failed there instead).

It also replaces the kernel that fills H = M before J' D J is added
(`solver._update_gradient_init_h_sparse`): for the planned model it writes the pattern's entries
only, the next heaviest kernel on the CPU once the factorization is structured. Where MuJoCo
Warp's dense factorization still runs on such a model (the fallbacks above), the entries
outside the pattern are zeroed first.
"""

from __future__ import annotations

import dataclasses
import functools
import threading

import mujoco
import numpy as np

FACTORIZATIONS = ("structured", "dense")
"""How MuJoCo Warp's Newton solver factorizes its Hessian (`Simulator`'s `factorization`); the
first is the default. On one H200 (2026-12-17, `benchmarks/results/newton_h200_2026-12-17/`) the
structured factorization alone takes 0.51 ms against the dense one's 0.97 ms at 4,096 worlds and
0.56 against 3.76 at 16,384 (the same search direction to 6e-7), and whole episodes run 1.18x
(explicit 1 ms, 4,096 worlds) and 1.28x (implicit 2 ms, 8,192) faster; "dense" is MuJoCo Warp's
own, kept for comparison (README, "A structured Newton factorization")."""

_ORIGINAL = None
_ORIGINAL_FILL = None
_ORIGINAL_CONTEXT = None
_CONTEXT_LOCK = threading.Lock()
_PLANS: dict[int, "ArrowBand"] = {}
_FILL: "ArrowBand | None" = None
"""The plan whose H MuJoCo Warp's sparse Newton path fills in its pattern only (the first
installed; models of other dof counts keep the whole upper triangle filled)."""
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

    def mask(self, n: int | None = None) -> np.ndarray:
        """(n, n) bool, n >= nv (default nv): the entries this pattern may hold, dofs past nv
        (MuJoCo Warp's padding) counted with the dense trailing block."""
        i, j = np.indices((n or self.nv,) * 2)
        return (np.abs(i - j) <= self.bandwidth) | (i >= self.band_dofs) | (j >= self.band_dofs)

    @property
    def mapped_fill(self) -> bool:
        """Whether the pattern's upper-triangle entries, band rows at their full width, are
        fewer than the whole upper triangle's, so that a fill launched over the latter can
        give each of them a thread (`_fill_kernel`); true unless the band is wider than
        about half its dofs."""
        return 2 * self.bandwidth + 1 <= self.band_dofs

    def covers(self, pattern: np.ndarray) -> bool:
        return not (np.triu(pattern) & ~self.mask()).any()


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
    if mjm.opt.integrator == mujoco.mjtIntegrator.mjINT_DISCRETE:
        # the discrete integrator's Newton H adds actuator, tendon and flex metrics and its own
        # qH: no structure assumed
        return np.ones((nv, nv), dtype=bool)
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


@functools.cache
def _kernel(bandwidth: int, arrow: int):
    """The factorize-and-solve kernel for a band of half-width `bandwidth` and `arrow` dense
    trailing dofs (static sizes: Warp unrolls every loop over them, so the rows in flight are
    indexed by constants and a GPU can keep them in registers).

    One thread per world streams down the band: row i of the upper factor U (H = U' U) needs
    only the `bandwidth` rows above it, kept in slots shifted by one each row, while each row's
    contribution to the arrow block's Schur complement and to the forward solve's arrow
    entries is accumulated as it goes; the band rows are written once to the workspace (as
    (entry, world), so that a GPU's threads store adjacent addresses) and read once more by the
    back substitution."""
    import warp as wp

    b, k = bandwidth, arrow
    slots, side = max(b, 1), max(k, 1)  # Warp has no empty matrices
    row = b + 1 + k  # a band row's stored entries: U[i, i..i+b], then U[i, arrow]
    band_t = wp.types.vector(length=b + 1, dtype=wp.float32)
    rows_t = wp.types.matrix(shape=(slots, b + 1), dtype=wp.float32)  # slot s: row i - b + s
    arrows_t = wp.types.matrix(shape=(slots, side), dtype=wp.float32)
    slot_t = wp.types.vector(length=slots, dtype=wp.float32)
    square_t = wp.types.matrix(shape=(side, side), dtype=wp.float32)
    side_t = wp.types.vector(length=side, dtype=wp.float32)

    @wp.kernel(enable_backward=False, module="unique")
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
        up = rows_t()  # U's rows i - b .. i - 1 (zeros above the first row): entries i - b + s + e
        ua = arrows_t()  # their arrow entries
        yr = slot_t()  # their forward-solve entries
        schur = square_t()  # sum over band rows p of U[p, arrow]' U[p, arrow]
        fwd = side_t()  # sum over band rows p of U[p, arrow] y[p]
        for i in range(nb):
            # slot s's row meets column i at its entry b - s
            s = h[w, i, i]
            for q in range(b):
                s -= up[q, b - q] * up[q, b - q]
            dii = wp.sqrt(wp.max(s, 1.0e-30))
            inv = 1.0 / dii
            new = band_t()
            new[0] = dii
            for d in range(1, b + 1):
                if i + d < nb:  # rows past the band's end get zeros: nothing reads them as nonzero
                    s = h[w, i, i + d]
                    for q in range(d, b):
                        s -= up[q, b - q] * up[q, b - q + d]
                    new[d] = s * inv
            new_a = side_t()
            for a in range(k):
                s = h[w, i, nb + a]
                for q in range(b):
                    s -= up[q, b - q] * ua[q, a]
                new_a[a] = s * inv
            # forward substitution U' y = grad, as far as row i
            s = grad[w, i]
            for q in range(b):
                s -= up[q, b - q] * yr[q]
            yi = s * inv
            for a in range(k):
                fwd[a] = fwd[a] + new_a[a] * yi
                for c in range(a, k):
                    schur[a, c] = schur[a, c] + new_a[a] * new_a[c]
            base = i * row
            for d in range(b + 1):
                u[base + d, w] = new[d]
            for a in range(k):
                u[base + b + 1 + a, w] = new_a[a]
            u[y0 + i, w] = yi
            # shift: row i becomes the last slot
            for q in range(b - 1):
                for e in range(b + 1):
                    up[q, e] = up[q + 1, e]
                for a in range(k):
                    ua[q, a] = ua[q + 1, a]
                yr[q] = yr[q + 1]
            if wp.static(b > 0):
                for e in range(b + 1):
                    up[b - 1, e] = new[e]
                for a in range(k):
                    ua[b - 1, a] = new_a[a]
                yr[b - 1] = yi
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
        # back substitution through the band, the last b solutions in slots (x[i + 1 + q] in q)
        xr = slot_t()
        for r in range(nb):
            i = nb - 1 - r
            base = i * row
            s = u[y0 + i, w]
            for d in range(1, b + 1):
                s -= u[base + d, w] * xr[d - 1]
            for a in range(k):
                s -= u[base + b + 1 + a, w] * xa[a]
            x = s / u[base, w]
            for q in range(b - 1):
                xr[b - 1 - q] = xr[b - 2 - q]
            if wp.static(b > 0):
                xr[0] = x
            search[w, i] = -x
            sd += x * x
            nd += grad[w, i] * x
        search_dot[w] = sd
        newton_decrement[w] = nd

    return factorize_solve


def _factorize_solve(m, d, ctx, skip_unchanged: bool = False, skip_noflip: bool = False):
    """MuJoCo Warp's `_cholesky_factorize_solve`, structured where a plan fits."""
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    split = _PLANS.get(m.nv)
    if (split is None or skip_unchanged or solver._use_incremental(m) or ctx.compact_m_full is not None
            or ctx.hfactor.shape[1] * ctx.hfactor.shape[2] < split.workspace_entries):
        if _FILL is not None and m.nv == _FILL.nv and m.is_sparse and ctx.compact_m_full is None:
            _zero_outside(_FILL, ctx.h)  # the pattern-only fill left those entries unwritten
        return _ORIGINAL(m, d, ctx, skip_unchanged, skip_noflip)
    nworld = ctx.hfactor.shape[0]
    workspace = ctx.hfactor.reshape((ctx.hfactor.shape[1] * ctx.hfactor.shape[2], nworld))
    factorize_solve(split, ctx.done, ctx.h, ctx.grad, workspace, ctx.search, ctx.search_dot, ctx.newton_decrement)


def _takes_every_solve(m, split: "ArrowBand | None") -> bool:
    """Whether every factorization of a solve on MuJoCo Warp model `m` goes to `split`'s kernel
    (`_factorize_solve`'s fallbacks aside from the context's size: the incremental Hessian of
    pyramidal cones and sleeping dofs' compaction go to MuJoCo Warp's dense factor)."""
    from mujoco.mjx.third_party.mujoco_warp._src import solver, types

    return (split is not None and m.opt.solver == types.SolverType.NEWTON and not solver._use_incremental(m)
            and not m.opt.enableflags & types.EnableBit.SLEEP)


def _create_solver_context(m, d):
    """MuJoCo Warp's `solver._create_solver_context`, with `hfactor` (nworld, 1,
    workspace_entries) where the structured factorization takes every solve of `m`: it is that
    kernel's workspace and nothing else reads it. Elsewhere MuJoCo Warp's own context."""
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    split = _PLANS.get(m.nv)
    if not _takes_every_solve(m, split):
        return _ORIGINAL_CONTEXT(m, d)
    import warp as wp

    with _CONTEXT_LOCK:  # the dense factor's size test reads this module constant
        dim, solver._BLOCK_CHOLESKY_DIM = solver._BLOCK_CHOLESKY_DIM, m.nv
        try:
            ctx = _ORIGINAL_CONTEXT(m, d)  # every array but hfactor, which it leaves (nworld, 0, 0)
        finally:
            solver._BLOCK_CHOLESKY_DIM = dim
    ctx.hfactor = wp.empty((d.nworld, 1, split.workspace_entries), dtype=float)
    return ctx


def factorize_solve(split: ArrowBand, done, h, grad, workspace, search, search_dot, newton_decrement) -> None:
    """For each world not `done`: factorize h (nworld, >= nv, >= nv; upper triangle read) in the
    pattern of `split` into `workspace` (>= workspace_entries, nworld), then search = -h^-1 grad,
    search_dot = |h^-1 grad|^2, newton_decrement = grad . h^-1 grad (Warp arrays)."""
    import warp as wp

    wp.launch(_kernel(split.bandwidth, split.arrow_dofs), dim=h.shape[0],
              inputs=[split.band_dofs, done, h, grad, workspace],
              outputs=[search, search_dot, newton_decrement])


def _outside(split: ArrowBand):
    """A Warp function: whether upper-triangle entry (i, j) of H lies outside `split`'s pattern."""
    import warp as wp

    nb, b = split.band_dofs, split.bandwidth

    @wp.func
    def outside(i: int, j: int) -> bool:
        return j < nb and j - i > b

    return outside


@functools.cache
def _fill_kernel(split: ArrowBand):
    """MuJoCo Warp's `_update_gradient_init_h_sparse` kernel (H = M, upper triangle, identity on
    padded dofs; same arguments and launch: one thread per upper-triangle entry), writing for
    models of `split.nv` dofs only the entries in `split`'s pattern: the structured
    factorization reads no others. Its first threads map straight onto the pattern's entries
    (row by row: the band, then the arrow's and padding's columns; then the trailing block's
    triangle) and the rest, ~80 % here, return at once: on an H200 the fill took as long with
    the other entries merely skipped (0.41 against 0.45 ms at 4,096 worlds), bound by its
    threads' own work rather than by its writes."""
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    planned, nb, b, outside, mapped = split.nv, split.band_dofs, split.bandwidth, _outside(split), split.mapped_fill

    @wp.kernel(module="unique", enable_backward=False)
    def fill(
        nv: int, M_elemid: wp.array2d[int], M_in: wp.array2d[float], cdof_dof_in: wp.array2d[int],
        ctx_done_in: wp.array[bool], ctx_h_out: wp.array3d[float],
    ):
        worldid, elementid = wp.tid()
        n = ctx_h_out.shape[1]
        tail = n - nb  # the arrow's dofs and the padding
        width = b + 1 + tail  # a band row's entries: the diagonal, the band, the tail's columns
        on_pattern = wp.static(mapped) and nv == planned
        # The idle threads leave on arithmetic alone, before the memory read below.
        if on_pattern and elementid >= nb * width + tail * (tail + 1) // 2:
            return
        if ctx_done_in[worldid]:
            return
        i = int(0)
        j = int(0)
        if on_pattern:
            if elementid < nb * width:
                i = elementid // width
                r = elementid - i * width
                if r <= b:
                    j = i + r
                    if j >= nb:  # past the band's end
                        return
                else:
                    j = nb + r - b - 1
            else:
                a, c = solver._upper_triangle_index(elementid - nb * width, tail)
                i = nb + a
                j = nb + c
        else:
            i, j = solver._upper_triangle_index(elementid, n)
            if nv == planned and outside(i, j):
                return
        if j >= nv:  # identity on padded dofs keeps the factorization well conditioned
            ctx_h_out[worldid, i, j] = wp.where(i == j, 1.0, 0.0)
            return
        elemid = M_elemid[j, i]  # sparse M is stored in the lower triangle
        if elemid >= 0:
            ctx_h_out[worldid, i, j] = M_in[worldid, elemid]
        else:
            ctx_h_out[worldid, i, j] = 0.0

    return fill


def _init_h(compact: bool):
    """Stands in for MuJoCo Warp's `_update_gradient_init_h_sparse(compact)` factory."""
    if compact or _FILL is None:  # the compact path's H is in compacted coordinates
        return _ORIGINAL_FILL(compact)
    return _fill_kernel(_FILL)


@functools.cache
def _zero_kernel(split: ArrowBand):
    """A kernel zeroing h's upper-triangle entries outside `split`'s pattern, one thread per
    entry of every world."""
    import warp as wp
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    outside = _outside(split)

    @wp.kernel(module="unique", enable_backward=False)
    def zero(h: wp.array3d[float]):
        worldid, elementid = wp.tid()
        i, j = solver._upper_triangle_index(elementid, h.shape[1])
        if outside(i, j):
            h[worldid, i, j] = 0.0

    return zero


def _zero_outside(split: ArrowBand, h) -> None:
    """Zero h's entries outside `split`'s pattern (all worlds), for MuJoCo Warp's dense
    factorization where it still runs on a model whose H was filled in that pattern."""
    import warp as wp

    n = h.shape[1]
    wp.launch(_zero_kernel(split), dim=(h.shape[0], n * (n + 1) // 2), inputs=[h])


def install(mjm: mujoco.MjModel) -> ArrowBand | None:
    """Use the structured factorization for models of `mjm`'s dof count; returns the plan, or
    None (MuJoCo Warp's own factorization stays) where the structure does not pay."""
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    split = plan(hessian_pattern(mjm))
    if split is None:
        return None
    if _PLANS.get(mjm.nv, split) != split:
        raise ValueError(f"a different Hessian structure is already installed for nv = {mjm.nv}")
    global _ORIGINAL, _ORIGINAL_FILL, _ORIGINAL_CONTEXT, _FILL
    if _ORIGINAL is None:
        _ORIGINAL = solver._cholesky_factorize_solve
        solver._cholesky_factorize_solve = _factorize_solve
        _ORIGINAL_FILL = solver._update_gradient_init_h_sparse
        solver._update_gradient_init_h_sparse = _init_h
        _ORIGINAL_CONTEXT = solver._create_solver_context
        solver._create_solver_context = _create_solver_context
    _PLANS[mjm.nv] = split
    if _FILL is None:
        _FILL = split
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
    global _ORIGINAL, _ORIGINAL_FILL, _ORIGINAL_CONTEXT, _FILL
    from mujoco.mjx.third_party.mujoco_warp._src import solver

    if _ORIGINAL is not None:
        solver._cholesky_factorize_solve = _ORIGINAL
        solver._update_gradient_init_h_sparse = _ORIGINAL_FILL
        solver._create_solver_context = _ORIGINAL_CONTEXT
        _ORIGINAL = _ORIGINAL_FILL = _ORIGINAL_CONTEXT = None
    _FILL = None
    _PLANS.clear()
