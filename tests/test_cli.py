"""The command line: outputs, and bad input as one line on stderr with exit status 2."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest

from mjx_dlo import cli, probes

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mjx_dlo", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=600)


def _stderr_lines(proc) -> list[str]:
    # MJX announces a missing optional warp backend on import; that is not our error line.
    return [line for line in proc.stderr.splitlines() if line.strip() and "import warp" not in line
            and "mujoco_warp" not in line]


@pytest.mark.parametrize("args, problem", [
    (["--mode", "4", "--stiffness", "1e5"], "unknown mode"),
    (["--mode", "x", "--stiffness", "1e5"], "unknown mode"),
    (["--mode", "2", "--stiffness", "1e7"], "outside"),
    (["--mode", "2", "--stiffness", "5e3"], "outside"),
    (["--mode", "2", "--stiffness", "nan"], "outside"),
    (["--mode", "2", "--stiffness", "inf"], "outside"),
    (["--mode", "2", "--stiffness", "soft"], "not a number"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, problem, capsys):
    # In process (a subprocess each costs a JAX + MuJoCo import); the process-level exit
    # status and the absence of a traceback are checked by test_missing_output_directory.
    out = tmp_path / "ep.npz"
    assert cli.main(["simulate", *args, "--out", str(out)]) == 2
    lines = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(lines) == 1 and problem in lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_missing_output_directory(tmp_path):
    proc = run("simulate", "--mode", "2", "--stiffness", "1e5", "--out", str(tmp_path / "no" / "ep.npz"))
    assert proc.returncode == 2 and "does not exist" in _stderr_lines(proc)[0] and "Traceback" not in proc.stderr
    assert len(_stderr_lines(proc)) == 1
    proc = run("export-scene", "--mode", "1", "--stiffness", "1e5", "--out", str(tmp_path / "no" / "s.xml"))
    assert proc.returncode == 2 and len(_stderr_lines(proc)) == 1


def test_video_without_imageio_is_refused_before_simulating(tmp_path):
    try:
        import imageio  # noqa: F401
        pytest.skip("imageio installed")
    except ImportError:
        pass
    out = tmp_path / "ep.npz"
    assert cli.main(["simulate", "--mode", "2", "--stiffness", "1e5", "--out", str(out),
                     "--video", str(tmp_path / "ep.mp4")]) == 2
    assert list(tmp_path.iterdir()) == []


def test_unknown_command_and_bad_bench_args():
    assert cli.main(["fly"]) == 2
    assert cli.main(["bench", "--envs", "0"]) == 2
    assert cli.main(["bench", "--seconds", "-1"]) == 2
    assert cli.main(["bench", "--timestep", "3"]) == 2  # 100 ms is no whole number of 3 ms steps
    assert cli.main(["bench", "--bending", "explicit,sideways"]) == 2
    assert cli.main(["bench", "--jacobian", "sparse,banded"]) == 2
    assert cli.main(["bench", "--tolerance", "1e-6,0"]) == 2
    assert cli.main(["bench", "--finger-solref", "8,-2"]) == 2
    assert cli.main(["bench", "--scene", "fast"]) == 2
    assert cli.main(["bench", "--bending-solver", "thomas,gauss"]) == 2
    assert cli.main(["bench", "--factorization", "dense,sparse"]) == 2
    assert cli.main(["bench", "--graph-mode", "cuda"]) == 2
    assert cli.main(["bench", "--impl", "gpu"]) == 2
    assert cli.main(["bench", "--out", "/nonexistent/dir/bench.jsonl", "--envs", "1"]) == 2
    assert cli.main(["bench", "--training", "--bc-std", "0.2,0"]) == 2


def test_the_device_out_of_memory_is_one_error_line(monkeypatch, capsys):
    """A batch too big for the device ends a command with one `error:` line and status 2:
    MuJoCo Warp's allocation failing inside its FFI call, as it read on one H100 at 49,152 envs,
    and XLA's own RESOURCE_EXHAUSTED. Any other RuntimeError is a bug and keeps its traceback."""
    import jax

    import train as train_cli

    warp = ("UNKNOWN: FFI callback error: RuntimeError: Failed to allocate 5033164800 bytes on device "
            "'cuda:0' [executable_name='jit_step']")
    xla = "RESOURCE_EXHAUSTED: Out of memory while trying to allocate 8589934592 bytes.\nBufferAssignment OOM"

    def fails(message):
        def command(args):
            raise jax.errors.JaxRuntimeError(message)
        return command

    monkeypatch.setitem(cli.COMMANDS, "bench", fails(warp))
    assert cli.main(["bench", "--envs", "49152"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: out of device memory (Failed to allocate 5033164800 bytes on device 'cuda:0')")
    assert err.count("\n") == 1 and "--envs" in err

    monkeypatch.setattr(train_cli, "_active", fails(xla))
    assert train_cli.main(["--task", "active", "--envs", "8"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: out of device memory (RESOURCE_EXHAUSTED: Out of memory while trying to allocate")
    assert err.count("\n") == 1

    monkeypatch.setitem(cli.COMMANDS, "bench", fails("INTERNAL: a bug"))
    with pytest.raises(RuntimeError, match="a bug"):
        cli.main(["bench"])


def test_the_graph_mode_reaches_mujoco_warp_and_the_bench_line(capsys):
    """`--graph-mode` sets how Warp runs MuJoCo Warp's step in the MJX model the bench steps, and
    its line says which ran; the Simulator refuses an unknown mode; on a CPU the line has no
    device memory (`device_memory` reads a GPU's). And `build_warp_modules` leaves the step no
    module defined at import to build: every one the step loads is in `WARP_STEP_MODULES`; and a
    warp Simulator leaves its first step nothing at all to build: the modules MuJoCo Warp's
    factories make at that step were found by walking it (`_warp_walk`) and built beforehand."""
    import warp as wp
    from warp._src.context import user_modules

    from mjx_dlo.sim import WARP_STEP_MODULES, Simulator, build_warp_modules

    with pytest.raises(ValueError, match="graph mode 'cuda'"):
        Simulator(impl="warp", graph_mode="cuda")
    assert Simulator(impl="warp", graph_mode="none").model.opt._impl.graph_mode == wp.JaxCallableGraphMode.NONE
    built = {name: set(m.execs) for name, m in user_modules.items()}  # the Simulator's walk and build
    assert sum(1 for name in built if "__locals__" in name and built[name]) >= 20  # factory-made kernels
    assert build_warp_modules("warp_fused") >= 0
    loaded = {name: set(m.execs) for name, m in user_modules.items()}
    assert all(loaded.get(name) for name in WARP_STEP_MODULES if name in user_modules)
    assert cli.main(["bench", "--impl", "warp", "--envs", "1", "--seconds", "0.1", "--graph-mode", "none"]) == 0
    line = json.loads(next(t for t in capsys.readouterr().out.splitlines() if t.startswith("{")))  # Warp prints too
    assert line["graph_mode"] == "none" and line["finite"] and "warp_graphs" not in line
    assert cli.device_memory() == {}
    # modules that exist at import and that the step loaded only now (factory-made kernels are new)
    late = [name for name, m in user_modules.items()
            if name in loaded and set(m.execs) != loaded[name] and name.startswith(("mujoco", "mjx_dlo"))]
    assert late == [], f"the step built {late}: add them to WARP_STEP_MODULES"
    # (MJX defines mujoco.mjx.warp.ffi's kernels at its first call: 79 ms to build on one H100)
    unwalked = [name for name, m in user_modules.items()
                if set(m.execs) != loaded.get(name, set()) and name != "mujoco.mjx.warp.ffi"]
    assert unwalked == [], f"the step built {unwalked}, which the walk missed"


def test_bench_training_runs_each_exploration_width(monkeypatch):
    """`bench --training --bc-std a,b` trains once per width with it in the config, and says so."""
    from mjx_dlo import active

    seen = []

    def train(run, config, **kwargs):
        seen.append(config.bc_std)
        return {"episodes": config.episodes, "seconds": {}}

    monkeypatch.setattr(active, "train", train)
    runs = cli.bench(cli.parser().parse_args(["bench", "--training", "--envs", "32", "--iterations", "1",
                                              "--bc-std", "0.2,0.05"]))["runs"]
    assert seen == [0.2, 0.05] and [r["bc_std"] for r in runs] == [0.2, 0.05]
    cli.bench(cli.parser().parse_args(["bench", "--training", "--envs", "32", "--iterations", "1"]))
    assert seen[-1] == active.ActiveConfig().bc_std


def test_simulate_writes_the_episode(tmp_path, native_episodes, capsys):
    out = tmp_path / "ep.npz"
    assert cli.main(["simulate", "--mode", "3", "--stiffness", "1e6", "--out", str(out)]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["phi"] == pytest.approx(1.0)
    ep = np.load(out)
    assert ep["features"].shape == (81, 75) and ep["state"].shape == (81, 22) and ep["action"].shape == (81, 4)
    assert ep["time"].shape == (81,) and ep["time"][-1] == pytest.approx(8.0)
    assert float(ep["stiffness"]) == 1e6 and float(ep["phi"]) == pytest.approx(1.0)
    assert np.allclose(ep["features"], native_episodes(3, 1e6)["features"], atol=1e-6)
    assert [p.name for p in tmp_path.iterdir()] == ["ep.npz"]  # no temporary file left


def test_tracking_noise_is_seeded():
    clean = np.zeros((81, 75))
    a = cli.add_tracking_noise(clean, 1e-3, 7)
    assert np.array_equal(a, cli.add_tracking_noise(clean, 1e-3, 7))
    assert not np.array_equal(a, cli.add_tracking_noise(clean, 1e-3, 8))
    assert 0.8e-3 < a.std() < 1.2e-3
    assert cli.add_tracking_noise(clean, 0.0, 7) is clean


def test_export_scene_opens_in_mujoco(tmp_path):
    out = tmp_path / "scene.xml"
    assert cli.main(["export-scene", "--mode", "1", "--stiffness", "3e5", "--out", str(out)]) == 0
    model = mujoco.MjModel.from_xml_path(str(out))
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("start").id)
    mujoco.mj_forward(model, data)
    assert np.allclose(data.site_xpos[model.site("tcp").id], probes.plan(1)["tcp0"], atol=1e-3)
    assert model.numeric("bending_young").data[0] == 3e5
    assert all(model.eq_active0[model.equality(n).id] for n in ("pin_x", "pin_y", "pin_z"))
    assert "Bending is NOT in this file" in out.read_text()
