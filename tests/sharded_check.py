"""Data parallelism of the active-perception step on two XLA host devices, run as a script
by tests/test_active.py (XLA_FLAGS=--xla_force_host_platform_device_count=2 must be set before
JAX starts). Prints 'sharded: ok' last when every check holds."""

from __future__ import annotations

import os
import sys
import tempfile

import jax
import numpy as np
from jax.sharding import PartitionSpec as P

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from surrogate import SurrogateProbe  # noqa: E402

from mjx_dlo import active  # noqa: E402
from mjx_dlo.errors import InputError  # noqa: E402

CONFIG = active.ActiveConfig(envs=8, episodes=16, bc_episodes=8, bc_steps=50, pretrain_episodes=16,
                             pretrain_steps=20, buffer=64, estimator_batch=16, estimator_replay=2,
                             episodes_per_update=4, minibatch=16, checkpoint_every=16, seed=0)


def main() -> None:
    assert len(jax.devices()) == 2, f"needs 2 devices, has {jax.devices()}"
    env = SurrogateProbe(nan_above=0.85)
    with tempfile.TemporaryDirectory() as tmp:
        run = os.path.join(tmp, "run")
        saved = {}
        save = active._Checkpoints.save

        def spy(self, step, learner, extra):
            save(self, step, learner, extra)
            saved["last"] = learner

        active._Checkpoints.save = spy
        summary = active.train(run, CONFIG, env=env, quiet=True, eval_episodes=8)
        active._Checkpoints.save = save
        assert summary["status"] == "finished" and summary["iterations"] == 2, summary
        assert np.isfinite([summary["moving_mae"], summary["eval"]["deterministic"]["eval_mae"]]).all()
        live = saved["last"]
        for x in jax.tree.leaves(live.agent) + jax.tree.leaves(live.estimator) + [live.normaliser.mean]:
            shards = [np.asarray(s.data) for s in x.addressable_shards]
            assert len(shards) == 2 and {s.device for s in x.addressable_shards} == set(jax.devices())
            assert np.array_equal(shards[0], shards[1]), "a parameter differs between the devices"
        _, restored = active.load(run, env=env)
        for buffer in (live.buffer, restored.buffer):
            traj = buffer.trajectory
            assert traj.sharding.spec == P(active.AXIS)
            shards = sorted(traj.addressable_shards, key=lambda s: s.device.id)
            assert [s.data.shape for s in shards] == [(32, 9, 101)] * 2
            assert not np.array_equal(np.asarray(shards[0].data), np.asarray(shards[1].data))
            # 16 pretraining + 16 phase-3 episodes, half on each device's shard.
            assert np.asarray(buffer.size).tolist() == [16, 16]
        for a, b in zip(jax.tree.leaves(live.agent), jax.tree.leaves(restored.agent), strict=True):
            assert np.array_equal(np.asarray(a), np.asarray(b))
        # A run prepared ahead (the preset's) on the same two devices: the same numbers.
        prepared = active.prepare(CONFIG, env=env, eval_episodes=8)
        again = active.train(os.path.join(tmp, "prepared"), CONFIG, quiet=True, eval_episodes=8, prepared=prepared)
        assert prepared.side.collect._cache_size() == 0
        assert again["moving_mae"] == summary["moving_mae"], (again["moving_mae"], summary["moving_mae"])
        for name in ("deterministic", "sampled"):
            assert again["eval"][name] == summary["eval"][name], (name, again["eval"][name], summary["eval"][name])
        try:
            active.load(run, env=env, devices=jax.devices()[:1])
            raise AssertionError("a 2-device run loaded on 1 device")
        except InputError as e:
            assert "2 devices" in str(e)
        try:
            active.Trainer(env, active.ActiveConfig(envs=3, episodes_per_update=1, buffer=4), jax.devices())
            raise AssertionError("3 envs accepted on 2 devices")
        except InputError as e:
            assert "devices" in str(e)
    print("sharded: ok")


if __name__ == "__main__":
    main()
