"""benchmarks/warp_profile.py's parts that need no GPU: the C-engine states it starts MuJoCo
Warp from, the tiling over worlds, the table, one-line errors (its timing runs on the GPU)."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import benchmark_script


def _module():
    return benchmark_script("warp_profile")


def _row(setting, variant, t, **extra):
    trace = {"step": 7.0, "step/forward": 6.0, "step/forward/fwd_position": 1.5,
             "step/forward/fwd_position/collision": 0.5, "step/forward/fwd_position/collision/nxn_broadphase": 0.2}
    return dict(setting=setting, variant=variant, t=t, envs=4096, device="cuda:0", step_ms=8.0,
                env_steps_per_s=512000.0, simulated_s_per_wall_s=512.0, nefc_mean=190.4, nefc_max=217,
                solver_iterations_mean=2.5, solver_iterations_max=8, solver_at_limit=0.004, kernel_launches=412, finite=True, trace_ms=trace,
                **extra)


def test_table_splits_each_setting_and_keeps_the_tree_three_levels_deep():
    wp = _module()
    rows = [_row(s, v, t, **({"bending_ms": 0.4, "mjx_step_ms": 9.1} if v == "scene" else {}))
            for s in ("explicit_1ms", "implicit_2ms_finger8") for v in ("scene", "solver_cg") for t in (1.0, 4.0)]
    md = wp.table(rows)
    assert md.count("### ") == 2 and "### implicit_2ms_finger8 (4096 worlds, cuda:0)" in md
    assert "| solver_cg | 4.0 | 8.000 | 512,000 | 512 | 190 / 217 | 2.50 / 8 (0.4 %) | 412 | True |" in md
    assert "| step/forward/fwd_position/collision | 0.500 | 0.500 |" in md
    assert "nxn_broadphase" not in md  # four levels down: in profile.jsonl only
    assert "| 1.0 | 8.000 | 0.400 | 9.100 |" in md
    assert wp._num(512000.0) == "512,000" and wp._num(0.268) == "0.268"
    assert "MuJoCo Warp's kernels" not in md  # rows without kernel times: no table
    cpu = wp.table([_row("explicit_1ms", "scene", 1.0, kernels_ms={"cholesky": 14.1, "init_h": 7.2})])
    assert "| cholesky | 14.100 |" in cpu and "| sum of all kernels | 21.300 |" in cpu
    assert "host time on Warp's CPU device" in cpu


def test_kernel_table_shows_the_25_heaviest_by_their_mean_over_the_times():
    wp = _module()
    # 30 kernels; k29 is the heaviest at t = 1 but absent at t = 4, so its mean is half that
    ms1 = {f"k{i:02d}": 0.01 * (i + 1) for i in range(29)} | {"k29": 0.57}
    ms4 = {f"k{i:02d}": 0.01 * (i + 1) for i in range(29)}
    gpu = dict(kernel_steps=10, kernel_launch_counts={})
    rows = [_row("explicit_1ms", "scene", 1.0, kernels_ms=ms1, **gpu),
            _row("explicit_1ms", "scene", 4.0, kernels_ms=ms4, **gpu),
            _row("explicit_1ms", "solver_cg", 1.0, kernels_ms={"cg_only": 9.0}, **gpu)]
    md = wp.table(rows)
    head = "MuJoCo Warp's kernels (the scene's settings, ms per step, top 25; GPU time of uncaptured launches"
    assert md.count(head) == 1 and "over 10 steps" in md
    body = md[md.index(head):].splitlines()
    assert body[2:4] == ["| kernel | t = 1.0 s | t = 4.0 s |", "|---|---|---|"]
    kernels = [line.split(" | ")[0].removeprefix("| ") for line in body[4:30]]
    # by the mean: k28 (0.29), k29 (0.285), k27 (0.28), ...: k29 second, the lightest five left out
    assert kernels[:3] == ["k28", "k29", "k27"] and len(kernels) == 26 and kernels[-1] == "sum of all kernels"
    assert {"k00", "k01", "k02", "k03", "k04"}.isdisjoint(kernels) and "k05" in kernels
    assert "| k29 | 0.570 | 0.000 |" in md and "| k28 | 0.290 | 0.290 |" in md
    assert f"| sum of all kernels | {sum(ms1.values()):.3f} | {sum(ms4.values()):.3f} |" in md
    assert "cg_only" not in md  # the scene's settings only


def test_kernel_table_says_where_timing_failed_and_keeps_the_rest():
    wp = _module()
    rows = [_row("explicit_1ms", "scene", 1.0, kernels_ms={"a": 1.0}, kernel_steps=10),
            _row("explicit_1ms", "scene", 4.0, kernels_error="RuntimeError: boom")]
    md = wp.table(rows)
    assert "| kernel | t = 1.0 s |" in md and "| a | 1.000 |" in md
    assert "Kernel timing failed at t = 4.0 s: RuntimeError: boom" in md
    assert "| scene | 4.0 | 8.000 |" in md  # the row itself is there


def test_kernel_key_is_the_name_the_cpu_path_records():
    key = _module()._kernel_key
    assert key("forward kernel _solver_iteration__locals__kernel_1a2b3c4d") == "_solver_iteration__locals__kernel"
    assert key("backward kernel update_gradient_cg_00ff00ff") == "update_gradient_cg"
    assert key("backward kernel mul_m_dense_1234abcd_cuda_kernel_forward") == "mul_m_dense"
    assert key("forward kernel no_hash") == "no_hash"


def _fake_timing(results, fail_step=False):
    import types

    calls = []
    fake = types.SimpleNamespace(TIMING_KERNEL=1, TIMING_MEMSET=8)
    fake.timing_begin = lambda cuda_filter: calls.append(("begin", cuda_filter))
    fake.timing_end = lambda: calls.append(("end",)) or results

    def step():
        calls.append(("step",))
        if fail_step:
            raise RuntimeError("step failed")
    return fake, step, calls


def test_gpu_kernels_sum_ms_and_launches_per_step_by_kernel():
    import types

    r = types.SimpleNamespace
    results = [r(name="forward kernel solve_aaaaaaaa", filter=1, elapsed=0.3),
               r(name="forward kernel solve_aaaaaaaa", filter=1, elapsed=0.5),
               r(name="forward kernel init_bbbbbbbb", filter=1, elapsed=1.2),
               r(name="memset", filter=8, elapsed=9.0)]
    fake, step, calls = _fake_timing(results)
    loads = []
    out = _module().gpu_kernels(fake, lambda: loads.append(1), step, 2)
    assert loads == [1] and calls == [("begin", 1), ("step",), ("step",), ("end",)]
    assert list(out["kernels_ms"]) == ["init", "solve"]  # the heaviest first
    assert out["kernels_ms"] == pytest.approx({"init": 0.6, "solve": 0.4})
    assert out["kernel_launch_counts"] == {"init": 0.5, "solve": 1.0} and out["kernel_steps"] == 2
    assert "kernels_error" not in out


def test_gpu_kernels_failure_is_the_rows_error_and_ends_the_timing():
    fake, step, calls = _fake_timing([], fail_step=True)
    out = _module().gpu_kernels(fake, lambda: None, step, 3)
    assert out == {"kernels_error": "RuntimeError: step failed"}
    assert calls == [("begin", 1), ("step",), ("end",)]  # the timing state is popped all the same
    fake, step, calls = _fake_timing([])
    assert _module().gpu_kernels(fake, lambda: None, step, 1) == {
        "kernels_error": "no kernel launches timed over 1 uncaptured steps"}

    def no_load():
        raise ValueError("no state")
    assert _module().gpu_kernels(fake, no_load, step, 1) == {"kernels_error": "ValueError: no state"}


def test_worlds_cycle_through_the_nine_episodes():
    x = np.arange(9 * 2).reshape(9, 2)
    tiled = _module()._tile(x, 20)
    assert tiled.shape == (20, 2)
    np.testing.assert_array_equal(tiled[9], x[0])
    np.testing.assert_array_equal(tiled[19], x[1])


def test_states_come_from_the_scripted_episodes():
    wp = _module()
    from mjx_dlo.config import SCENE
    from mjx_dlo.scene import SceneIndex, build_model

    states = wp.c_states(SCENE, (0.1, 0.2))
    index = SceneIndex.of(build_model())
    s = states[0.2]
    assert s["qpos"].shape[0] == 9 and set(s) == {"qpos", "qvel", "ctrl", "qfrc_applied", "qacc_warmstart", "eq_active"}
    # Mode 1 (the first three episodes) pins vertex 0; modes 2 and 3 do not.
    pins = s["eq_active"][:, index.pin_equalities].any(axis=1)
    np.testing.assert_array_equal(pins, [True] * 3 + [False] * 6)
    # The bending forces of that instant are held: nonzero on the rod, zero on the arm.
    assert np.abs(s["qfrc_applied"][:, index.vertex_dofs.ravel()]).max() > 0
    assert np.abs(s["qfrc_applied"][:, index.arm_dofs]).max() == 0
    assert not np.array_equal(states[0.1]["qpos"], s["qpos"])  # the arm moved down in between


@pytest.mark.parametrize("argv, message", [
    (["--variants", "scene,nope"], "error: argument --variants: unknown setting nope"),
    (["--at", "9"], "error: argument --at: times must lie in (0, 8.0] s"),
    (["--envs", "0"], "error: argument --envs"),
    ([], "error: warp_profile needs a CUDA GPU"),
    (["--device", "cpu", "--mjx"], "error: --mjx times MJX's Warp step through JAX on the GPU"),
    (["--device", "tpu"], "error: argument --device: invalid choice"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, message):
    assert _module().main([str(tmp_path / "out"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(message)
    assert not (tmp_path / "out").exists()


def test_cpu_device_without_warp_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "warp" else real(name, *a))
    assert _module().main([str(tmp_path / "out"), "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --device cpu needs warp-lang (pip install 'mujoco-mjx[warp]')"]
    assert not (tmp_path / "out").exists()


def test_host_events_time_a_scope_by_the_host_clock():
    import time

    events = _module()._HostEvents(np)  # any module: the rest is forwarded
    beg, end = events.Event(enable_timing=True), events.Event()
    events.record_event(beg)
    time.sleep(0.01)
    events.record_event(end)
    assert 9.0 < events.get_event_elapsed_time(beg, end) < 500.0
    assert events.pi == np.pi


def test_launch_counter_counts_both_launch_calls_and_puts_them_back():
    import types

    calls = []
    fake = types.SimpleNamespace(launch=lambda k, **kw: calls.append(k), launch_tiled=lambda k, **kw: calls.append(k))
    originals = (fake.launch, fake.launch_tiled)
    with _module()._LaunchCounter(fake) as counter:
        fake.launch("a", dim=1)
        fake.launch_tiled("b", dim=1, block_dim=32)
        fake.launch("c", dim=1)
    assert counter.count == 3 and calls == ["a", "b", "c"]  # each still launched
    assert (fake.launch, fake.launch_tiled) == originals
    fake.launch("d")
    assert counter.count == 3


def test_timed_launch_counter_sums_host_time_per_kernel():
    import time
    import types

    fake = types.SimpleNamespace(launch=lambda k, **kw: time.sleep(0.01), launch_tiled=lambda k, **kw: None)
    kernel = types.SimpleNamespace(key="solve")
    with _module()._LaunchCounter(fake, timed=True) as counter:
        fake.launch(kernel, dim=1)
        fake.launch(kernel, dim=1)
        fake.launch_tiled("other", dim=1)
    assert counter.count == 3 and set(counter.seconds) == {"solve", "other"}
    assert counter.counts == {"solve": 2, "other": 1}
    assert 0.015 < counter.seconds["solve"] < 1.0 and counter.seconds["other"] < counter.seconds["solve"]
