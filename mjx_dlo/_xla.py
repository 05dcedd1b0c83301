"""XLA:CPU's classic emitters for the arm's kinematics (`kinematics_jit`).

XLA:CPU's fusion emitters (its default code generator) turn MJX's body-tree kinematics, a
chain of small quaternion products down the Panda's 11 levels, into a few large fusions that
recompute their producers: `mjx.kinematics` of the arm alone takes 30 ms on a 2-core CPU,
1 ms with XLA's classic emitters (jaxlib 0.10.2). Measured in one process
(`benchmarks/cpu_emitters.py`, benchmarks/results/cpu_emitters_2026-12-15/): the controller's
3-iteration solve, which the C engine calls every control step, 52.6 ms -> 0.36 ms; an 8 s
C-engine episode 8.7 s -> 4.0 s.

Only the controller's kinematics get them here; MJX's physics step keeps XLA's default,
although it too runs 9.3x as fast with the classic emitters (22.8 -> 213 env-steps/s at 2
envs): a batch of one episode at E = 1e6 on the 1.2 s short probe diverges in MJX's JAX
implementation when the fingers close, under either emitter, depending on float32 rounding
(the default emitters diverge there with this module's start posture and did not with the
default-emitter posture; from one state, one step's constraint forces of 374 N against
0.04 N). Until that sensitivity is understood, the step's code generation stays as it was.
The kinematics are closed-form, with no solver to converge, and `tests/test_xla.py` checks
them against the default emitters.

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
def kinematics_options() -> dict[str, bool]:
    """The options `kinematics_jit` passes with the installed jaxlib."""
    try:
        version = importlib.metadata.version("jaxlib")
    except importlib.metadata.PackageNotFoundError:
        version = None
    return classic_emitter_options(version)


def kinematics_jit(fun, **jit_kwargs):
    """`jax.jit` of a kinematics-only function (no iterative solver), with the classic emitters."""
    return jax.jit(fun, compiler_options=kinematics_options() or None, **jit_kwargs)
