"""Active perception (`mjx_dlo.active`, `replay`, `ppo`, the `train.py` / `eval.py` paths).

The PPO loop is tested on `SurrogateProbe`, a cheap test double with the real environment's
contract (tests/surrogate.py): MJX's compile of the real scene takes minutes on a CPU, the
surrogate's seconds. The real environment runs through the trainer once, in the one test
marked slow. Compiles dominate the cost, so one session-scoped run (`trained`) serves most
tests; the resume scenario trains a second one of the same shapes. The in-process runs use
one CPU device; `tests/sharded_check.py` trains on two (`XLA_FLAGS=
--xla_force_host_platform_device_count=2`, which must be set before JAX starts, hence a
subprocess: every other test keeps JAX's default single CPU device; it is marked slow, so
`make test-all` runs it and `make test` does not).
"""

from __future__ import annotations

import csv
import dataclasses
import glob
import importlib
import json
import math
import os
import shutil
import time
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import losses as ppo_losses

from models.policy import make_ppo_networks
from mjx_dlo import active, ppo, replay
from mjx_dlo.errors import InputError
from mjx_dlo.progress import Progress
from surrogate import SurrogateProbe

NAN_ABOVE = 0.85  # episodes with phi above this fail (NaN observations): ~15% of them
CONFIG = active.ActiveConfig(envs=8, episodes=32, bc_episodes=8, bc_steps=50, pretrain_episodes=16,
                             pretrain_steps=20, buffer=64, estimator_batch=16, estimator_replay=2,
                             episodes_per_update=4, minibatch=16, checkpoint_every=16, seed=0)
METRICS = [f for f in active.HISTORY_FIELDS if f not in ("iteration", "episodes", "seconds")]


def _env():
    return SurrogateProbe(nan_above=NAN_ABOVE)


def _history(run) -> list[dict]:
    with open(os.path.join(run, "history.csv")) as f:
        return list(csv.DictReader(f))


def _leaves(tree) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _stderr_lines(text: str) -> list[str]:
    # MJX announces a missing optional warp backend on import; that is not our error line.
    return [line for line in text.splitlines()
            if line.strip() and "import warp" not in line and "import mujoco_warp" not in line]


def _cli(name: str):
    # Imported where used, so that a broken entry point fails its own tests, not this module.
    return importlib.import_module(name)


@pytest.fixture(scope="session")
def trained(tmp_path_factory):
    """One small surrogate run (4 iterations of 8 episodes, faults injected) and the live
    Learner of its last checkpoint, as it was in device memory (not read back from disk)."""
    run = str(tmp_path_factory.mktemp("active") / "run")
    saved = []
    save = active._Checkpoints.save

    events = []  # saves, waits and the evaluation, in their order

    def spy(self, step, learner, extra):
        save(self, step, learner, extra)
        saved.append(step)
        events.append(f"save {step}")
        spy.last = learner  # earlier ones are donated to the next iteration; the last one is not

    wait, evaluate = active._Checkpoints.wait, active._evaluate

    def waits(self):
        events.append("wait")
        wait(self)

    def evaluates(*args, **kwargs):
        events.append("evaluate")
        return evaluate(*args, **kwargs)

    compiles = []  # the side batch's rollout compiles after each `episodes` call
    episodes = active.Trainer.episodes

    def count(self, *args, **kwargs):
        out = episodes(self, *args, **kwargs)
        compiles.append(self.collect._cache_size())
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(active._Checkpoints, "save", spy)
        mp.setattr(active.Trainer, "episodes", count)
        mp.setattr(active._Checkpoints, "wait", waits)
        mp.setattr(active, "_evaluate", evaluates)
        summary = active.train(run, CONFIG, env=_env(), quiet=True)
    return SimpleNamespace(run=run, summary=summary, saved=saved, live=spy.last, collect_compiles=compiles,
                           events=events)


@pytest.fixture(scope="session")
def loaded(trained):
    return active.load(trained.run, env=_env())


# -- the run directory ---------------------------------------------------------------------------
def test_history_has_one_finite_row_per_iteration(trained):
    rows = _history(trained.run)
    assert [int(r["iteration"]) for r in rows] == [1, 2, 3, 4]
    assert [int(r["episodes"]) for r in rows] == [8, 16, 24, 32]
    assert list(rows[0]) == list(active.HISTORY_FIELDS)
    values = np.array([[float(r[k]) for k in METRICS] for r in rows])
    assert np.isfinite(values).all()
    assert sum(float(r["faults"]) for r in rows) > 0  # nan_above made some phase-3 episodes fail


def test_the_evaluation_reuses_phase_one_s_rollout(trained):
    """Phases 1, 2 and the evaluation roll out in one compile of the side batch: the training
    step, compiled ahead from the live Learner, hands back a Learner of the same types (lowered
    from `abstract()`, its weak types differed and the evaluation compiled the rollout again:
    83 s more on this CPU with the real environment)."""
    assert trained.collect_compiles == [1, 1, 1]


def test_metrics_json_summarises_the_finished_run(trained):
    with open(os.path.join(trained.run, "metrics.json")) as f:
        summary = json.load(f)
    assert summary["status"] == "finished" and summary["episodes"] == 32 and summary["iterations"] == 4
    rows = _history(trained.run)
    phase3_faults = sum(int(float(r["faults"])) for r in rows)
    assert summary["faults"] >= phase3_faults > 0  # phases 1-2 add theirs
    # The window (1000 episodes) covers the whole run: the moving MAE is the mean of all rows.
    assert math.isfinite(summary["moving_mae"]) and math.isfinite(summary["moving_rmse"])
    assert summary["moving_mae"] == pytest.approx(np.mean([float(r["mae"]) for r in rows]), rel=1e-9)
    assert summary["moving_rmse"] == pytest.approx(np.sqrt(np.mean([float(r["rmse"]) ** 2 for r in rows])), rel=1e-9)
    assert math.isfinite(summary["pretrain"]["loss"]) and math.isfinite(summary["pretrain"]["train_mae"])
    # Phases 1-2 each split into their rollout (with its compile) and their fit, for profiling.
    for phase, stage in (("behaviour_cloning", "behaviour_cloning"), ("pretrain", "estimator_pretraining")):
        split = summary[phase]
        assert split["rollout_seconds"] > 0 and split["fit_seconds"] > 0
        assert split["rollout_seconds"] + split["fit_seconds"] == pytest.approx(summary["seconds"][stage], abs=1e-6)
    assert math.isfinite(summary["behaviour_cloning"]["loss"])
    assert summary == json.loads(json.dumps(trained.summary))  # train() returns what it wrote


def test_figure_tensorboard_and_checkpoints_are_written(trained):
    with open(os.path.join(trained.run, "fig3.png"), "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    events = glob.glob(os.path.join(trained.run, "tensorboard", "events.out.tfevents.*"))
    assert len(events) == 1
    with open(events[0], "rb") as f:
        content = f.read()
    assert b"active/mae" in content and b"active/policy_loss" in content  # the scalars' tags
    # Phases 1-2 end with checkpoint 0; then every checkpoint_every = 16 episodes = 2 iterations.
    assert trained.saved == [0, 2, 4]
    steps = sorted(int(d) for d in os.listdir(os.path.join(trained.run, "checkpoints")) if d.isdigit())
    assert steps and steps[-1] == 4 and set(steps) <= {0, 2, 4}


def test_the_last_checkpoint_is_written_beside_the_evaluation(trained):
    """A finished run evaluates while orbax writes its last checkpoint (~3 s of the preset's on
    one H100) and waits for that write only before it returns."""
    assert trained.events[-3:] == ["save 4", "evaluate", "wait"]


def test_a_checkpoint_keeps_what_was_saved_while_it_is_written(tmp_path, monkeypatch):
    """`save` returns before orbax writes: what the run then donates or changes (the learner's
    buffers to the next step, `extra`'s times) must not reach the checkpoint."""
    from orbax.checkpoint._src.handlers import json_checkpoint_handler as handler

    def slow_dumps(x):  # a write that comes after the run has moved on, as on the H100 (2-3 s)
        time.sleep(0.5)
        return json.dumps(x)
    monkeypatch.setattr(handler, "json", SimpleNamespace(dumps=slow_dumps, loads=json.loads))
    ckpt = active._Checkpoints(str(tmp_path))
    tree = {"w": jnp.arange(4.0), "n": jnp.int32(3)}
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), tree)
    extra = {"seconds": {"setup": 1.5}, "faults": 0}
    ckpt.save(7, tree, extra)
    later = jax.jit(lambda t: jax.tree.map(lambda x: x + 1, t), donate_argnums=0)(tree)
    extra["seconds"]["setup"], extra["faults"] = 9.0, 2
    restored, saved = ckpt.restore(abstract)
    assert ckpt.latest() == 7 and saved == {"seconds": {"setup": 1.5}, "faults": 0}
    assert restored["w"].tolist() == [0.0, 1.0, 2.0, 3.0] and int(restored["n"]) == 3
    assert later["w"].tolist() == [1.0, 2.0, 3.0, 4.0]


def test_a_finished_run_evaluates_itself(trained):
    result = trained.summary["eval"]
    with open(os.path.join(trained.run, "eval.json")) as f:
        assert json.load(f)["deterministic"] == result["deterministic"]
    for name in ("deterministic", "sampled"):
        # 100 episodes although the buffer holds 64: evaluation rolls whole batches of envs.
        assert result[name]["n"] + result[name]["faults"] == 100 and result[name]["faults"] > 0
        assert 0.0 <= result[name]["eval_mae"] <= result[name]["eval_rmse"] < 1.0


def test_observation_statistics_keep_their_floor(trained, loaded):
    _, learner = loaded
    std = np.asarray(learner.normaliser.std)
    assert std.min() >= CONFIG.obs_std_floor * (1 - 1e-6)
    # The surrogate's 14 joint inputs never move: they sit exactly at the floor, not at 1e-6.
    assert np.allclose(std[:14], CONFIG.obs_std_floor)


def test_cloning_keeps_the_means_off_the_tanh_tails():
    config = dataclasses.replace(CONFIG, bc_steps=1000)
    trainer = active.Trainer(_env(), config, jax.devices())
    learner = trainer.place(trainer.init(jax.random.key(0)))
    demo = trainer.episodes(learner, jax.random.key(1), 8, 0.0, scripted=True)
    ok = demo["valid"].astype(bool)  # as train() does: failed episodes are not cloned
    obs, labels = demo["obs"][ok], demo["label"][ok]
    learner, loss = trainer.clone(learner, obs, labels)
    logits = trainer.network.policy_network.apply(learner.normaliser, learner.agent.policy, obs[:, :-1])
    gaussian = trainer.network.parametric_action_distribution.create_dist(logits)
    loc, scale = np.asarray(gaussian.loc), np.asarray(gaussian.scale)
    # The script's gripper commands are +-1; cloned as +-0.95 the means settle near
    # atanh(0.95) = 1.83 (unclipped, fitted after the tanh, they overshot to 6.6 and stayed).
    assert 1.5 < np.abs(loc[..., 0]).max() < 2.2
    assert np.abs(np.tanh(loc) - np.clip(labels, -0.95, 0.95)).max() < 0.05
    assert np.abs(scale - config.bc_std).max() < 0.02  # the exploration noise it was told to leave


def test_each_episode_takes_its_own_noise_scale(loaded):
    """`episodes` with one noise scale per episode (how the evaluation runs both its policies
    in one rollout): each episode is the one a rollout at its scale alone gives, 0 the mean."""
    trainer, learner = loaded
    key = jax.random.key(7)
    mixed = trainer.episodes(learner, key, 12, np.tile(np.float32([0.0, 1.0]), 6))  # 2 batches of 8
    for scale, part in ((0.0, slice(0, None, 2)), (1.0, slice(1, None, 2))):
        alone = trainer.episodes(learner, key, 12, scale)
        for name in ("raw_action", "obs", "phi", "valid"):
            np.testing.assert_array_equal(mixed[name][part], alone[name][part], err_msg=f"{name} at {scale}")
    ok = mixed["valid"].astype(bool)
    logits = trainer.network.policy_network.apply(learner.normaliser, learner.agent.policy, mixed["obs"][:, :-1])
    mean = np.asarray(trainer.network.parametric_action_distribution.create_dist(logits).loc)
    gap = np.abs(mixed["raw_action"] - mean).max(axis=(1, 2))
    assert ok[0::2].any() and ok[1::2].any()
    assert np.all(gap[0::2][ok[0::2]] < 1e-5)  # the deterministic policy acts at its mean
    assert np.all(gap[1::2][ok[1::2]] > 1e-2)  # the sampled one does not


def test_faults_leave_parameters_and_buffer_finite(trained, loaded):
    _, learner = loaded
    assert int(learner.iteration) == 4 and int(learner.episodes) == 32
    for name in ("agent", "estimator", "normaliser", "estimator_norm", "agent_opt", "estimator_opt"):
        for x in _leaves(getattr(learner, name)):
            if np.issubdtype(x.dtype, np.floating):
                assert np.isfinite(x).all(), name
    for x in _leaves(learner.buffer):
        if np.issubdtype(x.dtype, np.floating):
            assert np.isfinite(x).all()
    # The checkpoint holds exactly what was in device memory.
    for a, b in zip(_leaves(learner.agent), _leaves(trained.live.agent), strict=True):
        assert np.array_equal(a, b)


def test_buffer_marks_exactly_its_zeroed_rows_invalid(trained):
    buf = jax.device_get(trained.live.buffer)
    zeroed = ~np.any(buf.trajectory != 0, axis=(1, 2))
    assert np.array_equal(buf.valid, ~zeroed)
    assert (buf.phi[~buf.valid] == 0).all()
    # 16 pretraining + 32 phase-3 episodes in 64 slots (one device: one shard).
    assert buf.size.tolist() == [48] and buf.next.tolist() == [48]
    failed = int((~buf.valid[:48]).sum())
    phase3_faults = sum(int(float(r["faults"])) for r in _history(trained.run))
    assert phase3_faults <= failed <= trained.summary["faults"]
    assert buf.valid[:48].sum() > 0 and not buf.valid[48:].any()


@pytest.mark.slow  # 84-112 s on 2 cores, 50 s of it compiles no other test shares: in make test-all
def test_training_is_data_parallel_over_two_devices():
    """tests/sharded_check.py in a process with two XLA host devices: parameters replicated
    and equal on both, the buffer split between them, the checkpoint restored with the same
    shardings, and a 2-device run refused on one device with one line."""
    import subprocess
    import sys

    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    here = os.path.dirname(os.path.abspath(__file__))
    done = subprocess.run([sys.executable, os.path.join(here, "sharded_check.py")], env=env, cwd=os.path.dirname(here),
                          capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    assert done.stdout.strip().splitlines()[-1] == "sharded: ok"


# -- resume --------------------------------------------------------------------------------------
class _Clock:
    """`active`'s clock for a deterministic time limit: it stands still but for 100 s at each
    phase-3 iteration's progress update, so a run given 50 s pauses after one iteration."""

    def __init__(self):
        self.now = 0.0

    def time(self) -> float:
        return self.now

    def progress(self, *args, **kwargs) -> Progress:
        bar = Progress(*args, **kwargs)
        update = bar.update

        def advance(*a, **k):
            self.now += 100.0
            return update(*a, **k)
        bar.update = advance
        return bar


def test_resume_gives_the_uninterrupted_run(trained, tmp_path, monkeypatch):
    run = str(tmp_path / "run")
    first = active.train(run, dataclasses.replace(CONFIG, episodes=16), env=_env(), quiet=True)
    assert active._Checkpoints(run).latest() == 2 and first["status"] == "finished"
    rows = _history(run)
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    # Work after the last checkpoint that a killed run logged but did not save.
    with open(os.path.join(run, "history.csv"), "a", newline="") as f:
        csv.DictWriter(f, fieldnames=active.HISTORY_FIELDS).writerow({**rows[-1], "iteration": 3, "mae": 99.0})

    with pytest.raises(InputError, match="--resume"):
        active.train(run, CONFIG, env=_env(), quiet=True)
    with pytest.raises(InputError, match="seed"):
        active.train(run, dataclasses.replace(CONFIG, seed=1), env=_env(), resume=True, quiet=True)
    # Out of time after iteration 3, which no checkpoint interval saves (every 2nd): the pause does.
    with monkeypatch.context() as m:
        clock = _Clock()
        m.setattr(active, "time", SimpleNamespace(time=clock.time))
        m.setattr(active, "Progress", clock.progress)
        paused = active.train(run, CONFIG, env=_env(), resume=True, quiet=True, time_limit=50.0)
    assert paused["status"] == "paused" and "eval" not in paused
    assert active._Checkpoints(run).latest() == 3 and [int(r["iteration"]) for r in _history(run)] == [1, 2, 3]
    # The 16-episode run's evaluation scores it no more, and a pause does not evaluate.
    assert not any(os.path.exists(os.path.join(run, f)) for f in ("eval.json", "eval_episodes.npz"))
    summary = active.train(run, CONFIG, env=_env(), resume=True, quiet=True)

    history = _history(run)
    assert history[:2] == rows  # kept as logged (seconds too): phases 1-2 and iterations 1-2 did not run again
    assert summary["seconds"]["behaviour_cloning"] == first["seconds"]["behaviour_cloning"]
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(history) == strip(_history(trained.run))  # the bogus row 3 is gone, 3-4 as uninterrupted
    assert summary["faults"] == trained.summary["faults"] and summary["status"] == "finished"
    _, resumed = active.load(run, env=_env())
    _, uninterrupted = active.load(trained.run, env=_env())
    for part in ("agent", "estimator", "normaliser", "buffer"):
        for a, b in zip(_leaves(getattr(resumed, part)), _leaves(getattr(uninterrupted, part)), strict=True):
            assert np.array_equal(a, b), part


def test_a_time_limit_defers_the_evaluation_to_the_next_invocation(trained, tmp_path):
    # A finished run killed in its evaluation: every iteration saved, no eval.json.
    run = str(tmp_path / "run")
    shutil.copytree(trained.run, run)
    os.remove(os.path.join(run, "eval.json"))
    # Too little time left for it: paused, nothing evaluated, nothing trained.
    paused = active.train(run, CONFIG, env=_env(), resume=True, quiet=True, time_limit=1e-9)
    assert paused["status"] == "paused" and paused["episodes"] == CONFIG.episodes
    assert not os.path.exists(os.path.join(run, "eval.json")) and _history(run) == _history(trained.run)
    # The next invocation evaluates, to the uninterrupted run's numbers.
    done = active.train(run, CONFIG, env=_env(), resume=True, quiet=True)
    assert done["status"] == "finished" and done["eval"]["sampled"] == trained.summary["eval"]["sampled"]
    with open(os.path.join(run, "eval.json")) as a, open(os.path.join(trained.run, "eval.json")) as b:
        assert json.load(a) == json.load(b)


def test_a_run_directory_of_something_else_is_refused(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not an active-perception run"):
        active.train(str(tmp_path / "run"), CONFIG, env=_env(), quiet=True)
    assert os.listdir(tmp_path / "run") == ["notes.txt"]


# -- evaluation ----------------------------------------------------------------------------------
def test_evaluate_fresh_episodes_is_deterministic(trained, tmp_path):
    first = active.evaluate(trained.run, episodes=10, env=_env())
    with open(os.path.join(trained.run, "eval.json")) as f:
        assert json.load(f) == json.loads(json.dumps(first))
    assert first["checkpoint_iteration"] == 4 and first["phase3_episodes"] == 32
    for name in ("deterministic", "sampled"):
        r = first[name]
        assert math.isfinite(r["eval_mae"]) and math.isfinite(r["eval_rmse"]) and math.isfinite(r["gate_mean"])
        assert r["n"] + r["faults"] == 10 and r["n"] > 0
        assert 0 < r["eval_mae"] <= r["eval_rmse"]
    assert first["deterministic"]["eval_mae"] != first["sampled"]["eval_mae"]
    per_episode = np.load(os.path.join(trained.run, "eval_episodes.npz"))
    assert per_episode["deterministic_phi_pred"].shape == (10,)
    assert per_episode["deterministic_valid"].sum() == first["deterministic"]["n"]

    again = active.evaluate(trained.run, episodes=10, env=_env(), out=str(tmp_path / "again.json"))
    assert again == first


# -- pure pieces ---------------------------------------------------------------------------------
def test_the_flat_optimiser_takes_the_same_steps():
    """`flat_optimiser`: PPO's and the estimator's clip and Adam on one vector per network take
    the steps of the per-array optimisers (to float32 rounding), clip included, in a state of
    fewer arrays; and only a run that sets it records it (older run.json files stay valid)."""
    per_array = active.Trainer(_env(), CONFIG, jax.devices()[:1])
    flat = active.Trainer(_env(), dataclasses.replace(CONFIG, flat_optimiser=True), jax.devices()[:1])
    rng = np.random.default_rng(4)
    # The Trainer's own (jitted) initialisation; only the networks' parameters are used.
    fresh = per_array.init(jax.random.key(3))
    agent, estimator = fresh.agent, fresh.estimator
    for params, name in ((agent, "agent_optimizer"), (estimator, "estimator_optimizer")):
        leaves, tree = jax.tree.flatten(params)
        # Gradients of norm ~10 per network: above both clips (0.5 and 1), so the clip bites.
        grads = [jax.tree.unflatten(tree, [np.float32(10 / np.sqrt(x.size * len(leaves))) *
                                           rng.standard_normal(x.shape, np.float32) for x in leaves])
                 for _ in range(3)]
        results = []
        for trainer in (per_array, flat):
            optimiser = getattr(trainer, name)

            @jax.jit  # one compile: op by op, the optimisers' ~30 arrays dispatch for seconds
            def steps(p, grads):
                state = optimiser.init(p)
                for g in grads:
                    updates, state = optimiser.update(g, state, p)
                    p = optax.apply_updates(p, updates)
                return p, state

            p, state = steps(params, grads)
            results.append((p, len(jax.tree.leaves(state))))
        (a, n_per_array), (b, n_flat) = results
        for x, y, x0 in zip(jax.tree.leaves(a), jax.tree.leaves(b), jax.tree.leaves(params), strict=True):
            assert np.abs(np.asarray(x) - np.asarray(x0)).max() > 1e-5, name  # the steps moved it
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-5, atol=1e-7, err_msg=name)
        assert n_flat < n_per_array, name
    assert "flat_optimiser" not in active.config_spec(CONFIG)
    assert active.config_spec(dataclasses.replace(CONFIG, flat_optimiser=True))["flat_optimiser"] is True


def _rows(values, steps=2, dim=3):
    values = np.asarray(values, np.float32)
    return jnp.asarray(np.broadcast_to(values[:, None, None], (len(values), steps, dim)).copy())


def test_replay_add_is_a_ring_that_stores_failed_episodes_as_zeros():
    buf = replay.empty(5, 2, 3)
    buf = replay.add(buf, _rows([1, 2, 3]), jnp.array([0.1, 0.2, 0.3]), jnp.array([True, True, True]))
    assert buf.next.tolist() == [3] and buf.size.tolist() == [3]
    traj = np.array(_rows([4, 5, 6, 7]))
    traj[1] = np.nan  # a failed episode
    phi = jnp.array([0.4, np.nan, 0.6, 0.7])
    buf = replay.add(buf, jnp.asarray(traj), phi, jnp.array([True, False, True, True]))
    assert buf.next.tolist() == [2] and buf.size.tolist() == [5]
    # Slots 3, 4, 0, 1 took the new rows; slot 2 keeps the newest of the old; 1 and 2 are gone.
    np.testing.assert_array_equal(np.asarray(buf.trajectory)[:, 0, 0], [6, 7, 3, 4, 0])
    np.testing.assert_array_equal(buf.valid, [True, True, True, True, False])
    np.testing.assert_allclose(buf.phi, [0.6, 0.7, 0.3, 0.4, 0.0])
    assert np.isfinite(np.asarray(buf.trajectory)).all() and (np.asarray(buf.trajectory)[4] == 0).all()
    with pytest.raises(ValueError):
        replay.add(buf, _rows(range(6)), jnp.zeros(6), jnp.ones(6, bool))


def test_replay_sample_draws_filled_slots_and_weighs_failed_ones_zero():
    traj, phi, weight = replay.sample(replay.empty(4, 2, 3), jax.random.key(0), 16)
    assert weight.shape == (16,) and not np.asarray(weight).any()
    buf = replay.add(replay.empty(8, 2, 3), _rows([1, 2, 3]), jnp.array([0.1, 0.2, 0.3]),
                     jnp.array([True, False, True]))
    traj, phi, weight = replay.sample(buf, jax.random.key(1), 200)
    first = np.asarray(traj)[:, 0, 0]
    assert set(first.tolist()) == {0.0, 1.0, 3.0}  # only the filled slots; slot 1 failed (zeros)
    np.testing.assert_array_equal(np.asarray(weight), (first != 0).astype(np.float32))


def test_trajectory_pairs_each_record_with_the_next_action():
    obs = jax.random.normal(jax.random.key(0), (2, 4, 97))
    action = jax.random.normal(jax.random.key(1), (2, 3, 4))
    x = np.asarray(active.trajectory(obs, action))
    assert x.shape == (2, 4, 101)
    np.testing.assert_array_equal(x[..., :97], obs)
    np.testing.assert_array_equal(x[:, :3, 97:], action)
    assert (x[:, 3, 97:] == 0).all()


@pytest.fixture(scope="module")
def ppo_parts():
    net = make_ppo_networks(97, 4, preprocess_observations_fn=running_statistics.normalize)
    k_policy, k_value = jax.random.split(jax.random.key(0))
    params = ppo_losses.PPONetworkParams(policy=net.policy_network.init(k_policy),
                                         value=net.value_network.init(k_value))
    norm = running_statistics.init_state(specs.Array((97,), jnp.float32))
    return net, params, norm


def _batch(key, episodes, steps, weight):
    k_obs, k_raw, k_reward = jax.random.split(key, 3)
    return ppo.Batch(obs=0.1 * jax.random.normal(k_obs, (episodes, steps + 1, 97)),
                     raw_action=0.5 * jax.random.normal(k_raw, (episodes, steps, 4)),
                     log_prob=jnp.zeros((episodes, steps)), reward=jax.random.normal(k_reward, (episodes, steps)),
                     weight=jnp.asarray(weight, jnp.float32))


def test_ppo_advantages_and_targets_are_gae(ppo_parts):
    net, params, norm = ppo_parts
    gamma, lam, episodes, steps = 0.99, 0.95, 2, 5
    batch = _batch(jax.random.key(1), episodes, steps, [1.0, 1.0])
    adv, target = ppo.advantages(net, params, norm, batch, gamma, lam)
    values = np.asarray(net.value_network.apply(norm, params.value, batch.obs), np.float64)  # (E, T + 1)
    reward = np.asarray(batch.reward, np.float64)
    gae = np.zeros((episodes, steps))
    for e in range(episodes):
        acc = 0.0
        for t in reversed(range(steps)):
            last = t == steps - 1  # the episode terminates: no bootstrap from values[:, -1]
            delta = reward[e, t] + (0.0 if last else gamma * values[e, t + 1]) - values[e, t]
            acc = delta + (0.0 if last else gamma * lam * acc)
            gae[e, t] = acc
    returns = gae + values[:, :-1]
    assert np.abs(values).max() > 1e-3  # the values take part
    np.testing.assert_allclose(target, returns, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(adv, gae, rtol=1e-5, atol=1e-5)  # GAE's advantage, not Brax's TD form


def test_ppo_loss_ignores_what_a_zero_weight_transition_holds(ppo_parts):
    net, params, norm = ppo_parts
    n = 6
    keys = jax.random.split(jax.random.key(2), 6)
    obs = 0.1 * jax.random.normal(keys[0], (n, 97))
    raw = 0.5 * jax.random.normal(keys[1], (n, 4))
    log_prob = -jnp.abs(jax.random.normal(keys[2], (n,)))
    adv, target = jax.random.normal(keys[3], (n,)), jax.random.normal(keys[4], (n,))
    weight = jnp.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0])

    def loss_and_grad(obs, raw, log_prob, adv, target):
        fn = jax.value_and_grad(ppo.loss, has_aux=True)
        return fn(params, net, norm, obs, raw, log_prob, adv, target, weight, keys[5], 0.2, 1e-3, 0.5, "data")

    run = jax.jit(jax.vmap(loss_and_grad, axis_name="data"))  # a named axis of size 1
    args = [x[None] for x in (obs, raw, log_prob, adv, target)]

    def changed(row):
        return [x.at[0, row].set(x[0, row] + 0.7) for x in args]

    (base, _), grad = run(*args)
    (same, _), grad_same = run(*changed(5))
    (other, _), grad_other = run(*changed(0))
    np.testing.assert_allclose(same, base, rtol=1e-6)
    for a, b in zip(jax.tree.leaves(grad_same), jax.tree.leaves(grad), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)
    assert not np.allclose(other, base, rtol=1e-6)  # a weighted transition does count


def test_ppo_kl_estimate_is_finite_where_the_ratio_underflows(ppo_parts):
    """approx_kl (r - 1 - log r, averaged) from the log ratio: a transition the policy has moved
    far from (behaviour log-probability 200 above the current one) has r = exp(-200), 0 in
    float32, whose log is -inf; the estimate is then 199 for it, not inf."""
    net, params, norm = ppo_parts
    keys = jax.random.split(jax.random.key(4), 4)
    obs = 0.1 * jax.random.normal(keys[0], (2, 97))
    raw = 0.5 * jax.random.normal(keys[1], (2, 4))
    current = net.parametric_action_distribution.log_prob(net.policy_network.apply(norm, params.policy, obs), raw)
    log_prob = current + jnp.array([0.0, 200.0])  # the first at ratio 1, the second far off
    (_, metrics), grad = jax.vmap(jax.value_and_grad(ppo.loss, has_aux=True), axis_name="data",
                                  in_axes=(None, None, None, 0, 0, 0, 0, 0, 0, None, None, None, None, None))(
        params, net, norm, obs[None], raw[None], log_prob[None], jnp.ones((1, 2)), jnp.zeros((1, 2)),
        jnp.ones((1, 2)), keys[3], 0.2, 1e-3, 0.5, "data")
    assert abs(float(metrics["approx_kl"][0]) - 199.0 / 2) < 0.5, metrics["approx_kl"]
    assert all(np.isfinite(x).all() for x in jax.tree.leaves(grad))


def test_ppo_update_on_failed_episodes_only_changes_nothing(ppo_parts):
    net, params, norm = ppo_parts
    optimizer = optax.adam(1e-3)
    opt_state = optimizer.init(params)

    def update(fields):
        return ppo.update(params, opt_state, optimizer, net, norm, ppo.Batch(*fields), jax.random.key(3), epochs=1,
                          minibatch=4, gamma=0.99, lam=0.95, clip=0.2, entropy_cost=1e-3, value_cost=0.5, axis="data")

    run = jax.jit(jax.vmap(update, axis_name="data"))  # a named axis of size 1
    failed = _batch(jax.random.key(4), 2, 4, [0.0, 0.0])
    failed = dataclasses.replace(failed, obs=jnp.zeros_like(failed.obs), raw_action=jnp.zeros_like(failed.raw_action),
                                 reward=jnp.zeros_like(failed.reward))  # as rollouts zero them
    ok = _batch(jax.random.key(4), 2, 4, [1.0, 1.0])
    fields = lambda b: tuple(getattr(b, f.name)[None] for f in dataclasses.fields(b))  # noqa: E731
    same, _, _ = run(fields(failed))
    moved, _, metrics = run(fields(ok))
    for a, b in zip(_leaves(same), _leaves(params), strict=True):
        assert np.array_equal(a[0], b)
    assert any(not np.array_equal(a[0], b) for a, b in zip(_leaves(moved), _leaves(params), strict=True))
    assert all(np.isfinite(np.asarray(v)).all() for v in metrics.values())
    with pytest.raises(ValueError, match="minibatches"):
        ppo.update(params, opt_state, optimizer, net, norm, ok, jax.random.key(3), epochs=1, minibatch=3,
                   gamma=0.99, lam=0.95, clip=0.2, entropy_cost=1e-3, value_cost=0.5, axis="data")


def test_active_config_validates_and_derives():
    with pytest.raises(InputError, match="multiple"):
        active.ActiveConfig(envs=10)  # episodes_per_update 32
    with pytest.raises(InputError, match="buffer"):
        active.ActiveConfig(envs=8, episodes_per_update=4, buffer=4)
    with pytest.raises(InputError, match="minibatch"):
        active.ActiveConfig(minibatch=0)
    with pytest.raises(InputError, match="unknown scene 'fast'"):
        active.ActiveConfig(scene="fast")
    with pytest.raises(InputError, match="bc_std"):
        active.ActiveConfig(bc_std=0.0)
    # The default scene stays out of run.json (runs made before named scenes still resume);
    # another one is part of what a resumed run must agree on.
    assert "scene" not in active.config_spec(active.ActiveConfig())
    assert active.config_spec(active.ActiveConfig(scene="implicit_2ms"))["scene"] == "implicit_2ms"
    cfg = active.ActiveConfig(envs=8, episodes=30, episodes_per_update=4, buffer=64, estimator_batch=16,
                              estimator_replay=3, checkpoint_every=20)
    assert cfg.iterations == 4  # 30 episodes rounded up to whole iterations of 8
    assert cfg.updates_per_iteration == 2
    assert cfg.estimator_steps == 2  # ceil(8 * 3 / 16)
    assert cfg.checkpoint_iterations == 3  # ceil(20 / 8)


def test_moving_average_is_a_trailing_mean():
    x = np.random.default_rng(0).normal(size=10)
    direct = [np.mean(x[max(0, i - 2):i + 1]) for i in range(10)]
    np.testing.assert_allclose(active.moving_average(x, 3), direct, rtol=1e-12)
    np.testing.assert_allclose(active.moving_average(x, 50), np.cumsum(x) / np.arange(1, 11), rtol=1e-12)


# -- command lines -------------------------------------------------------------------------------
def test_train_cli_refuses_bad_active_settings(tmp_path, capsys):
    train_cli = _cli("train")
    out = tmp_path / "run"
    assert train_cli.main(["--envs", "10", "--out", str(out)]) == 2  # not a multiple of 32 per update
    lines = _stderr_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("error:") and "--envs 10" in lines[0]
    assert train_cli.main(["--impl", "native", "--out", str(out)]) == 2
    lines = _stderr_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("error:") and "native" in lines[0]
    assert train_cli.main(["--bc-std", "0", "--out", str(out)]) == 2
    lines = _stderr_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("error:") and "--bc-std" in lines[0]
    assert not out.exists()
    # --bc-std reaches the config (and so run.json, which a resumed run must match); unset, the default
    args = train_cli.parser().parse_args(["--bc-std", "0.05"])
    assert train_cli._active_config(args, 64).bc_std == 0.05
    assert train_cli._active_config(train_cli.parser().parse_args([]), 64).bc_std == active.ActiveConfig().bc_std
    # --flat-optimiser likewise
    assert train_cli._active_config(train_cli.parser().parse_args(["--flat-optimiser"]), 64).flat_optimiser is True
    assert train_cli._active_config(train_cli.parser().parse_args([]), 64).flat_optimiser is False
    # The training step compiles during phases 1-2 unless --no-compile-ahead (`test_resume...`:
    # a resumed run's step, compiled after the restore, gives the numbers of `trained`'s, compiled ahead)
    assert train_cli.parser().parse_args([]).compile_ahead is True
    assert train_cli.parser().parse_args(["--no-compile-ahead"]).compile_ahead is False


def test_eval_cli_refuses_bad_input(trained, tmp_path, capsys):
    eval_cli = _cli("eval")
    assert eval_cli.main([trained.run, "--data", "x"]) == 2
    lines = _stderr_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("error:") and "--data" in lines[0]
    assert eval_cli.main([str(tmp_path / "nothing")]) == 2
    lines = _stderr_lines(capsys.readouterr().err)
    assert len(lines) == 1 and lines[0].startswith("error:")
    assert eval_cli.main([trained.run, "--episodes", "4", "--video", "5"]) == 2  # more videos than episodes
    lines = _stderr_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "--video 5" in lines[0]


def test_eval_video_without_imageio_stops_before_simulating(trained, capsys):
    try:
        import imageio  # noqa: F401
        pytest.skip("imageio is installed here")
    except ImportError:
        pass
    before = os.path.getmtime(os.path.join(trained.run, "eval.json"))
    assert _cli("eval").main([trained.run, "--video", "2"]) == 2
    lines = _stderr_lines(capsys.readouterr().err)
    assert len(lines) == 1 and "imageio" in lines[0]
    assert os.path.getmtime(os.path.join(trained.run, "eval.json")) == before  # nothing was evaluated


# -- the real environment ------------------------------------------------------------------------
@pytest.mark.slow
def test_the_cloned_policy_probes_like_mode_2_in_the_c_engine(native, native_episodes):
    """Phase 1 on real physics without an MJX compile: the policy cloned from three noisy
    demonstrations of the Mode-2 expert in the C engine (E = 1e4, 1e5, 1e6), run closed loop in
    the C engine at an E it never saw, grasps the cable and drags it as the script does.
    (Cloned from the open-loop script instead, the TCP ended 0.39 m off the path.) ~2.5 min."""
    from mjx_dlo.env import ActiveProbe

    config = active.ActiveConfig(envs=32, buffer=64)
    trainer = active.Trainer(ActiveProbe(impl="jax"), config, jax.devices()[:1])
    learner = trainer.init(jax.random.key(0))
    demos = [active.native_rollout(trainer, None, e, sim=native, key=jax.random.key(i), expert_noise=config.bc_noise)
             for i, e in enumerate((1e4, 1e5, 1e6))]
    learner, loss = trainer.clone(learner, np.stack([d["obs"] for d in demos]), np.stack([d["label"] for d in demos]))
    ep = active.native_rollout(trainer, learner, 3e5, sim=native)
    script = native_episodes(2, 3e5)
    tcp, tcp_script = ep["obs"][:, 14:17], script["state"][:, 14:17]
    assert np.abs(tcp - tcp_script).max() < 0.04  # never far from the scripted path (open loop: 0.39 m)
    assert np.abs(tcp[-1] - tcp_script[-1]).max() < 0.005  # and where the script ends
    mid = ep["nodes"][:, 12]
    assert np.linalg.norm(mid[-1, :2] - mid[0, :2]) > 0.12  # the midpoint was dragged ~0.15 m
    assert ep["opening"][-1] < 0.3  # the fingers closed on the cable and held it
    gap = np.linalg.norm((ep["obs"][:, 22:] - script["features"]).reshape(len(tcp), 25, 3), axis=-1)
    assert gap.mean() < 0.005  # the cable deformed as under the script (mean node distance < 5 mm)


@pytest.mark.slow
def test_real_environment_trains_on_cpu(tmp_path):
    from conftest import SHORT_PROBE
    from mjx_dlo.env import ActiveProbe

    env = ActiveProbe(impl="jax", probe=SHORT_PROBE)
    cfg = active.ActiveConfig(envs=2, episodes=4, bc_episodes=2, bc_steps=20, pretrain_episodes=2, pretrain_steps=5,
                              buffer=8, estimator_batch=2, estimator_replay=1, episodes_per_update=2, minibatch=8,
                              checkpoint_every=2)
    t0 = time.time()
    # 4 evaluation episodes per policy, not 100: at 2 envs the default is 100 rollouts on this CPU
    summary = active.train(str(tmp_path / "run"), cfg, env=env, quiet=True, devices=jax.devices()[:1],
                           eval_episodes=4)
    rows = _history(tmp_path / "run")
    assert [int(r["iteration"]) for r in rows] == [1, 2]
    assert np.isfinite([[float(r[k]) for k in METRICS] for r in rows]).all()
    assert summary["faults"] == 0 and math.isfinite(summary["moving_mae"])
    assert all(float(r["gate"]) > 0 for r in rows), rows  # the cloned script grasps and drags the cable
    print(f"real environment: {time.time() - t0:.0f} s")


def test_a_prepared_run_is_the_run_it_stands_in_for(trained, tmp_path):
    """`prepare` (the preset's, beside its CNNs) builds the trainers and the learner and compiles
    phase 3's step and the side batch's rollout on host threads: `train` then runs phases 1-3 and
    the evaluation on those executables (the side batch's jitted rollout is never compiled) and
    gets the numbers of a run that built everything itself."""
    prepared = active.prepare(CONFIG, env=_env())
    run = str(tmp_path / "run")
    summary = active.train(run, CONFIG, quiet=True, prepared=prepared)
    assert prepared.side.collect._cache_size() == 0 and prepared.trainer.iteration._cache_size() == 0
    rows, expected = _history(run), _history(trained.run)
    assert [[r[k] for k in METRICS] for r in rows] == [[r[k] for k in METRICS] for r in expected]
    assert summary["eval"]["deterministic"] == trained.summary["eval"]["deterministic"]
    assert summary["eval"]["sampled"] == trained.summary["eval"]["sampled"]
    assert {"setup", "compile_iteration", "compile_rollout"} <= set(summary["seconds"])
    with pytest.raises(ValueError, match="another config"):
        active.train(str(tmp_path / "other"), dataclasses.replace(CONFIG, seed=1), quiet=True, prepared=prepared)
