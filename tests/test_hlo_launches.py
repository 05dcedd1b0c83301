"""benchmarks/hlo_launches.py on a hand-written HLO module: nested loops' trip counts
multiply, instructions that launch nothing are not counted, one-line errors; and
benchmarks/rollout_launches.py, which counts a compiled rollout's launches with it."""

from __future__ import annotations

import gzip

import pytest

from conftest import benchmark_script

HLO = """HloModule jit_step, is_scheduled=true

%inner_body (p: (s32[], f32[4])) -> (s32[], f32[4]) {
  %p = (s32[], f32[4]{0}) parameter(0)
  %i = s32[] get-tuple-element(%p), index=0
  %x = f32[4]{0} get-tuple-element(%p), index=1
  %c = f32[] constant(1)
  %f1 = f32[4]{0} fusion(%x), kind=kLoop, calls=%fused_a
  %f2 = f32[4]{0} fusion(%f1), kind=kLoop, calls=%fused_b
  %cc = f32[4]{0} custom-call(%f2), custom_call_target="__cublas$gemm"
  ROOT %t = (s32[], f32[4]{0}) tuple(%i, %cc)
}

%inner_cond (p: (s32[], f32[4])) -> pred[] {
  %p = (s32[], f32[4]{0}) parameter(0)
  ROOT %lt = pred[] fusion(%p), kind=kLoop, calls=%fused_lt
}

%outer_body (p: (s32[], f32[4])) -> (s32[], f32[4]) {
  %p = (s32[], f32[4]{0}) parameter(0)
  %w = (s32[], f32[4]{0}) while(%p), condition=%inner_cond, body=%inner_body, metadata={op_name="jit(step)/while/body/eval_jaxpr/ppo_update/while"}, backend_config={"known_trip_count":{"n":"40"}}
  ROOT %cp = (s32[], f32[4]{0}) copy(%w)
}

ENTRY %main (a: f32[4]) -> f32[4] {
  %a = f32[4]{0} parameter(0)
  %f = f32[4]{0} fusion(%a), kind=kLoop, calls=%fused_c
  %t0 = (s32[], f32[4]{0}) tuple(%z, %f)
  %w = (s32[], f32[4]{0}) while(%t0), condition=%inner_cond, body=%outer_body, metadata={op_name="jit(step)/ppo_update/while"}, backend_config={"known_trip_count":{"n":"8"}}
  ROOT %r = f32[4]{0} get-tuple-element(%w), index=1
}
"""


def test_nested_loops_multiply_and_silent_instructions_launch_nothing():
    hl = benchmark_script("hlo_launches")
    comps, entry = hl.computations(HLO)
    assert entry == "main" and set(comps) == {"inner_body", "inner_cond", "outer_body", "main"}
    whole, outer, inner = hl.loops(comps, entry)
    # inner trip: 2 fusions + 1 custom call, + its condition (1 fusion) + the predicate = 5
    assert (inner["trips"], inner["per_trip"], inner["total"]) == (40, 5, 8 * 40 * 5)
    # outer trip: the inner loop (200) + a copy, + its condition and predicate = 203
    assert (outer["trips"], outer["per_trip"], outer["total"]) == (8, 203, 8 * 203)
    assert whole["total"] == 1 + 8 * 203  # the entry's own fusion
    scaled = hl.loops(comps, entry, {8: 128})
    assert scaled[1]["total"] == 128 * 203 and scaled[2]["total"] == 128 * 40 * 5
    assert "| ppo_update/while | 8 | 203 | 1,624 |" in hl.table([whole, outer, inner])


def test_cli_reads_gzip_and_refuses_other_files(tmp_path, capsys):
    hl = benchmark_script("hlo_launches")
    path = tmp_path / "step.hlo.txt.gz"
    with gzip.open(path, "wt") as f:
        f.write(HLO)
    assert hl.main([str(path), "--scale-loop", "8:128"]) == 0
    assert "| 128 | 203 | 25,984 |" in capsys.readouterr().out
    (tmp_path / "bad.txt").write_text("not hlo\n")
    assert hl.main([str(tmp_path / "bad.txt")]) == 2
    assert hl.main([str(tmp_path / "missing.gz")]) == 2
    assert hl.main([str(path), "--scale-loop", "eight"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)


def test_rollout_launches_refuses_bad_input(tmp_path, capsys):
    rl = benchmark_script("rollout_launches")
    assert rl.main([]) == 2
    assert rl.main([str(tmp_path / "out"), "--envs", "0"]) == 2
    (tmp_path / "file").write_text("")
    assert rl.main([str(tmp_path / "file" / "out")]) == 2  # a directory under a file
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(line.startswith("error: ") for line in err)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_rollout_control_step_launches_what_a_scripted_one_does():
    """The claim `rollout_launches.py` exists to check: training adds no kernels of note around
    the physics (the policy, expert and records: a few hundred launches per control step)."""
    rl, hl = benchmark_script("rollout_launches"), benchmark_script("hlo_launches")
    texts = rl.compiled_texts(envs=2, scene="explicit_1ms", impl="warp")
    scripted = hl.loops(*hl.computations(texts["scripted"]))[0]["per_trip"]
    control = [r for r in hl.loops(*hl.computations(texts["rollout"])) if r["depth"] == 0 and r["trips"] == 80]
    assert len(control) == 1
    # XLA fuses the bigger program somewhat further (2 envs: 10,765 against 12,586): at most the
    # scripted count and a few percent, and the physics all there.
    assert 0.7 * scripted < control[0]["per_trip"] < 1.05 * scripted
