"""`train.py --preset paper` (`mjx_dlo.preset`): the whole pipeline, stage by stage, resumable.

Run at a tiny scale on the synthetic datasets (conftest) and the surrogate environment
(tests/surrogate.py), with the configs of test_training's compare-modes case and of
test_active's run, so that every compile is one the session's cache already holds.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
import subprocess
import sys
import threading
import time

import jax.numpy as jnp
import pytest

import train as train_cli
from mjx_dlo import active, compare, preset, supervised
from mjx_dlo.errors import InputError
from test_active import CONFIG as ACTIVE_CONFIG
from test_active import _env

MODES_CONFIG = supervised.TrainConfig(epochs=6, patience=3, batch_size=8, chunk=6)
TINY = preset.Preset("tiny", mode_episodes=60, active_episodes=ACTIVE_CONFIG.episodes, envs=ACTIVE_CONFIG.envs,
                     generation_envs=ACTIVE_CONFIG.envs)


def test_the_pipeline_runs_in_stages_and_continues(tmp_path, synthetic_data):
    out = str(tmp_path / "paper")
    root = os.path.dirname(synthetic_data[1])
    spy, prepared_on = [], []
    train, prepare, generate = active.train, active.prepare, compare.datasets.generate_together

    def counted(*args, **kwargs):
        spy.append(kwargs.get("time_limit"))
        return train(*args, **kwargs)

    def prepare_here(*args, **kwargs):  # where, and under which GIL switch interval
        prepared_on.append((threading.current_thread() is threading.main_thread(), sys.getswitchinterval()))
        return prepare(*args, **kwargs)

    def generate_started(*args, started=None, **kwargs):  # the datasets exist: their simulator's first batch stood in
        started()
        return generate(*args, **kwargs)
    run = lambda limit: preset.run_paper(out, TINY, MODES_CONFIG, ACTIVE_CONFIG, impl="jax", time_limit=limit,  # noqa: E731
                                         quiet=True, data_root=root, env=_env(), prepare_during_generation=True)
    # A call whose time is up after the mode comparison stops before the RL stage, and says so.
    first = run(1e-9)
    assert first["status"] == "paused" and not os.path.exists(os.path.join(out, "active"))
    assert "| active training episodes | not started |" in open(os.path.join(out, "stages.md")).read()
    # MJX runs the three modes' episodes in one batch: one generation stage.
    assert [s["stage"] for s in first["stages"]] == ["generate_modes", "train_mode1", "train_mode2", "train_mode3"]
    assert set(first["modes"]) == {"1", "2", "3"} and first["modes"]["2"]["paper_mae"] == 0.0049
    # The next call reuses the finished stage and runs the rest, the RL stage built on a host
    # thread from when the generation's physics runs (here, a stand-in for it).
    interval = sys.getswitchinterval()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(active, "train", counted)
        mp.setattr(active, "prepare", prepare_here)
        mp.setattr(compare.datasets, "generate_together", generate_started)
        done = run(None)
    assert spy == [None] and prepared_on == [(False, min(interval, 5e-4))] and sys.getswitchinterval() == interval
    assert done["status"] == "finished" and done["active"]["episodes"] == ACTIVE_CONFIG.episodes
    assert done["modes"] == first["modes"]
    names = [s["stage"] for s in done["stages"]]
    assert names[:4] == [s["stage"] for s in first["stages"]]
    assert {"active_setup", "active_behaviour_cloning", "active_estimator_pretraining", "active_joint_training",
            "active_eval"} <= set(names)
    assert "active_compile_rollout" in names  # prepared beside the CNNs (`active.prepare`)
    assert done["total_seconds"] == pytest.approx(sum(s["seconds"] for s in done["stages"]), abs=0.1)
    # Each invocation's wall time beside the stage time it added: the rest is in no stage.
    calls = done["invocations"]
    assert len(calls) == 2 and calls[0] == first["invocations"][0]
    assert calls[0]["stage_seconds"] == pytest.approx(first["total_seconds"], abs=0.05)
    assert sum(c["stage_seconds"] for c in calls) == pytest.approx(done["total_seconds"], abs=0.05)
    assert all(0 < c["stage_seconds"] <= c["wall_seconds"] + 0.01 for c in calls)
    assert done["outside_stages_seconds"] == pytest.approx(sum(c["wall_seconds"] - c["stage_seconds"] for c in calls),
                                                           abs=0.05)
    det = done["active"]["eval"]["deterministic"]
    assert 0 <= det["eval_mae"] <= det["eval_rmse"] <= 1 and done["active"]["paper"]["eval_mae"] == 0.0192
    with open(os.path.join(out, "stages.json")) as f:
        assert json.load(f) == json.loads(json.dumps(done))
    md = open(os.path.join(out, "stages.md")).read()
    assert "| **total** |" in md and "0.0192" in md and "| Mode 3 test MAE (1D CNN) |" in md
    assert f"| **with it** | **{done['total_seconds'] + done['outside_stages_seconds']:.1f}** |" in md
    assert "scene explicit_1ms" in md.splitlines()[0]
    # Once finished, running it again trains nothing more and reports the same numbers.
    # (An invocation's wall time starts where the caller says: train.py's, at its imports.)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(active, "train", counted)
        again = preset.run_paper(out, TINY, MODES_CONFIG, ACTIVE_CONFIG, impl="jax", quiet=True, data_root=root,
                                 env=_env(), started=time.time() - 100)
    assert spy == [None] and again["active"] == done["active"] and again["modes"] == done["modes"]
    assert again["invocations"][:2] == calls and again["invocations"][2]["wall_seconds"] >= 100
    # Another setting is not taken for a finished run: the RL stage refuses it, in one line.
    with pytest.raises(InputError, match="another setting"):
        preset.run_paper(out, TINY, MODES_CONFIG, dataclasses.replace(ACTIVE_CONFIG, seed=1), impl="jax",
                         quiet=True, data_root=root, env=_env())


def test_beside_runs_its_work_once_on_a_thread_when_started_else_when_finished():
    """`compare.Beside`: `start` runs the work on another thread, with a short GIL switch
    interval until it ends; `finish` waits for it and raises its error; unstarted (or not
    threaded), the work runs in `finish`, on the caller's thread; never twice."""
    interval, ran, release = sys.getswitchinterval(), [], threading.Event()

    def work():
        assert release.wait(timeout=60)
        ran.append((threading.current_thread() is threading.main_thread(), sys.getswitchinterval()))

    beside = compare.Beside(work)
    beside.start()
    beside.start()
    assert ran == [] and sys.getswitchinterval() == min(interval, 5e-4)  # running, not done
    release.set()
    beside.finish()
    beside.start()
    beside.finish()
    assert ran == [(False, min(interval, 5e-4))] and sys.getswitchinterval() == interval
    for threaded, start in ((True, False), (False, True)):
        ran.clear()
        beside = compare.Beside(work, threaded=threaded)
        if start:
            beside.start()
        assert ran == []
        beside.finish()
        beside.finish()
        assert ran == [(True, interval)]

    def fails():
        raise RuntimeError("the RL stage could not be built")

    beside = compare.Beside(fails)
    beside.start()
    with pytest.raises(RuntimeError, match="could not be built"):
        beside.finish()
    assert sys.getswitchinterval() == interval
    compare.Beside(None).start()
    compare.Beside(None).finish()


def test_beside_runs_its_setup_from_begin_and_its_work_only_after_the_setup():
    """`compare.Beside(setup=)`: `begin` starts the setup on a host thread; `start` waits for it
    (the device's steps start after it: its Warp arrays are made before any graph capture)
    and then starts the work; a setup's error stops the work and comes out of `finish`;
    without `begin` (or not threaded), `finish` runs setup then work, on the caller's thread."""
    order, release = [], threading.Event()

    def setup():
        assert release.wait(timeout=60)
        order.append(("setup", threading.current_thread() is threading.main_thread()))

    def work():
        order.append(("work", threading.current_thread() is threading.main_thread()))

    beside = compare.Beside(work, setup=setup)
    beside.begin()
    beside.begin()
    assert order == []  # the setup waits on `release`, on its thread
    threading.Timer(0.2, release.set).start()
    beside.start()  # returns only once the setup has ended
    assert order[0] == ("setup", False)
    beside.finish()
    assert order == [("setup", False), ("work", False)]
    for threaded, begin in ((True, False), (False, True)):
        order.clear()
        beside = compare.Beside(work, threaded=threaded, setup=setup)
        if begin:
            beside.begin()
            beside.start()
        assert order == []
        beside.finish()
        beside.finish()
        assert order == [("setup", True), ("work", True)]

    def fails():
        raise RuntimeError("no Simulator")

    order.clear()
    beside = compare.Beside(work, setup=fails)
    beside.begin()
    beside.start()
    with pytest.raises(RuntimeError, match="no Simulator"):
        beside.finish()
    assert order == []


def test_what_touches_the_device_is_built_before_prepare(monkeypatch):
    """`active.build` makes the trainers (one environment per batch size: the run's, the side
    batch's), the placed learner and the side rollout's example arguments, their programs ended;
    `prepare(..., built=)` only traces and compiles: it builds nothing and runs nothing on the
    device (beside the generation's steps)."""
    built, taken, placed, lowered = [], [], [], []

    class Trainer:
        def __init__(self, env, config, devices):
            taken.append(env)

        def init(self, key):
            return {"w": jnp.zeros(2)}

        def place(self, learner):
            placed.append(learner)
            return learner

        @functools.cached_property
        def iteration(self):
            placed.append("iteration")  # its template's key is made on the device

        def collect_example(self, learner):
            return (learner["w"] + 1,)

        def compile_iteration(self, learner):
            assert "iteration" in self.__dict__
            return "iteration"

        def compile_collect(self, example):
            lowered.append(example)

    monkeypatch.setattr(active, "make_env", lambda impl, n, scene: built.append(n) or f"env{n}")
    monkeypatch.setattr(active, "Trainer", Trainer)
    ready = active.build(ACTIVE_CONFIG, impl="jax", devices=["device"], eval_episodes=4)
    run, side = active._batches(ACTIVE_CONFIG, 4)
    assert sorted(built) == sorted([run, side]) and taken == [f"env{run}", f"env{side}"]
    assert len(placed) == 2 and ready.collect_example[0].tolist() == [1, 1]
    for name in ("place", "init", "collect_example"):
        monkeypatch.setattr(Trainer, name, lambda *a, name=name: pytest.fail(f"{name} in prepare"))
    monkeypatch.setattr(active, "make_env", lambda *a: pytest.fail("an environment built in prepare"))
    prepared = active.prepare(ACTIVE_CONFIG, built=ready)
    assert prepared.trainer is ready.trainer and prepared.side is ready.side and prepared.learner is ready.learner
    assert prepared.iteration == "iteration" and lowered == [ready.collect_example]
    assert prepared.seconds["setup"] == ready.seconds


def test_a_preset_refuses_its_own_settings_being_changed(capsys):
    assert train_cli.main(["--preset", "paper", "--episodes", "5"]) == 2
    assert capsys.readouterr().err.strip().startswith("error: --preset paper fixes")
    assert train_cli.main(["--preset", "paper", "--scene", "fast"]) == 2
    assert "invalid choice: 'fast'" in capsys.readouterr().err
    assert train_cli.main(["--task", "modes", "--scene", "implicit_2ms", "--data", "d", "--out", "r"]) == 2
    assert "drop --scene" in capsys.readouterr().err
    assert train_cli.main(["--task", "active", "--generation-envs", "512"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--generation-envs is the preset's" in err
    for order in ("during", "after"):
        assert train_cli.main(["--task", "active", f"--prepare-{order}-generation"]) == 2
        assert capsys.readouterr().err == (f"error: --prepare-{order}-generation orders the preset's stages; "
                                           "it needs --preset\n")
    assert train_cli.parser().parse_args(["--preset", "paper"]).prepare_during_generation is None  # after: the default
    assert train_cli.main(["--preset", "paper", "--prepare-during-generation", "--prepare-after-generation"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not allowed with argument --prepare-during-generation" in err
    with pytest.raises(Exception, match="trains 60000 active episodes"):
        preset.run_paper("unused", preset.PRESETS["paper"], MODES_CONFIG, ACTIVE_CONFIG)


def test_train_py_ends_with_its_status_and_its_words():
    """train.py ends its process without Python's teardown (`exit_now`): the status and what it
    printed still arrive, one line and no traceback."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    proc = subprocess.run([sys.executable, "train.py", "--preset", "paper", "--episodes", "5"], cwd=root,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and proc.stderr.startswith("error: --preset paper fixes")


def test_generation_runs_in_its_own_batch_unless_generation_envs_says(monkeypatch, tmp_path):
    """The paper's datasets are generated 10,240 at a time (one batch per mode), whatever RL's
    batch (12,000); `--generation-envs` sets generation's, `--envs` RL's."""
    from mjx_dlo import compare

    seen = []

    class Stop(Exception):
        pass

    def spy(out, episodes, config, impl="auto", envs=256, **kwargs):
        seen.append(envs)
        raise Stop

    monkeypatch.setattr(compare, "compare_modes", spy)
    paper = preset.PRESETS["paper"]
    assert paper.generation_envs >= paper.mode_episodes  # one batch a mode
    # --envs is RL's batch alone; --generation-envs generation's.
    for argv, want in (([], paper.generation_envs), (["--envs", "512"], paper.generation_envs),
                       (["--generation-envs", "512"], 512)):
        with pytest.raises(Stop):
            train_cli.main(["--preset", "paper", "--out", str(tmp_path / "paper"), *argv])
        assert seen.pop() == want


def test_the_paper_preset_trains_the_papers_episodes_in_whole_iterations():
    """60,000 phase-3 episodes, as the paper: RL's batch divides them, so no iteration runs
    episodes past the paper's count (12,288 ran 61,440), and whole PPO groups fill it."""
    paper = preset.PRESETS["paper"]
    config = active.ActiveConfig(envs=paper.envs, episodes=paper.active_episodes)
    assert config.iterations * config.envs == paper.active_episodes == 60_000
    assert config.buffer >= config.envs
