"""`eval.py RUN --report` (mjx_dlo/report.py): the reproduction report.

Fast cases read the committed GPU results (benchmarks/results: a flattened compare-modes run
and an active run) copied to a temporary directory; the slow one a tiny trained compare-modes
run (conftest.field_run), whose Fig. 2 is regenerated from its test predictions.
"""

from __future__ import annotations

import json
import os
import shutil

import pytest

import eval as eval_cli
from mjx_dlo import report
from mjx_dlo.figures import PAPER_MAE

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MODES = os.path.join(ROOT, "benchmarks", "results", "modes_h100_2026-12-13")
ACTIVE = os.path.join(ROOT, "benchmarks", "results", "active_h200_2026-12-13")


@pytest.fixture
def gpu_runs(tmp_path):
    return shutil.copytree(MODES, tmp_path / "modes"), shutil.copytree(ACTIVE, tmp_path / "active")


def test_report_of_the_gpu_results_puts_ours_beside_the_papers(gpu_runs, tmp_path, capsys):
    modes, active = map(str, gpu_runs)
    out = tmp_path / "rep"
    out.mkdir()
    assert eval_cli.main([modes, "--report", "--also", active, "--out-dir", str(out), "--no-frames"]) == 0
    printed = capsys.readouterr().out
    md = (out / "report.md").read_text()
    summary = json.load(open(os.path.join(MODES, "summary.json")))
    ev = json.load(open(os.path.join(ACTIVE, "eval.json")))
    for m, s in summary.items():  # our numbers, read from the run, beside the paper's constants
        row = f"| Mode {m} | {s['mae']:.4f} | {s['rmse']:.4f} | {PAPER_MAE[int(m)]:.4f} |"
        assert row in md and row in printed
    assert f"| mjx_dlo, sampled policy | 20,480 | {ev['sampled']['eval_mae']:.4f} | {ev['sampled']['eval_rmse']:.4f} |" in md
    assert "| paper (Sec. III-B) | 60,000 | 0.0192 | 0.0252 | 100 |" in md
    assert "| active_joint_training | 516.7 |" in md and "| train_mode3 | 13.4 |" in md
    assert "cuda:0" in md and "mujoco 3.17.0" in md
    for name in ("fig2.png", "fig3.png", "sizes.png", "epochs.png", "report.html"):
        assert (out / name).stat().st_size > 1000, name
    html = (out / "report.html").read_text()
    assert html.count("<table>") == sum(line.startswith("| --- |") for line in md.splitlines()) >= 4
    assert "data:image/png;base64," in html
    assert "<td>0.0192</td>" in html
    # Nothing written into the runs themselves, and no temporary files left.
    assert sorted(os.listdir(modes)) == sorted(os.listdir(MODES))
    assert not [n for n in os.listdir(out) if n.startswith(".")]


def test_report_without_opengl_says_so(gpu_runs, monkeypatch):
    active = str(gpu_runs[1])
    monkeypatch.setattr(report, "opengl_error", lambda: "no display")
    assert eval_cli.main([active, "--report"]) == 0
    md = open(os.path.join(active, "report.md")).read()
    assert "Not rendered: MuJoCo's renderer needs OpenGL, which this machine lacks (no display)" in md
    assert "No mode comparison in these runs." in md and "![Fig. 3](fig3.png)" in md


def test_a_preset_layout_reads_both_stages(gpu_runs, tmp_path):
    preset = tmp_path / "paper"
    preset.mkdir()
    for part, name in zip(gpu_runs, ("modes", "active"), strict=True):
        os.rename(part, preset / name)
    assert report.kind_of(str(preset)) == "preset"
    md = report.report([str(preset)], frames=False)["markdown"]
    assert "| Mode 2 | 0.0011 | 0.0013 | 0.0049 |" in md and "| mjx_dlo, deterministic policy | 20,480 | 0.0179 |" in md
    assert (preset / "report.html").exists() and "outside the stages" not in md
    # The preset's own record adds the time its invocations spent in no stage.
    from mjx_dlo.preset import PRESETS, write_stages

    stages = write_stages(str(preset), PRESETS["paper"], str(preset / "modes"), str(preset / "active"), "finished",
                          "explicit_1ms", [{"wall_seconds": 1000.0, "stage_seconds": 960.0}])
    md = report.report([str(preset)], frames=False)["markdown"]
    assert "| outside the stages: start, imports, setup, writes | 40.0 |" in md
    assert f"| **with it** | **{stages['total_seconds'] + 40:.1f}** |" in md


def test_unknown_directories_and_bad_options_exit_2(tmp_path, capsys):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("x")
    for argv, match in (([str(tmp_path / "other"), "--report"], "is not a modes, compare-modes, active or preset"),
                        ([str(tmp_path / "none"), "--report"], "is not a run directory"),
                        ([MODES, "--report", "--out-dir", str(tmp_path / "missing")], "does not exist"),
                        ([MODES, "--no-frames"], "apply to --report"),
                        ([MODES, "--report", "--tracks", "x.npz"], "separate commands")):
        assert eval_cli.main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and "\n" not in err and match in err, err
    assert os.listdir(tmp_path / "other") == ["notes.txt"]


def test_markdown_to_html_subset():
    html = report.markdown_to_html("# T\n\n| a | b |\n| --- | --- |\n| **1** | `x` |\n\n- one\n- two\n\ntext *em*\n")
    assert "<h1>T</h1>" in html and "<th>a</th>" in html and "<td><strong>1</strong></td>" in html
    assert "<td><code>x</code></td>" in html and "<ul><li>one</li><li>two</li></ul>" in html
    assert "<p>text <em>em</em></p>" in html


@pytest.mark.slow  # trains a tiny 1D CNN (conftest.field_run)
def test_report_of_a_trained_compare_modes_run(field_run, capsys):
    assert eval_cli.main([field_run, "--report", "--no-frames"]) == 0
    md = open(os.path.join(field_run, "report.md")).read()
    metrics = json.load(open(os.path.join(field_run, "mode2", "metrics.json")))
    assert f"| Mode 2 | {metrics['test_mae']:.4f} | {metrics['test_rmse']:.4f} | 0.0049 |" in md
    assert "(regenerated from the runs' test predictions)" in md and "No active-perception run" in md
    assert os.path.getsize(os.path.join(field_run, "fig2.png")) > 1000
    assert "| train_mode2 |" in md and "Mode 2 dataset: 60 episodes" in md
