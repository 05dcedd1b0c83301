"""Dataset generation, resume, faults, loading and the 80/10/10 split."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from conftest import synthetic_rollout

from mjx_dlo import cli, data
from mjx_dlo.config import DEFAULT_SCENE, E_MAX, E_MIN, phi_from_stiffness
from mjx_dlo.errors import DataError

def _arrays(path, n=None):
    ds = data.load(path, n)
    return {k: getattr(ds, k) for k in data.ARRAYS}


def test_stiffness_is_log_uniform_and_per_episode():
    ids = np.arange(4000)
    e = data.stiffness_of(3, ids)
    assert (e >= E_MIN).all() and (e <= E_MAX).all()
    phi = phi_from_stiffness(e)
    # Uniform phi: each decile holds ~10% (binomial sd 0.5% at n = 4000).
    counts = np.histogram(phi, bins=10, range=(0, 1))[0] / len(phi)
    assert np.abs(counts - 0.1).max() < 0.02
    np.testing.assert_array_equal(data.stiffness_of(3, ids[1234:1240]), e[1234:1240])
    assert not np.allclose(data.stiffness_of(4, ids[:10]), e[:10])


def test_same_data_for_any_batch_size_and_after_a_kill(tmp_path):
    gen = data.Generation(mode=3, seed=7, impl="jax")
    data.generate(str(tmp_path / "a"), gen, 50, envs=16, quiet=True, rollout=synthetic_rollout(3))
    data.generate(str(tmp_path / "b"), gen, 50, envs=7, quiet=True, rollout=synthetic_rollout(3))

    calls = {"n": 0}

    def dies_after_two(stiffness):
        calls["n"] += 1
        if calls["n"] > 2:
            raise KeyboardInterrupt  # as a kill between two shards
        return synthetic_rollout(3)(stiffness)

    with pytest.raises(KeyboardInterrupt):
        data.generate(str(tmp_path / "c"), gen, 50, envs=9, quiet=True, rollout=dies_after_two)
    with pytest.raises(DataError, match="incomplete"):
        data.load(str(tmp_path / "c"))
    assert len(os.listdir(tmp_path / "c")) == 3  # meta.json and two whole shards, no temporary file
    data.generate(str(tmp_path / "c"), gen, 50, envs=9, quiet=True, rollout=synthetic_rollout(3))
    a = _arrays(tmp_path / "a")
    for other in ("b", "c"):
        for k, v in _arrays(tmp_path / other).items():
            np.testing.assert_array_equal(v, a[k], err_msg=f"{other}: {k}")
    assert len(a["episode"]) == 50 and (a["episode"] == np.arange(50)).all()
    np.testing.assert_allclose(a["phi"], phi_from_stiffness(a["stiffness"]))


def test_simulation_time_is_the_sum_of_the_batches(tmp_path, monkeypatch):
    """meta.json's simulation_seconds is every batch's rollout time summed (also over a resume),
    each shard keeping its own."""
    clock = {"t": 0.0}
    monkeypatch.setattr(data.time, "perf_counter", lambda: clock["t"])
    rollout = synthetic_rollout(3)

    def takes(seconds):
        def run(stiffness):
            clock["t"] += seconds
            return rollout(stiffness)
        return run

    gen = data.Generation(mode=3, seed=7, impl="jax")
    out = str(tmp_path / "d")
    data.generate(out, gen, 10, envs=10, quiet=True, rollout=takes(3.0))  # one batch
    assert json.load(open(os.path.join(out, "meta.json")))["simulation_seconds"] == pytest.approx(3.0)
    meta = data.generate(out, gen, 30, envs=10, quiet=True, rollout=takes(5.0))  # two more
    assert meta["simulation_seconds"] == pytest.approx(13.0)
    assert meta["episodes_per_s"] == pytest.approx(30 / 13.0)
    shards = sorted(f for f in os.listdir(out) if f.startswith("shard-"))
    assert [float(np.load(os.path.join(out, f))["seconds"]) for f in shards] == [3.0, 5.0, 5.0]


def test_faulty_episodes_are_recorded_and_skipped(tmp_path):
    broken = {lambda e: e < 2e4: "nan", lambda e: e > 5e5: "slip"}
    meta = data.generate(str(tmp_path / "d"), data.Generation(mode=2, impl="jax"), 40, envs=16, quiet=True,
                         rollout=synthetic_rollout(2, broken))
    ds = data.load(str(tmp_path / "d"))
    assert len(ds) == 40 and np.isfinite(ds.features).all()
    assert ((ds.stiffness >= 2e4) & (ds.stiffness <= 5e5)).all()
    expected = data.stiffness_of(0, np.arange(meta["attempted"]))
    assert meta["rejected_by_reason"] == {"non-finite": int((expected < 2e4).sum()),
                                          "grasp slipped": int((expected > 5e5).sum())}
    assert meta["rejected"] == len(meta["rejected_ids"]) == meta["attempted"] - 40
    assert not set(meta["rejected_ids"]) & set(ds.episode.tolist())
    with open(tmp_path / "d" / "meta.json") as f:
        on_disk = json.load(f)
    assert on_disk["fault_policy"].startswith("record and skip") and on_disk["complete"]
    assert on_disk["identity"]["physics"]["cable"]["segments"] == 48
    # Scene.solver and Scene.jacobian came later: at their defaults (what every earlier dataset
    # used) they are left out of the identity, so datasets made before them still extend.
    for name, default in (("solver", "newton"), ("jacobian", "auto")):
        assert name not in on_disk["identity"]["physics"]["scene"]
        assert data.physics_constants()["scene"][name] == default


def test_a_simulation_that_only_fails_stops_with_an_error(tmp_path):
    with pytest.raises(DataError, match="not producing valid episodes"):
        data.generate(str(tmp_path / "e"), data.Generation(mode=2, impl="jax"), 40, envs=16, quiet=True,
                      rollout=synthetic_rollout(2, {lambda e: True: "nan"}))


def test_another_config_is_refused_and_overwrite_starts_over(tmp_path, synthetic_data):
    out = str(tmp_path / "f")
    data.generate(out, data.Generation(mode=1, impl="jax"), 12, envs=12, quiet=True, rollout=synthetic_rollout(1))
    with pytest.raises(DataError, match=r"another config \(generation.seed: 0 -> 1\)"):
        data.generate(out, data.Generation(mode=1, seed=1, impl="jax"), 12, quiet=True, rollout=synthetic_rollout(1))
    data.generate(out, data.Generation(mode=1, seed=1, impl="jax"), 12, envs=12, overwrite=True, quiet=True,
                  rollout=synthetic_rollout(1))
    assert data.load(out).meta["seed"] == 1
    # Asking for fewer episodes reuses the dataset, whole.
    assert data.generate(out, data.Generation(mode=1, seed=1, impl="jax"), 5, quiet=True)["episodes"] == 12
    (tmp_path / "g").mkdir()
    (tmp_path / "g" / "notes.txt").write_text("mine")
    with pytest.raises(DataError, match="holds no dataset"):
        data.generate(str(tmp_path / "g"), data.Generation(mode=1, impl="jax"), 5, quiet=True)


def test_malformed_data_is_refused(tmp_path, synthetic_data):
    import shutil

    with pytest.raises(DataError, match="not a directory"):
        data.load(str(tmp_path / "missing"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no meta.json"):
        data.load(str(tmp_path / "empty"))

    def corrupted(name, change):
        target = tmp_path / name
        shutil.copytree(synthetic_data[2], target)
        shard = sorted(target.glob("shard-*.npz"))[0]
        with np.load(shard) as z:
            arrays = {k: z[k] for k in z.files}
        change(arrays)
        np.savez(shard, **arrays)
        return str(target)

    def nan(a):
        a["features"][0, 5, 3] = np.nan

    def shape(a):
        a["features"] = a["features"][:, :80]

    def phi(a):
        a["phi"] = a["phi"] + 0.1

    with pytest.raises(DataError, match="NaN"):
        data.load(corrupted("nan", nan))
    with pytest.raises(DataError, match="features has shape"):
        data.load(corrupted("shape", shape))
    with pytest.raises(DataError, match="eq. 1"):
        data.load(corrupted("phi", phi))
    truncated = tmp_path / "truncated"
    shutil.copytree(synthetic_data[2], truncated)
    shard = sorted(truncated.glob("shard-*.npz"))[-1]
    shard.write_bytes(shard.read_bytes()[:1000])
    with pytest.raises(DataError, match="not a readable shard"):
        data.load(str(truncated))


def test_split_is_seeded_disjoint_and_80_10_10():
    parts = data.split(1000, seed=5)
    assert [len(parts[k]) for k in ("train", "val", "test")] == [800, 100, 100]
    assert sorted(np.concatenate(list(parts.values())).tolist()) == list(range(1000))
    again = data.split(1000, seed=5)
    assert all((again[k] == parts[k]).all() for k in parts)
    assert not (data.split(1000, seed=6)["test"] == parts["test"]).all()
    with pytest.raises(DataError, match="too few episodes"):
        data.split(9)


@pytest.mark.parametrize("args, problem", [
    (["--mode", "5", "--episodes", "3"], "unknown mode"),
    (["--mode", "2", "--episodes", "0"], "positive int"),
    (["--mode", "2", "--episodes", "3", "--envs", "-1"], "positive int"),
    (["--mode", "2", "--episodes", "3", "--impl", "cuda"], "invalid choice"),
    (["--mode", "2", "--episodes", "3", "--impl", "native", "--scene", "implicit_2ms_warp_fused_tol1e-4"],
     "for MuJoCo Warp only"),
])
def test_generate_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, problem):
    out = tmp_path / "ds"
    assert cli.main(["generate", *args, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0]
    assert not out.exists()


def test_generate_refuses_an_existing_dataset_of_another_mode(tmp_path, capsys, synthetic_data):
    assert cli.main(["generate", "--mode", "3", "--episodes", "3", "--impl", "jax", "--quiet",
                     "--out", synthetic_data[1]]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "generation.mode: 1 -> 3" in err[0] and "--overwrite" in err[0]


def test_generate_command_with_the_c_engine(tmp_path, capsys, native, native_episodes):
    """A real 8 s episode of Mode 3 through the command line, in C MuJoCo (the session's
    compiled simulator), equal to the same episode run directly."""
    data._SIMULATORS[("native", DEFAULT_SCENE)] = native
    out = tmp_path / "real"
    stiffness = float(data.stiffness_of(11, [0])[0])
    assert cli.main(["generate", "--mode", "3", "--episodes", "1", "--envs", "1", "--impl", "native", "--seed", "11",
                     "--out", str(out)]) == 0
    captured = capsys.readouterr()
    summary = json.loads(captured.out.strip().splitlines()[-1])
    assert summary["episodes"] == 1 and summary["rejected"] == 0 and summary["impl"] == "native"
    assert "episodes/s" in captured.err  # the progress bar
    ds = data.load(str(out))
    assert ds.features.shape == (1, 81, 75) and ds.state.shape == (1, 81, 22) and ds.action.shape == (1, 81, 4)
    assert ds.stiffness[0] == stiffness
    np.testing.assert_allclose(ds.features[0], native_episodes(3, stiffness)["features"], atol=1e-6)
    assert np.abs(ds.features[:, 0]).max() == 0.0  # displacements from t = 0
    assert np.abs(ds.features[:, -1]).max() > 0.05  # the 15 cm drag moves the cable by centimetres
    meta = ds.meta
    assert meta["environment"]["mujoco"] == "3.17.0" and meta["identity"]["generation"]["mode"] == 3
    assert meta["identity"]["physics"]["scene"]["timestep"] == 1e-3 and len(meta["time"]) == 81


def test_a_named_scene_is_part_of_the_identity(tmp_path):
    """`--scene`: the default's identity is the one datasets had before named scenes (they still
    extend); another scene is another dataset, its physics recorded; an unknown one is refused."""
    default = data.identity(data.Generation(mode=1, impl="jax"))
    assert "scene" not in default["generation"]
    assert default == data.identity(data.Generation(mode=1, impl="jax", scene=DEFAULT_SCENE))
    fast = data.identity(data.Generation(mode=1, impl="jax", scene="implicit_2ms"))
    assert fast["generation"]["scene"] == "implicit_2ms"
    scene = fast["physics"]["scene"]
    assert (scene["timestep"], scene["bending_integration"], scene["substeps"]) == (0.002, "implicit", 50)
    assert scene["finger_solref"] == [0.008, 1.0] and default["physics"]["scene"]["timestep"] == 0.001
    out = str(tmp_path / "d")
    data.generate(out, data.Generation(mode=1, impl="jax"), 12, envs=12, quiet=True, rollout=synthetic_rollout(1))
    with pytest.raises(DataError, match=r"another config \(generation.scene: .*implicit_2ms"):
        data.generate(out, data.Generation(mode=1, impl="jax", scene="implicit_2ms"), 12, quiet=True,
                      rollout=synthetic_rollout(1))
    with pytest.raises(DataError, match="unknown scene 'fast'"):
        data.Generation(mode=1, impl="jax", scene="fast")
    assert cli.main(["generate", "--mode", "1", "--episodes", "1", "--scene", "fast", "--out", str(tmp_path / "x")]) == 2
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_an_implicit_2ms_episode_follows_the_explicit_one(tmp_path, native_episodes):
    """One Mode 2 episode generated in the implicit 2 ms scene (C engine), against the same
    stiffness's explicit 1 ms episode: half the steps, the same 81 records, the tracked nodes
    within a few millimetres (the README's accuracy tables: both within 1 mm of a 0.25 ms
    reference in MuJoCo Warp, 2 mm in C with the default contacts)."""
    out = str(tmp_path / "fast")
    data.generate(out, data.Generation(mode=2, impl="native", seed=3, scene="implicit_2ms"), 1, envs=1, quiet=True)
    ds = data.load(out)
    assert ds.meta["identity"]["physics"]["scene"]["substeps"] == 50
    explicit = native_episodes(2, float(ds.stiffness[0]))["features"]
    assert ds.features.shape == (1, 81, 75) and np.isfinite(ds.features).all()
    gap = np.abs(ds.features[0] - explicit).max()
    assert 1e-6 < gap < 5e-3, gap


def _together(modes, broken=None):
    """A stand-in for `simulator_rollouts`: each mode's synthetic rollout on its own stiffnesses
    (`broken`, {mode: faults}, as `synthetic_rollout`'s), counting its calls and batch sizes."""
    runs = {m: synthetic_rollout(m, (broken or {}).get(m)) for m in modes}
    calls = []

    def run(stiffness):
        calls.append([len(s) for s in stiffness])
        return [runs[m](s) for m, s in zip(modes, stiffness, strict=True)]

    run.calls = calls
    return run


def test_datasets_generated_together_are_the_ones_generated_alone(tmp_path, monkeypatch):
    """Three modes in one batch give each mode the dataset `generate` gives it alone, faults
    and all; a mode that needs another batch (here Mode 2, whose stiff episodes are rejected)
    takes the others along at the batch size, and they keep nothing more. The batch's time is
    split among the datasets it was for; a kill between batches loses nothing."""
    modes = (1, 2, 3)
    broken = {2: {lambda e: e > 3e5: "nan"}}
    gens = [data.Generation(mode=m, seed=5, impl="jax") for m in modes]
    for m, gen in zip(modes, gens):
        data.generate(str(tmp_path / f"alone{m}"), gen, 20, envs=8, quiet=True,
                      rollout=synthetic_rollout(m, broken.get(m)))
    run = _together(modes, broken)
    clock = {"t": 0.0}
    monkeypatch.setattr(data.time, "perf_counter", lambda: clock["t"])

    kill = {"at": 2}

    def timed(stiffness):
        if len(run.calls) == kill.get("at"):
            kill.clear()
            raise KeyboardInterrupt  # a kill before the third batch
        clock["t"] += 6.0
        return run(stiffness)

    jobs = [(str(tmp_path / f"together{m}"), gen) for m, gen in zip(modes, gens)]
    with pytest.raises(KeyboardInterrupt):
        data.generate_together(jobs, 20, envs=8, quiet=True, rollout=timed)
    metas = data.generate_together(jobs, 20, envs=8, quiet=True, rollout=timed)
    assert all(sizes == [8, 8, 8] for sizes in run.calls)
    for m, meta in zip(modes, metas):
        alone = _arrays(tmp_path / f"alone{m}")
        for k, v in _arrays(tmp_path / f"together{m}").items():
            np.testing.assert_array_equal(v, alone[k], err_msg=f"mode {m}: {k}")
        with open(tmp_path / f"alone{m}" / "meta.json") as f:
            own = json.load(f)
        assert (meta["attempted"], meta["rejected"], meta["rejected_ids"]) == (
            own["attempted"], own["rejected"], own["rejected_ids"])
        shards = sorted(f for f in os.listdir(tmp_path / f"together{m}") if f.startswith("shard-"))
        assert len(shards) == own["attempted"] // 8 + (own["attempted"] % 8 > 0)
    assert metas[1]["rejected"] > 0 and metas[0]["rejected"] == metas[2]["rejected"] == 0
    assert len(run.calls) > 3  # Mode 2 ran on alone
    # 6 s a batch: the first three split three ways, the rest are Mode 2's alone.
    assert metas[0]["simulation_seconds"] == pytest.approx(3 * 2.0)
    assert metas[1]["simulation_seconds"] == pytest.approx(3 * 2.0 + 6.0 * (len(run.calls) - 3))
    again = data.generate_together(jobs, 20, envs=8, quiet=True, rollout=None)  # complete: no simulator
    assert [a["episodes"] for a in again] == [20, 20, 20]


def test_datasets_generated_together_share_one_mjx_simulator(tmp_path):
    jax_gen, warp_gen = data.Generation(mode=1, impl="jax"), data.Generation(mode=2, impl="warp")
    with pytest.raises(DataError, match="share one impl and scene"):
        data.generate_together([(str(tmp_path / "a"), jax_gen), (str(tmp_path / "b"), warp_gen)], 4, envs=4)
    native = data.Generation(mode=1, impl="native")
    with pytest.raises(DataError, match="not native"):
        data.generate_together([(str(tmp_path / "a"), native)], 4, envs=4)
    with pytest.raises(DataError, match="appear once"):
        data.generate_together([(str(tmp_path / "a"), jax_gen)] * 2, 4, envs=4)


def test_the_modes_batch_is_each_modes_plan_in_order(monkeypatch):
    """`simulator_rollouts` runs the modes' plans in one per-episode-plan rollout of
    len(modes) x envs and hands each mode back its own rows: a stand-in simulator whose
    features carry the stiffness and the plan shows which episode ran which plan; the first
    batch alone hands on `started`."""
    from mjx_dlo import probes

    class Recorder:
        def rollout(self, stiffness, actions, q0, tcp0, pinned, started=None):
            self.batch = len(stiffness)
            if started is not None:
                started()
            assert actions.ndim == 3 and q0.shape == (len(stiffness), 7)
            features = np.broadcast_to((stiffness + actions.sum((1, 2)) + 10 * pinned)[:, None, None],
                                       (len(stiffness), actions.shape[1], 75))
            return {"features": features, "state": np.zeros((len(stiffness), actions.shape[1], 22)),
                    "action": actions, "nodes0": np.broadcast_to(tcp0[:, None], (len(stiffness), 25, 3))}

    sim = Recorder()
    monkeypatch.setattr(data, "_mjx", lambda impl, envs, scene: sim)
    modes = (3, 1, 2)
    calls = []
    run = data.simulator_rollouts(list(modes), "jax", 4, DEFAULT_SCENE, started=lambda: calls.append(1))
    stiffness = [np.full(4, 1e4 * (i + 1)) for i in range(3)]
    out = run(stiffness)
    assert sim.batch == 12 and len(out) == 3 and calls == [1]
    run(stiffness)
    assert calls == [1]
    for m, s, got in zip(modes, stiffness, out):
        plan = probes.plan(m)
        want = s + plan["actions"].sum() + 10 * plan["pinned"]
        np.testing.assert_allclose(got["features"][:, 0, 0], want, rtol=1e-6)
        np.testing.assert_array_equal(got["action"], np.broadcast_to(plan["actions"], (4, *plan["actions"].shape)))
        np.testing.assert_array_equal(got["nodes0"][:, 0], np.broadcast_to(plan["tcp0"], (4, 3)))
    with pytest.raises(ValueError, match="3 batches of 4"):
        run([np.ones(4)] * 2)
