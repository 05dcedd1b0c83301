"""mjx_dlo._warp_walk: walking a step records its launches without running them, takes every
branch on device values, and leaves other threads' launches to Warp (Warp's CPU device; the walk
of the scene's real step is checked in test_cli's graph-mode test); and a Simulator that builds
Warp's modules on a thread (`build_ahead`) compiles its step meanwhile and runs the same episodes."""

from __future__ import annotations

import threading

import numpy as np
import pytest

wp = pytest.importorskip("warp")


def _writer(value: float):
    """A kernel in a module of its own that writes `value` everywhere."""
    @wp.kernel(module="unique")
    def write(out: wp.array(dtype=wp.float32)):
        out[wp.tid()] = value

    return write


_walked, _in_loop, _never, _elsewhere = (_writer(v) for v in (1.0, 3.0, 4.0, 2.0))


def test_the_walk_records_its_launches_and_leaves_other_threads_alone(monkeypatch):
    from mujoco.mjx.third_party import mujoco_warp as mjwarp

    from mjx_dlo import _warp_walk

    here, there = (wp.zeros(4, dtype=wp.float32, device="cpu") for _ in range(2))
    stop = wp.zeros(1, dtype=int, device="cpu")  # a device-side loop condition that is already false

    def step(model, data):
        wp.launch(_walked, dim=4, inputs=[here])
        wp.launch(_never, dim=0, inputs=[here])  # over zero threads a launch loads nothing
        wp.capture_while(stop, while_body=lambda: wp.launch(_in_loop, dim=4, inputs=[here]))
        other = threading.Thread(target=lambda: wp.launch(_elsewhere, dim=4, inputs=[there]))
        other.start()
        other.join()

    monkeypatch.setattr(mjwarp, "put_model", lambda mj_model: None)
    monkeypatch.setattr(mjwarp, "make_data", lambda mj_model, **sizes: None)
    monkeypatch.setattr(mjwarp, "step", step)
    launch = wp.launch
    found = _warp_walk.step_modules(None, "cpu", contacts=1, constraints=1)
    assert found == [(_walked.module, 1), (_in_loop.module, 1)]  # the CPU's one thread per block
    assert (here.numpy() == 0).all()  # recorded, not run
    assert (there.numpy() == 2).all()  # the other thread's launch ran
    assert wp.launch is launch


def test_a_simulator_built_ahead_compiles_its_step_while_warp_builds_and_runs_the_same(monkeypatch):
    """`build_ahead`: the module build waits here until `rollout` has compiled its step (a
    rollout that waited for the build first would fail it), `started` comes once both are done
    and before the first step, and the episodes are the ones a Simulator that built first
    gives, to the bit."""
    from mjx_dlo import probes, sim
    from mjx_dlo.config import SCENES

    scene = SCENES["implicit_2ms_warp_fused_tol1e-4"]
    plan = probes.plan(1, scene=scene)
    episodes = dict(stiffness=np.array([1e4, 1e6]), actions=plan["actions"][:3], q0=plan["q0"], tcp0=plan["tcp0"],
                    pinned=plan["pinned"])
    built_first = sim.Simulator(impl="warp", scene=scene, nworld=2).rollout(**episodes)

    compiled, build = threading.Event(), sim.build_warp_modules
    compile_step = sim.Simulator._compiled_step

    def build_after_the_compile(*args, **kwargs):
        assert compiled.wait(timeout=300), "rollout waited for Warp's build before compiling its step"
        return build(*args, **kwargs)

    stepped = []

    def compiled_step(self, state):
        step = compile_step(self, state)
        compiled.set()

        def recorded(*args):  # counts the steps dispatched
            stepped.append(None)
            return step(*args)
        return recorded

    monkeypatch.setattr(sim, "build_warp_modules", build_after_the_compile)
    monkeypatch.setattr(sim.Simulator, "_compiled_step", compiled_step)
    ahead = sim.Simulator(impl="warp", scene=scene, nworld=2, build_ahead=True)
    seen = []
    out = ahead.rollout(**episodes, started=lambda: seen.append((compiled.is_set(), ahead._warp_build.done(),
                                                                 len(stepped))))
    assert seen == [(True, True, 0)]  # before the first step: no Warp graph is being captured yet
    for key in ("features", "state", "nodes0"):
        np.testing.assert_array_equal(out[key], built_first[key])
    assert np.abs(out["features"]).max() > 0  # the rod moved
