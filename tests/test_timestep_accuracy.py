"""benchmarks/timestep_accuracy.py's input check (its episodes are the C engine's, measured
in benchmarks/results/)."""

from __future__ import annotations

from conftest import benchmark_script


def test_a_step_that_does_not_divide_the_control_interval_is_one_line_and_exit_2(tmp_path, capsys):
    assert benchmark_script("timestep_accuracy").main([str(tmp_path / "out"), "--dts", "2,3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --dts: time step 0.003 s does not divide")
    assert not (tmp_path / "out").exists()
