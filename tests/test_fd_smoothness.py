"""benchmarks/fd_smoothness.py: the step check of the identifiability study for a named setting,
on the short probe (four 1.2 s C-engine episodes), and one-line errors."""

from __future__ import annotations

import json

from conftest import benchmark_script


def test_explicit_1ms_sensitivity_agrees_at_h_and_half_h_on_the_short_probe(tmp_path, capsys):
    smooth = benchmark_script("fd_smoothness")
    assert smooth.main([str(tmp_path), "--settings", "explicit_1ms", "--modes", "2", "--probe", "short"]) == 0
    (row,) = [json.loads(line) for line in (tmp_path / "rows.jsonl").read_text().splitlines()]
    assert row["setting"] == "explicit_1ms" and row["mode"] == 2 and row["probe_s"] == 1.2
    # The same episodes as test_identifiability's step check (10.4 % there): h and h / 2 agree.
    assert 0.0 < row["relative_total"] < 0.2 and row["fisher_h"] > 0
    # Probe design's one-sided differences of the same episodes agree as test_design asks.
    assert 0.5 < row["forward_over_backward"] < 2.0
    assert "| explicit_1ms | 1.2 | 2 | " in (tmp_path / "table.md").read_text()
    # The diagnostic settings reach the scene: the table contact's time constant among them.
    assert smooth.SETTINGS["implicit_2ms_finger8_table10"].scene().table_solref == (0.010, 1.0)
    assert smooth.main([str(tmp_path), "--settings", "explicit_1ms,nope"]) == 2
    assert smooth.main([str(tmp_path), "--modes", "4"]) == 2
    assert "nope" in capsys.readouterr().err
