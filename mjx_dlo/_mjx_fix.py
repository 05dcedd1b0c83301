"""mujoco-mjx 4.1.0's constraint solver for MJX 3.17.0's JAX implementation (`install`).

Found on this scene: MJX 3.17's Newton line search, elliptic cones, evaluates each contact's
tangential force as sqrt(uu + alpha (2 uv + alpha vv)). Where the Newton step zeroes a contact's
tangential force, float32 cancellation makes that sum slightly negative (-1e-6 from uu = 8 when
the fingers close on the rod at E = 1e6): the step's cost is NaN, every comparison in the line
search is false, it returns no step, the cost does not change, and the solver stops as if
converged (so 8, 16 or 50 iterations give the same answer) with forces of hundreds of newtons
where MuJoCo's C engine finds 10 N; a few steps later the episode has blown up. Whether it
happens depends on rounding (batch size, XLA's emitters, the start posture at 1e-6 rad).
4.1.0 computes the same square as (u_par + alpha |v|)^2 + u_perp^2, a sum of squares
(`_mjx_solver` is that file, verbatim but for its docstring). Recorded case:
tests/data/mjx_stall_state.npz.

Only MJX's JAX implementation runs this solver; MuJoCo Warp has its own, which tests the sum's
sign before its square root (third_party/mujoco_warp/_src/solver.py in 3.17). The replacement is made
only for the exact solver.py of mujoco-mjx 3.17.0 (by hash), where it was checked against the C
engine; other releases keep their own.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import pathlib

from mujoco.mjx._src import forward, inverse
from mujoco.mjx._src import solver as installed_solver

from mjx_dlo import _mjx_solver

FIXED_RELEASE = "3.17.0"
"""The mujoco-mjx release whose solver is replaced."""
FIXED_SOLVER_SHA256 = "5342e12f69ff628aae9ba2460ff1bc355218313daed087c2dd608befaf1cebaf"
"""sha256 of that release's mujoco/mjx/_src/solver.py."""


def needed() -> bool:
    """True where the installed MJX is the release whose solver `install` replaces."""
    try:
        version = importlib.metadata.version("mujoco-mjx")
    except importlib.metadata.PackageNotFoundError:
        return False
    digest = hashlib.sha256(pathlib.Path(installed_solver.__file__).read_bytes()).hexdigest()
    return version == FIXED_RELEASE and digest == FIXED_SOLVER_SHA256


def installed() -> bool:
    return forward.solver is _mjx_solver


def use(solver) -> None:
    """Points MJX's forward and inverse dynamics at a solver module (`install`; benchmarks
    compare the installed one)."""
    forward.solver = solver
    inverse.solver = solver


def install() -> bool:
    """Points MJX's forward and inverse dynamics at the vendored solver where `needed`.

    MJX looks the solver module up when a step is traced, so this must run before the first
    trace; `mjx_dlo.sim` calls it on import. Idempotent; returns whether it is in place."""
    if needed():
        use(_mjx_solver)
    return installed()
