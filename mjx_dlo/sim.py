"""The batched cable-and-arm simulator on MJX: pure `reset` / `step` functions over a State.

One `Simulator` holds the compiled model and its name-derived addresses; its methods are
pure functions of a `SimState` pytree, so they jit and vmap. A control step (10 Hz) turns an
action [gripper, dx, dy, dz] into joint targets by differential IK and then runs
`Scene.substeps` physics steps, each of which first writes the rod's bending forces
(computed in JAX from this step's positions and velocities) into `qfrc_applied`. The
stiffness is a per-episode input (a leaf of the state), so `vmap` over episodes gives each
its own E with one compiled model.

`impl="jax"` runs MJX's JAX implementation (CPU or GPU); `impl="warp"` runs MuJoCo Warp
kernels through MJX (NVIDIA GPU, `pip install mujoco-mjx[warp]`); `auto` picks warp when a
GPU and warp are present. `mjx_dlo.native` steps the same model in MuJoCo's C engine.
Importing this module gives MJX 3.17's JAX implementation 4.1's constraint solver
(`mjx_dlo._mjx_fix`: 3.17's elliptic-cone line search can stall on a NaN and return wrong
contact forces).
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from mujoco import mjx

from mjx_dlo import _mjx_fix, _warp_newton, controller, probes, rod
from mjx_dlo._threads import on_a_thread
from mjx_dlo._warp_newton import FACTORIZATIONS
from mjx_dlo._xla import classic_jit
from mjx_dlo.config import CABLE, GRAPH_MODES, PANDA, PROBE, SCENE, Cable, Panda, Probe, Scene
from mjx_dlo.scene import SceneIndex, build_model

_mjx_fix.install()  # before any step is traced

IMPLS = ("auto", "jax", "warp")


def resolve_impl(impl: str) -> str:
    """'auto' -> 'warp' on a GPU with MuJoCo Warp installed, else 'jax'."""
    if impl not in IMPLS:
        raise ValueError(f"unknown impl {impl!r}: choose one of {', '.join(IMPLS)}")
    if impl != "auto":
        return impl
    try:
        import warp  # noqa: F401
    except ImportError:
        return "jax"
    return "warp" if jax.default_backend() == "gpu" else "jax"


@struct.dataclass
class SimState:
    data: mjx.Data
    stiffness: jax.Array  # () bending Young's modulus E [Pa]
    tcp_target: jax.Array  # (3,) commanded TCP position [m]
    q_cmd: jax.Array  # (7,) commanded arm joints [rad]
    grip: jax.Array  # () last gripper command in [0, 1]
    rest: jax.Array  # (25, 3) tracked node positions at t = 0 [m]
    step: jax.Array  # () control steps taken since t = 0


WARP_STEP_MODULES = tuple(f"mujoco.mjx.third_party.mujoco_warp._src.{name}" for name in (
    "smooth", "passive", "derivative", "forward", "solver", "support", "constraint")) + ("mujoco.mjx.warp.ffi",)
"""The Warp modules, defined at import, whose kernels a step of this scene loads at its first call
(Warp's "Module ... load" lines; tests/test_cli.py checks the list). On a bare machine Warp builds
each then, one after another: 21.2 s of the 35.0 s of builds on the 2-core CPU (smooth 7.4 s
alone); the rest are kernels made by factories at that call."""


def build_warp_modules(bending_solver: str | None = None, workers: int | None = None,
                       model: mujoco.MjModel | None = None, contacts: int = 1, constraints: int = 1) -> float:
    """Builds (or loads from Warp's kernel cache) `WARP_STEP_MODULES`, implicit bending's Warp
    kernel for `bending_solver` ("warp" or "warp_fused"; others have none) and, given `model`,
    every module its MuJoCo Warp step launches (`_warp_walk.step_modules`, with `contacts` and
    `constraints` per world: the kernels MuJoCo Warp's factories make at the first step), on the
    devices JAX computes on, in `workers` threads (default one per CPU core: Warp's compilers run
    outside the GIL), so that the first step does not build them one after another. Returns the
    seconds it took. On the 2-core CPU, from an empty Warp cache (implicit_2ms_warp_fused, 2 envs,
    without `model`): this 14.5 s and the first step 30.8 s, against a first step of 49.3 s
    without it (README)."""
    import warp as wp
    from warp._src.context import user_modules

    from mjx_dlo import _warp_rod, _warp_walk

    t0 = time.perf_counter()
    wp.init()
    devices = list(dict.fromkeys("cpu" if d.platform == "cpu" else f"cuda:{d.local_hardware_id}"
                                 for d in jax.local_devices()))
    walked = _warp_walk.step_modules(model, devices[0], contacts, constraints) if model is not None else []
    walked_names = {module.name for module, _ in walked}
    jobs = [(user_modules[name], None) for name in WARP_STEP_MODULES if name in user_modules and name not in walked_names]
    jobs += walked
    factory = {"warp": _warp_rod._solver, "warp_fused": _warp_rod._fused}.get(bending_solver)
    bending = None
    if factory is not None:
        kernel = factory()
        bending = kernel.kernel.module
        jobs.append((bending, kernel.block_dim))
    # One job per module and block size, longest first (a stable sort): the modules defined at
    # import (smooth, passive, derivative and forward 7.5-8.5 s each on one H100's host), the
    # bending kernel (5.5 s), then the factories' (mostly under 1 s; one 7.3 s).
    jobs.sort(key=lambda job: 0 if job[0].name in WARP_STEP_MODULES else 1 if job[0] is bending else 2)
    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as pool:
        for done in [pool.submit(wp.force_load, device=devices, modules=[module], block_dim=size, max_workers=0)
                     for module, size in jobs]:
            done.result()
    return time.perf_counter() - t0


def warp_graph_mode(name: str):
    """The `warp.JaxCallableGraphMode` named by a `GRAPH_MODES` entry."""
    import warp as wp

    return getattr(wp.JaxCallableGraphMode, name.upper())


class Simulator:
    """Physics of the Panda-and-cable scene, batched with vmap."""

    def __init__(self, impl: str = "auto", cable: Cable = CABLE, scene: Scene = SCENE,
                 panda: Panda = PANDA, probe: Probe = PROBE, nworld: int | None = None,
                 njmax: int | None = None, factorization: str = FACTORIZATIONS[0],
                 graph_mode: str | None = None, build_ahead: bool = False):
        """`njmax`: MuJoCo Warp's constraint rows per world (default `constraints_per_world`);
        a bound below an episode's rows drops constraints, so it is a benchmark's knob.
        `factorization` (warp only): how MuJoCo Warp's Newton solver factorizes its Hessian,
        "structured" (`mjx_dlo._warp_newton`: the rod's band and the arm's arrow only; faster
        on a GPU) or "dense" (MuJoCo Warp's own); the same solution but for float32 rounding. It
        is set for the whole process, so the last Simulator built decides.
        `graph_mode` (warp only): how Warp runs MuJoCo Warp's step inside the XLA program, one of
        `GRAPH_MODES` (default MJX's: "warp" on a GPU, "jax" on a CPU); the same physics, other
        memory and launch costs.
        `build_ahead` (warp only): Warp's modules build on a host thread (`build_warp_modules`)
        instead of here: `rollout` compiles its step meanwhile and runs it once they are built,
        and `batched`'s functions wait for them first (`warp_ready`). Functions of this Simulator
        traced into another program must not run before `warp_ready()`."""
        if factorization not in FACTORIZATIONS:
            raise ValueError(f"factorization {factorization!r} is not one of {', '.join(FACTORIZATIONS)}")
        if graph_mode is not None and graph_mode not in GRAPH_MODES:
            raise ValueError(f"graph mode {graph_mode!r} is not one of {', '.join(GRAPH_MODES)}")
        self.cable, self.scene, self.panda, self.probe = cable, scene, panda, probe
        self.impl = resolve_impl(impl)
        self.mj_model = build_model(cable, scene, panda)
        self.index = SceneIndex.of(self.mj_model, cable)
        self.kinematics = controller.arm_kinematics()
        self.graph_mode = graph_mode if self.impl == "warp" else None
        modes = {"graph_mode": warp_graph_mode(graph_mode)} if self.graph_mode else {}
        self.model = mjx.put_model(self.mj_model, impl=self.impl, **modes)
        extra = {}
        self.factorization = factorization if self.impl == "warp" else None
        if self.impl == "warp":
            _warp_newton.use(self.mj_model, factorization)
            # MuJoCo Warp allocates contacts for all worlds at once.
            extra = dict(naconmax=(nworld or 1) * self.contacts_per_world(), njmax=njmax or self.constraints_per_world())
        self._data0 = mjx.make_data(self.mj_model, impl=self.impl, **extra)
        self._warp_build = None
        self._steps: dict[int, Any] = {}  # rollout's compiled step per batch size
        if self.impl == "warp":
            implicit = scene.bending_integration == "implicit"
            build = functools.partial(build_warp_modules, scene.bending_solver if implicit else None,
                                      model=self.mj_model, contacts=self.contacts_per_world(),
                                      constraints=extra["njmax"])
            if build_ahead:
                self._warp_build = on_a_thread(build, "warp-build")
            else:
                build()
        self.vertex_pos0 = jnp.asarray(self.mj_model.body_pos[self.index.vertex_bodies])
        self.rest_lengths = jnp.full(cable.segments, cable.segment_length)
        self.vertex_masses = jnp.asarray(self.index.vertex_masses(self.mj_model), jnp.float32)
        self.tracked = jnp.asarray(cable.tracked_vertices)

    # -- sizes -----------------------------------------------------------------------------
    def contacts_per_world(self) -> int:
        """Upper bound on contacts: every rod sphere on the table and on both pads."""
        return 3 * self.cable.vertices

    def constraints_per_world(self) -> int:
        return constraint_rows_bound(self.mj_model, self.contacts_per_world())

    # -- reading the physics ---------------------------------------------------------------
    def vertices(self, data: mjx.Data) -> jax.Array:
        """Rod vertex positions (49, 3) [m], exact from qpos (xpos lags one physics step)."""
        return self.vertex_pos0 + data.qpos[self.index.vertex_qpos]

    def vertex_velocities(self, data: mjx.Data) -> jax.Array:
        return data.qvel[self.index.vertex_dofs]

    def tcp(self, data: mjx.Data) -> jax.Array:
        return data.site_xpos[self.index.tcp_site]

    def gripper_opening(self, data: mjx.Data) -> jax.Array:
        """Finger opening as a fraction of full travel: 1 open, 0 closed."""
        return jnp.sum(data.qpos[self.index.finger_qpos]) / (2 * self.panda.finger_travel)

    # -- stepping --------------------------------------------------------------------------
    def bending_forces(self, data: mjx.Data, stiffness: jax.Array) -> jax.Array:
        """This instant's bending (and damping) forces on the rod's vertices (49, 3) [N]."""
        other = None
        if self.scene.bending_lagged_forces and self.scene.bending_integration == "implicit":
            other = other_vertex_forces(data, self.index.vertex_dofs)
        return rod.applied_forces(
            self.vertices(data), self.vertex_velocities(data), stiffness * self.cable.second_moment,
            self.rest_lengths, self.cable.damping, self.vertex_masses, self.mj_model.opt.timestep,
            self.scene.bending_integration, self.scene.bending_hessian, self.scene.bending_theta,
            self.scene.bending_gamma, other, self.scene.bending_solver,
        )

    def physics_step(self, data: mjx.Data, stiffness: jax.Array) -> mjx.Data:
        """One MJX step with this instant's bending forces applied."""
        forces = self.bending_forces(data, stiffness)
        qfrc = jnp.zeros_like(data.qfrc_applied).at[self.index.vertex_dofs].set(forces)
        return mjx.step(self.model, data.replace(qfrc_applied=qfrc))

    def step(self, state: SimState, action: jax.Array) -> SimState:
        """One control step (1 / control_hz seconds) for action [gripper, dx, dy, dz]."""
        return self.step_recorded(state, action)[0]

    def step_recorded(self, state: SimState, action: jax.Array,
                      record: Callable[[mjx.Data], Any] = lambda data: ()) -> tuple[SimState, Any]:
        """`step`, also returning `record(data)` after each of its physics steps, stacked along
        a leading axis of `Scene.substeps`: what happens inside a control interval (the
        constraint solver's iterations, say) for diagnostics. Pure and jittable, like `step`."""
        tcp_target, q_new, grip = controller.command(self.kinematics, state.tcp_target, state.q_cmd, action)
        n = self.scene.substeps
        fingers = controller.finger_target(grip, self.panda)

        def substep(data, k):
            # Joint targets move linearly over the interval, so the arm never jumps.
            q = state.q_cmd + (q_new - state.q_cmd) * (k + 1) / n
            ctrl = data.ctrl.at[self.index.arm_actuators].set(q).at[self.index.gripper_actuator].set(fingers)
            data = self.physics_step(data.replace(ctrl=ctrl), state.stiffness)
            return data, record(data)

        data, records = jax.lax.scan(substep, state.data, jnp.arange(n))
        return state.replace(data=data, tcp_target=tcp_target, q_cmd=q_new, grip=grip, step=state.step + 1), records

    def init(self, stiffness: jax.Array, q0: jax.Array, tcp0: jax.Array, pinned: jax.Array) -> SimState:
        """The cable straight on the table, the arm at q0 with open fingers, not yet settled."""
        d = self._data0
        travel = self.panda.finger_travel
        qpos = d.qpos.at[self.index.arm_qpos].set(q0).at[self.index.finger_qpos].set(travel)
        ctrl = d.ctrl.at[self.index.arm_actuators].set(q0).at[self.index.gripper_actuator].set(travel)
        eq_active = d.eq_active.at[self.index.pin_equalities].set(pinned)
        return SimState(
            data=d.replace(qpos=qpos, ctrl=ctrl, eq_active=eq_active),
            stiffness=jnp.asarray(stiffness, jnp.float32), tcp_target=jnp.asarray(tcp0, jnp.float32),
            q_cmd=jnp.asarray(q0, jnp.float32), grip=jnp.zeros(()), rest=jnp.zeros((len(self.tracked), 3)),
            step=jnp.zeros((), jnp.int32),
        )

    def mark_rest(self, state: SimState) -> SimState:
        """Declares the current instant t = 0: the features' rest positions are taken here."""
        data = state.data.replace(time=jnp.zeros_like(state.data.time))
        return state.replace(data=data, rest=self.vertices(data)[self.tracked], step=jnp.zeros((), jnp.int32))

    def reset(self, stiffness, q0, tcp0, pinned) -> SimState:
        """`init`, then one control interval holding still so that the rod settles onto its
        contacts, then `mark_rest`. Pure and jittable, like `step`."""
        return self.mark_rest(self.step(self.init(stiffness, q0, tcp0, pinned), jnp.zeros(4)))

    # -- signals (the dataset layout, reused by the RL environment) ------------------------
    def features(self, state: SimState) -> jax.Array:
        return deformation(self.vertices(state.data)[self.tracked], state.rest)

    def proprio(self, state: SimState) -> jax.Array:
        d = state.data
        return proprioception(
            d.qpos[self.index.arm_qpos], d.qvel[self.index.arm_dofs], self.tcp(d),
            self.vertices(d)[self.cable.midpoint_vertex], self.gripper_opening(d), state.step / (self.probe.steps - 1),
        )

    # -- scripted episodes -----------------------------------------------------------------
    def observe(self, state: SimState) -> tuple[jax.Array, jax.Array]:
        return self.features(state), self.proprio(state)

    def warp_ready(self) -> None:
        """Returns once Warp's modules are built (at once without `build_ahead`); raises the
        build's error."""
        if self._warp_build is not None:
            self._warp_build.result()

    @functools.cached_property
    def batched(self):
        """`_jitted`'s functions; with `build_ahead`, each waits for Warp's modules first."""
        if self._warp_build is None:
            return self._jitted

        def after_build(fn):
            @functools.wraps(fn)
            def call(*args):
                self.warp_ready()
                return fn(*args)
            return call

        return {name: after_build(fn) for name, fn in self._jitted.items()}

    @functools.cached_property
    def _jitted(self):
        """vmapped, jitted init / step / mark_rest / observe, compiled once per batch size.

        Episodes are stepped from the host, one jitted control step at a time: on XLA:CPU a
        scan over the 80 control steps around the inner scan of physics steps took 14 min to
        compile, the control step alone 40 s; each call runs 100 physics steps, so the 80
        dispatches cost nothing measurable.
        """
        plan_axes = (0, None, None, None)
        return {  # classic_jit: XLA:CPU's classic emitters run MJX's step 9x as fast (mjx_dlo._xla)
            "init": classic_jit(jax.vmap(self.init, in_axes=plan_axes)),
            "init_each": classic_jit(jax.vmap(self.init)),  # a plan per episode (probe design)
            "step": classic_jit(jax.vmap(self.step)),
            "mark_rest": classic_jit(jax.vmap(self.mark_rest)),
            "observe": classic_jit(jax.vmap(self.observe)),
        }

    def rollout(self, stiffness, actions, q0, tcp0, pinned,
                started: Callable[[], None] | None = None) -> dict[str, np.ndarray]:
        """A batch of episodes, one per stiffness (B,) [Pa], all under actions (steps, 4);
        or each under its own plan: actions (B, steps, 4), q0 (B, 7), tcp0 (B, 3), pinned (B,).
        `started` is called once the batch's steps are compiled and Warp's modules built, just
        before the first step: from there to the return the host mostly waits on the device.
        No Warp array may be made and no program run beside the steps (`compare.Beside`'s `setup`).

        Returns features (B, steps, 75), state (B, steps, 22), action (B, steps, 4) and the
        tracked nodes' t = 0 positions nodes0 (B, 25, 3); record k
        is taken at t_k, action k is issued right after it (the last one starts no interval).
        """
        f = self._jitted
        stiffness = jnp.asarray(stiffness, jnp.float32)
        batch = stiffness.shape[0]
        actions = jnp.asarray(actions, jnp.float32)
        each = actions.ndim == 3
        state = (f["init_each"] if each else f["init"])(stiffness, q0, tcp0, pinned)  # no Warp kernel in it
        step = self._compiled_step(state)  # while Warp's modules build (`build_ahead`)
        self.warp_ready()
        if started is not None:
            started()
        state = f["mark_rest"](step(state, jnp.zeros((batch, 4))))
        actions = actions if each else jnp.broadcast_to(actions, (batch, *actions.shape))
        feats, props = [], []
        for k in range(actions.shape[1]):
            feat, prop = f["observe"](state)
            feats.append(feat)
            props.append(prop)
            if k + 1 < actions.shape[1]:
                state = step(state, actions[:, k])
        return {
            "nodes0": np.asarray(state.rest),
            "features": np.stack(feats, axis=1),
            "state": np.stack(props, axis=1),
            "action": np.asarray(actions).copy(),
        }

    def _compiled_step(self, state: SimState):
        """`_jitted["step"]` compiled ahead for `state`'s batch, once per batch size."""
        batch = state.stiffness.shape[0]
        if batch not in self._steps:
            self._steps[batch] = self._jitted["step"].lower(state, jnp.zeros((batch, 4))).compile()
        return self._steps[batch]

    def run(self, mode_number: int, stiffness) -> dict[str, np.ndarray]:
        """A batch of scripted episodes of one mode, one per stiffness (B,) [Pa].

        Every mode shares the same compiled functions: the mode enters only as data.
        """
        return self.rollout(stiffness, **probes.plan(mode_number, self.cable, self.scene, self.probe))


def constraint_rows_bound(model: mujoco.MjModel, contacts: int) -> int:
    """The most constraint rows a world can hold: every equality's rows (connect 3, weld 6,
    joint and tendon 1), one per dof or tendon with friction loss, one per limited joint or
    tendon (only one side of a range can be active), and `contacts` contacts of the largest
    condim's rows (elliptic cones: condim; pyramidal: 2 (condim - 1)). MuJoCo Warp sizes its
    constraint arrays and many of its solver launches by this (njmax), so a loose bound costs
    memory and time.
    The scene: 48 tendons + 4 joint equalities + 9 limited joints + 147 contacts x 3 = 502
    (the episodes of modes 1-3 use at most 217, measured in C)."""
    eq_rows = {int(mujoco.mjtEq.mjEQ_CONNECT): 3, int(mujoco.mjtEq.mjEQ_WELD): 6, int(mujoco.mjtEq.mjEQ_JOINT): 1,
               int(mujoco.mjtEq.mjEQ_TENDON): 1}
    unknown = set(int(t) for t in model.eq_type) - set(eq_rows)
    if unknown:
        raise ValueError(f"no row count for equality types {sorted(unknown)}")
    condim = int(model.geom_condim.max()) if model.ngeom else 1
    per_contact = condim if model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC else max(1, 2 * (condim - 1))
    limits = int(model.jnt_limited.sum()) + int(model.tendon_limited.sum())
    friction = int((model.dof_frictionloss > 0).sum()) + int((model.tendon_frictionloss > 0).sum())
    return sum(eq_rows[int(t)] for t in model.eq_type) + friction + limits + contacts * per_contact


def other_vertex_forces(data, vertex_dofs):
    """Every generalised force but the applied one on the rod's vertex dofs (49, 3) [N], as
    MuJoCo computed them in the last step: constraints and contacts, passive, actuators,
    gravity (-qfrc_bias; the slide joints have no Coriolis terms). numpy or jax data."""
    return (data.qfrc_constraint[vertex_dofs] + data.qfrc_passive[vertex_dofs] + data.qfrc_actuator[vertex_dofs]
            - data.qfrc_bias[vertex_dofs])


def deformation(nodes, rest):
    """75-D features: dx, dy, dz of the 25 tracked nodes (25, 3) from their t = 0 positions,
    node-major ([n0x, n0y, n0z, n1x, ...]), ordered along the cable."""
    return (nodes - rest).reshape(-1)


STATE_LAYOUT = {"q": slice(0, 7), "qd": slice(7, 14), "tcp": slice(14, 17), "midpoint": slice(17, 20),
                "opening": 20, "progress": 21}
"""Where each quantity sits in the 22-D state (`proprioception`), for readers of observations."""


def proprioception(q, qd, tcp, midpoint, opening, progress):
    """22-D state: 7 joint positions, 7 joint velocities, TCP position (3), cable midpoint
    position (3), gripper opening (1, 1 open .. 0 closed) and progress t / T (1)."""
    xp = jnp if isinstance(q, jax.Array) else np
    return xp.concatenate([q, qd, tcp, midpoint, xp.reshape(opening, (1,)), xp.reshape(progress, (1,))])
