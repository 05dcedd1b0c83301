"""benchmarks/solver_phases.py's summary (the C-engine episodes are the benchmark's, not a
test's): per simulated second, the mean and the batch's worst episode, and one-line errors."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import benchmark_script


def test_per_second_rows_take_the_worst_episode_of_each_step():
    phases = benchmark_script("solver_phases")
    steps = np.zeros((2, 6, len(phases.FIELDS)), np.int32)  # 2 episodes, 3 steps per second
    steps[0, :, 0] = [1, 1, 1, 2, 8, 2]  # iterations
    steps[1, :, 0] = [1, 1, 1, 4, 2, 2]
    steps[..., 1] = 3 * steps[..., 0]  # line-search evaluations
    steps[..., 2] = [[190, 200, 195, 180, 170, 175], [190, 201, 195, 185, 172, 176]]
    first, second = phases.summarise(steps, 3, limit=8)
    assert first == {"second": 0, "iterations_mean": 1.0, "iterations_max_over_episodes": 1.0,
                     "steps_with_an_episode_at_limit": 0.0, "line_search_mean": 3.0,
                     "line_search_max_over_episodes": 3.0, "nefc_mean": pytest.approx(195.1666, abs=1e-3),
                     "nefc_max": 201}
    assert second["iterations_mean"] == pytest.approx(20 / 6)
    assert second["iterations_max_over_episodes"] == pytest.approx((4 + 8 + 2) / 3)
    assert second["steps_with_an_episode_at_limit"] == pytest.approx(1 / 3)
    assert second["line_search_max_over_episodes"] == pytest.approx(14.0)
    whole = phases.summarise(steps, 6, limit=8)
    assert len(whole) == 1 and whole[0]["iterations_max_over_episodes"] == pytest.approx((1 + 1 + 1 + 4 + 8 + 2) / 6)
    assert "| 1 | 3.33 | 4.67 | 33.3 % |" in phases.table([first, second], whole[0] | {"second": "whole episode"})


def test_bad_arguments_are_one_line_and_exit_2(capsys, tmp_path):
    phases = benchmark_script("solver_phases")
    assert phases.main([str(tmp_path), "--modes", "4"]) == 2
    (tmp_path / "file").write_text("")
    assert phases.main([str(tmp_path / "file" / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("error: ") for line in err)
