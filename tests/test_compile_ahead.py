"""benchmarks/compile_ahead.py: its one-line refusals, and how it runs each way in a process of
its own (the processes faked here; the real ones train for minutes on this CPU)."""

from __future__ import annotations

import json
import subprocess

from conftest import benchmark_script


def test_refuses_bad_input_in_one_line(tmp_path, capsys):
    ca = benchmark_script("compile_ahead")
    out = tmp_path / "rows.jsonl"
    for argv in ([], [str(out), "--order", "ahead,soon"], [str(out), "--envs", "0"]):
        assert ca.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith("error: ") and err.count("\n") == 1, err
    assert not out.exists()


def test_each_way_runs_in_its_own_process_with_the_cache_it_is_given(tmp_path, monkeypatch, capsys):
    ca = benchmark_script("compile_ahead")
    out, seen = tmp_path / "rows.jsonl", []

    def fake(cmd, env, **kwargs):
        way = cmd[cmd.index("--way") + 1]
        seen.append((way, env.get("JAX_COMPILATION_CACHE_DIR")))
        if way == "ahead" and len(seen) > 2:  # the third process fails
            return subprocess.CompletedProcess(cmd, 1, "", "Traceback ...\nValueError: boom\n")
        return subprocess.CompletedProcess(cmd, 0, "log line\n" + json.dumps({"way": way}) + "\n", "")

    monkeypatch.setattr(ca.subprocess, "run", fake)
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    assert ca.main([str(out), "--order", "after,after", "--compile-cache", str(tmp_path / "cache")]) == 0
    assert seen == [("after", str(tmp_path / "cache"))] * 2
    assert [json.loads(r)["way"] for r in out.read_text().splitlines()] == ["after", "after"]
    capsys.readouterr()
    assert ca.main([str(out), "--order", "ahead"]) == 2  # a failed way: one line, no row
    assert seen[-1] == ("ahead", None)  # no --compile-cache: none set
    assert capsys.readouterr().err == "error: the ahead run failed: ValueError: boom\n"
    assert len(out.read_text().splitlines()) == 2
