"""The profile of the training step (`mjx_dlo.profiling`, `benchmarks/profile_step.py`): trace
events categorised through the HLO's named scopes, the host-synchronisation check, bad input.
No physics: synthetic traces and tiny jitted functions."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_dlo import profiling

from conftest import benchmark_script

HLO = """HloModule jit__iteration, entry_computation_layout={()->()}

%fused_computation (param_0: f32[4]) -> f32[4] {
  %param_0 = f32[4]{0} parameter(0)
  ROOT %sine.1 = f32[4]{0} sine(%param_0), metadata={op_name="jit(_iteration)/physics/vmap()/sin"}
}

ENTRY %main (p: f32[4]) -> (f32[4], f32[]) {
  %p = f32[4]{0} parameter(0), metadata={op_name="learner"}
  %fusion.1 = f32[4]{0} fusion(%p), kind=kLoop, calls=%fused_computation, metadata={op_name="jit(_iteration)/while/body/closed_call/physics/vmap()/sin"}
  %fusion.2 = f32[4]{0} fusion(%p), kind=kLoop, calls=%fused_computation, metadata={op_name="jit(_iteration)/while/body/closed_call/policy/DualStream/tanh"}
  %dot.3 = f32[] dot(%p, %p), lhs_contracting_dims={0}, rhs_contracting_dims={0}, metadata={op_name="jit(_iteration)/estimator_update/while/body/closed_call/replay/gather"}
  %dot.4 = f32[] dot(%p, %p), lhs_contracting_dims={0}, rhs_contracting_dims={0}, metadata={op_name="jit(_iteration)/ppo_update/while/body/transpose(jvp(_Value))/dot_general"}
  %copy.5 = f32[4]{0} copy(%p), metadata={op_name="jit(_iteration)/physics/copy"}
  %while.6 = (s32[], f32[4]{0}) while(%tuple), condition=%cond, body=%body, metadata={op_name="jit(_iteration)/while"}
  %add.7 = f32[4]{0} add(%p, %p), metadata={op_name="jit(_iteration)/add"}
  ROOT %tuple.8 = (f32[4]{0}, f32[]) tuple(%fusion.1, %dot.3)
}
"""


def _x(name, ts, dur, pid=1, tid=1, **args):
    return {"ph": "X", "pid": pid, "tid": tid, "ts": ts, "dur": dur, "name": name, "args": args}


def test_hlo_instructions_carry_their_scopes():
    hlo = profiling.parse_hlo(HLO)
    assert hlo["fusion.1"]["opcode"] == "fusion" and hlo["while.6"]["opcode"] == "while"
    assert hlo["tuple.8"]["opcode"] == "tuple" and hlo["sine.1"]["opcode"] == "sine"
    assert profiling.hlo_module_name(HLO) == "jit__iteration"
    assert profiling.category(hlo["fusion.1"]["op_name"]) == "physics"
    assert profiling.category(hlo["dot.3"]["op_name"]) == "replay"  # the innermost category wins
    assert profiling.category("jit(f)/transpose(jvp(policy))/dot_general") == "policy"
    assert profiling.category(hlo["add.7"]["op_name"]) == "other"


def test_cpu_thunk_events_are_split_by_category():
    """XLA:CPU: thunk events on host threads; a while's event encloses its body's (not counted)."""
    mod = {"hlo_module": "jit__iteration"}
    trace = {"traceEvents": [
        {"ph": "M", "pid": 1, "name": "process_name", "args": {"name": "/host:CPU"}},
        _x("while.6", 0, 100, hlo_op="while.6", **mod),
        _x("fusion.1", 0, 30, hlo_op="fusion.1", **mod),
        _x("end: fusion.1", 30, 1),
        _x("fusion.2", 30, 10, tid=2, hlo_op="fusion.2", **mod),
        _x("dot.3", 50, 20, hlo_op="dot.3", **mod),
        _x("dot.4", 70, 5, hlo_op="dot.4", **mod),
        _x("copy.5", 75, 5, hlo_op="copy.5", **mod),
        _x("add.7", 80, 10, hlo_op="add.7", **mod),
        _x("$profiler.py:307 trace", 0, 1000),  # Python, not device work
    ]}
    s = profiling.summarise(trace, profiling.parse_hlo(HLO), "jit__iteration")
    sec = {k: round(v["seconds"] * 1e6, 6) for k, v in s["categories"].items()}
    assert sec == {"physics": 30, "policy": 10, "estimator_inference": 0, "rewards": 0, "replay": 20,
                   "estimator_update": 0, "ppo_update": 5, "data_movement": 5, "other": 10, "unattributed": 0}
    assert s["source"] == "host-thunks" and s["events"] == 7
    assert s["op_seconds"] == pytest.approx(80e-6)
    assert s["busy_seconds"] == pytest.approx(80e-6) and s["span_seconds"] == pytest.approx(90e-6)
    assert s["scoped_fraction"] == pytest.approx(65 / 80)
    assert sum(v["percent"] for v in s["categories"].values()) == pytest.approx(100)


def test_gpu_stream_events_and_fallbacks():
    """A GPU: kernel and memcpy events on the device's stream lines; the derived 'XLA Ops' line
    repeats them and is skipped; host-side events and other modules' kernels are not counted
    as the step's; a kernel that names no instruction is 'unattributed' but still listed; one
    without hlo_op args is found through an annotation string or its kernel name; an
    unannotated kernel that Warp compiled is physics."""
    mod = {"hlo_module": "jit__iteration"}
    trace = {"traceEvents": [
        {"ph": "M", "pid": 7, "name": "process_name", "args": {"name": "/device:GPU:0"}},
        {"ph": "M", "pid": 7, "tid": 1, "name": "thread_name", "args": {"name": "Stream #13(Compute)"}},
        {"ph": "M", "pid": 7, "tid": 2, "name": "thread_name", "args": {"name": "Stream #14(MemcpyD2D)"}},
        {"ph": "M", "pid": 7, "tid": 3, "name": "thread_name", "args": {"name": "XLA Ops"}},
        {"ph": "M", "pid": 9, "name": "process_name", "args": {"name": "/host:CPU"}},
        _x("loop_sine_fusion", 0, 40, pid=7, tid=1, hlo_op="fusion.1", correlation_id=5, **mod),
        _x("gemm_kernel", 20, 40, pid=7, tid=1, hlo_op="dot.4", **mod),
        _x("MemcpyD2D", 30, 10, pid=7, tid=2, hlo_op="copy.5", **mod),
        _x("warp_kernel", 60, 10, pid=7, tid=1),
        _x("solve_body_3f2a_cuda_kernel_forward", 100, 5, pid=7, tid=1),  # Warp's, unannotated
        _x("other_kernel", 70, 10, pid=7, tid=1, hlo_op="fusion.1", hlo_module="jit_other"),
        _x("fusion_2", 80, 10, pid=7, tid=1),  # XLA names a fusion's kernel after it
        _x("gemm", 90, 10, pid=7, tid=1, kernel_annotation="Thunk:#hlo_op=dot.3,hlo_module=jit__iteration#"),
        _x("fusion.1", 0, 40, pid=7, tid=3, hlo_op="fusion.1", **mod),
        _x("fusion.1", 0, 500, pid=9, tid=1, hlo_op="fusion.1", **mod),
    ]}
    s = profiling.summarise(trace, profiling.parse_hlo(HLO), "jit__iteration")
    sec = {k: round(v["seconds"] * 1e6, 6) for k, v in s["categories"].items() if v["seconds"]}
    assert sec == {"physics": 45, "policy": 10, "replay": 10, "ppo_update": 40, "data_movement": 10,
                   "unattributed": 20}
    assert s["warp_kernels_by_name_seconds"] == pytest.approx(5e-6)
    assert s["source"] == "device" and s["events"] == 8
    assert s["busy_seconds"] == pytest.approx(105e-6) and s["op_seconds"] == pytest.approx(135e-6)
    assert s["modules"] == {"jit__iteration": pytest.approx(100e-6), "?": pytest.approx(25e-6),
                            "jit_other": pytest.approx(10e-6)}
    assert {o["hlo_op"] for o in s["top_ops"]} == {"fusion.1", "fusion.2", "dot.3", "dot.4", "copy.5", "?"}
    assert s["top_names"][0]["name"] in ("loop_sine_fusion", "gemm_kernel")


def _hlo(fn, *args):
    return jax.jit(fn).lower(*args).compile().as_text()


def test_host_callbacks_in_a_compiled_function_are_found():
    x = jnp.arange(4.0)

    def clean(x):
        return jnp.sin(x).sum()

    def logged(x):
        jax.debug.callback(lambda v: None, x)
        return jnp.sin(x).sum()

    def pure(x):
        return jax.pure_callback(lambda v: np.asarray(v) * 2, jax.ShapeDtypeStruct(x.shape, x.dtype), x).sum()

    assert profiling.host_sync_ops(_hlo(clean, x)) == []
    for fn in (logged, pure):
        text = _hlo(fn, x)
        found = profiling.host_sync_ops(text)
        assert len(found) == 1 and "custom-call" in found[0], found
        assert profiling.custom_call_targets(text)
    assert profiling.host_sync_ops(HLO) == []


def test_largest_batch_solves_the_linear_memory_fit():
    step = _profile_step()
    # 100 MB fixed, 1 MB per env, a 20-episode buffer of 0.5 MB per episode: limit 1 GB.
    rows = [{"envs": n, "buffer": max(20, n), "peak_bytes": 100e6 + 1e6 * n + 0.5e6 * max(20, n)} for n in (4, 8, 16)]
    fit = step.largest_batch(rows, int(1e9), 20, 0.5e6, 4)
    assert fit["intercept_bytes"] == pytest.approx(100e6) and fit["bytes_per_env"] == pytest.approx(1e6)
    assert fit["largest_envs"] == 600  # (1e9 - 1e8) / 1.5e6 = 600 (the buffer grows with the batch)
    assert step.largest_batch(rows, None, 20, 0.5e6, 4)["largest_envs"] is None
    assert step.largest_batch([{"envs": 4, "error": "x"}], int(1e9), 20, 0.5e6, 4)["largest_envs"] is None


def _profile_step():
    return benchmark_script("profile_step")


@pytest.mark.parametrize("argv", [
    ["--envs", "0", "--out", "{tmp}"],
    ["--envs", "-3", "--out", "{tmp}"],
    ["--envs", "4", "--impl", "native", "--out", "{tmp}"],
    ["--envs", "4", "--out", "{tmp}/file/sub"],
    ["--envs", "4", "--memory-envs", "4,x", "--out", "{tmp}"],
    ["--envs", "4", "--stages", "memory,profile", "--out", "{tmp}"],
    ["--envs", "4", "--graph-mode", "cuda", "--out", "{tmp}"],
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv):
    (tmp_path / "file").write_text("not a directory")
    code = _profile_step().main([a.replace("{tmp}", str(tmp_path)) for a in argv])
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert code == 2 and len(err) == 1 and err[0].startswith("error: "), err


def test_parts_stage_times_each_part_of_the_step(tmp_path):
    """`--stages parts` on the surrogate environment: each part compiled and timed alone,
    the report and its markdown written; the parts are the step's own methods."""
    from surrogate import SurrogateProbe

    step = _profile_step()
    code = step.main(["--envs", "8", "--stages", "parts", "--out", str(tmp_path), "--buffer", "16"],
                     env_for=lambda n: SurrogateProbe())
    assert code == 0
    with open(tmp_path / "profile.json") as f:
        parts = json.load(f)["parts"]
    for name in ("rollout", "score", "estimator", "ppo"):
        assert parts[name]["seconds"] > 0 and parts[name]["compile_s"] > 0, parts
    assert parts["sum_seconds"] == pytest.approx(sum(parts[n]["seconds"] for n in ("rollout", "score", "estimator", "ppo")))
    assert "| ppo |" in step.markdown({"envs": 8, "impl": "x", "devices": 1, "device_kind": "cpu", "parts": parts})


def test_parts_without_the_rollout_run_on_episodes_of_its_shapes(tmp_path):
    from surrogate import SurrogateProbe

    step = _profile_step()
    assert step.main(["--envs", "8", "--stages", "parts", "--parts", "ppo", "--out", str(tmp_path), "--buffer", "16"],
                     env_for=lambda n: SurrogateProbe()) == 0
    with open(tmp_path / "profile.json") as f:
        parts = json.load(f)["parts"]
    assert set(parts) == {"ppo", "sum_seconds"} and parts["ppo"]["seconds"] > 0
    assert step.main(["--envs", "8", "--stages", "parts", "--parts", "ppo,x", "--out", str(tmp_path)]) == 2


def test_trace_stage_splits_a_traced_iteration_by_scope(tmp_path):
    """`--stages time,trace` on the surrogate environment (XLA:CPU): the traced iteration read
    back from its xplane.pb, most op time inside a named scope, the export timed, and no
    Perfetto file unless asked for."""
    import os

    from surrogate import SurrogateProbe

    step = _profile_step()
    code = step.main(["--envs", "8", "--stages", "time,trace", "--iterations", "1", "--out", str(tmp_path),
                      "--buffer", "16"], env_for=lambda n: SurrogateProbe())
    assert code == 0
    with open(tmp_path / "profile.json") as f:
        report = json.load(f)
    trace = report["trace"]
    assert trace["file"].endswith(".xplane.pb") and trace["perfetto_trace"] is None
    assert trace["events"] > 0 and trace["scoped_fraction"] > 0.5, trace["categories"]
    assert trace["categories"]["physics"]["seconds"] > 0 and trace["categories"]["ppo_update"]["seconds"] > 0
    assert report["trace_export_s"] >= 0 and len(report["iteration_seconds"]) == 1
    assert report["trace_options"] == {"host_tracer_level": 2, "advanced_configuration": {}}  # the defaults on a CPU
    assert report["graph_mode"] is None and report["xla_flags"] == os.environ.get("XLA_FLAGS", "")
    files = [f for _, _, fs in os.walk(tmp_path / "trace") for f in fs]
    assert not any(f.startswith("perfetto") for f in files), files
    assert "% of op time" in step.markdown(report)
    # --stages split reads the same trace again, building nothing (no env_for)
    (tmp_path / "profile.json").write_text(json.dumps({k: v for k, v in report.items() if k != "trace"}))
    assert step.main(["--envs", "8", "--stages", "split", "--out", str(tmp_path)]) == 0
    with open(tmp_path / "profile.json") as f:
        again = json.load(f)["trace"]
    assert again["events"] == trace["events"] and again["categories"] == trace["categories"]
    assert step.main(["--envs", "8", "--stages", "split", "--out", str(tmp_path / "empty")]) == 2
    assert step.main(["--envs", "8", "--stages", "split,time", "--out", str(tmp_path)]) == 2


def test_the_graph_mode_reaches_the_simulator_of_the_traced_env(monkeypatch):
    """`--graph-mode` goes `make_env` -> `ActiveProbe` -> `Simulator` (whose own test checks it
    reaches MuJoCo Warp), and the default leaves MJX's choice."""
    from mjx_dlo import active, env

    seen = []

    class Built(Exception):
        pass

    def simulator(**kwargs):
        seen.append(kwargs["graph_mode"])
        raise Built

    monkeypatch.setattr(env, "Simulator", simulator)
    for mode in ("jax", None):
        with pytest.raises(Built):
            active.make_env("warp", 2, graph_mode=mode)
    with pytest.raises(Built):
        active.make_env("warp", 2)
    assert seen == ["jax", None, None]
    assert _profile_step().parser().parse_args(["--envs", "4", "--out", "x", "--graph-mode", "jax"]).graph_mode == "jax"
