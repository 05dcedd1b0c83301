"""XLA:CPU's classic emitters for everything that runs MJX or the arm's kinematics (`classic_jit`).

XLA:CPU's fusion emitters (its default code generator) turn MJX's body-tree kinematics, a
chain of small quaternion products down the Panda's 11 levels, into a few large fusions that
recompute their producers: `mjx.kinematics` of the arm alone takes 30 ms on a 2-core CPU,
1 ms with XLA's classic emitters (jaxlib 0.10.2). Measured in one process
(`benchmarks/cpu_emitters.py`, benchmarks/results/cpu_emitters_2026-12-15/): the controller's
3-iteration solve, which the C engine calls every control step, 52.6 ms -> 0.36 ms; an 8 s
C-engine episode 8.7 s -> 4.0 s; MJX's full-scene control step at 2 envs 22.8 -> 213
env-steps/s, its compile 44.5 -> 23.6 s.

MJX's step first kept the default emitters because a batch of one episode at E = 1e6 diverged
under either emitter; that was MJX 3.17's elliptic-cone line search (`mjx_dlo._mjx_fix`), not
the emitters. With 4.1's solver both emitters stay within 0.06 mm of the C engine on those
episodes (`benchmarks/mjx_solver.py`, benchmarks/results/mjx_solver_2026-12-15/).
`tests/test_xla.py` checks the controller under both emitters; test_mjx.py and
test_mjx_solver.py compare MJX's step, compiled with the classic ones, with the C engine.

The option is passed per computation (jax.jit's compiler_options), where an unknown one fails
that compile, and only for the jaxlib releases where it was checked; GPU code ignores it.
"""

from __future__ import annotations

import functools
import importlib.metadata

import jax

CLASSIC_EMITTERS = {"xla_cpu_use_fusion_emitters": False}
"""The compiler option (a DebugOptions field, shared by XLA's backends) that selects them."""
CHECKED_JAXLIB = ((0, 10),)
"""jaxlib (major, minor) releases known to have the option (0.10.2 checked)."""


def release(version: str | None) -> tuple[int, int] | None:
    try:
        major, minor = version.split(".")[:2]
        return int(major), int(minor)
    except (AttributeError, ValueError):
        return None


def classic_emitter_options(jaxlib_version: str | None) -> dict[str, bool]:
    """Compiler options selecting XLA:CPU's classic emitters, or none where not checked."""
    return dict(CLASSIC_EMITTERS) if release(jaxlib_version) in CHECKED_JAXLIB else {}


@functools.cache
def classic_options() -> dict[str, bool]:
    """The options `classic_jit` passes with the installed jaxlib."""
    try:
        version = importlib.metadata.version("jaxlib")
    except importlib.metadata.PackageNotFoundError:
        version = None
    return classic_emitter_options(version)


def classic_jit(fun, **jit_kwargs):
    """`jax.jit` with XLA:CPU's classic emitters where the installed jaxlib is checked."""
    return jax.jit(fun, compiler_options=classic_options() or None, **jit_kwargs)
