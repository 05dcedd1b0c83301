"""benchmarks/timestep_accuracy.py's input check (its episodes are the C engine's, measured
in benchmarks/results/)."""

from __future__ import annotations

from conftest import benchmark_script


def test_a_step_that_does_not_divide_the_control_interval_is_one_line_and_exit_2(tmp_path, capsys):
    assert benchmark_script("timestep_accuracy").main([str(tmp_path / "out"), "--dts", "2,3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --dts: time step 0.003 s does not divide")
    assert not (tmp_path / "out").exists()


def test_impratio_reaches_the_model_and_names_the_row():
    """`--impratio R` is a Setting field: the scene and MuJoCo's model get it, the reference
    keeps the scene's, and the table names the row by it."""
    from mjx_dlo import timestep
    from mjx_dlo.config import SCENE
    from mjx_dlo.scene import build_model

    setting = timestep.Setting(1e-3, "explicit", impratio=3.0)
    assert build_model(scene=setting.scene()).opt.impratio == 3.0
    assert timestep.REFERENCE.scene().impratio == SCENE.impratio
    row = setting.label() | {"mode": 1, "stiffness": 1e4}
    assert benchmark_script("timestep_accuracy")._variant(row) == "explicit, impratio 3"
