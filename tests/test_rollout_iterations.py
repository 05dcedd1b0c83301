"""benchmarks/rollout_iterations.py: its summary of a batch's solver iterations on hand-made
counts, its one-line errors, and (slow) `Simulator.step_recorded`, which it reads them with."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import benchmark_script


def test_summary_follows_the_batch_slowest_world():
    ri = benchmark_script("rollout_iterations")
    its = np.ones((3, 20, 5), np.int16)  # 3 worlds, 2 simulated seconds at 10 Hz, 5 physics steps each
    its[2, 12, 1] = 8  # one world at the limit once, in the second second
    its[0, 3, :] = 3
    r = ri.summarise(its, limit=8, control_hz=10.0)
    assert r["world_mean"] == pytest.approx((300 - 1 + 8 - 5 + 15) / 300)
    batch = np.ones((20, 5))
    batch[12, 1], batch[3, :] = 8, 3
    assert r["batch_max_mean"] == pytest.approx(batch.mean())
    assert r["batch_max_by_second"] == pytest.approx([batch[:10].mean(), batch[10:].mean()])
    assert r["world_steps_at_limit"] == pytest.approx(1 / 300)
    assert r["batch_steps_at_limit"] == pytest.approx(1 / 100)
    assert "| policy | 1.06 | 1.17 | 1.11 | 0.33 % | 1.0 % | 1.20 / 1.14 |" in ri.table({"policy": r}, 3, "s", "warp", 8)


def test_refuses_bad_input_in_one_line(tmp_path, capsys):
    ri = benchmark_script("rollout_iterations")
    assert ri.main([]) == 2
    assert ri.main([str(tmp_path / "out"), "--envs", "0"]) == 2
    assert ri.main([str(tmp_path / "out"), "--actors", "mode1,mode9"]) == 2
    assert ri.main([str(tmp_path / "out"), "--bc-std", "0"]) == 2
    assert ri._actors("clone,mode1") == ["clone", "mode1"]
    (tmp_path / "file").write_text("")
    assert ri.main([str(tmp_path / "file" / "out")]) == 2  # a directory under a file
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(line.startswith("error: ") for line in err)
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_step_recorded_is_step_with_a_record_per_physics_step(tmp_path):
    """The recorded step steps as `step` does, and the script's whole path runs."""
    import jax
    import jax.numpy as jnp

    from mjx_dlo import probes
    from mjx_dlo.config import SCENES
    from mjx_dlo.sim import Simulator

    scene = SCENES["implicit_2ms"]
    sim = Simulator(impl="warp", scene=scene, nworld=2)
    plan = probes.plan(1, scene=scene)
    state = sim.batched["init"](jnp.asarray([1e4, 1e6], jnp.float32), plan["q0"], plan["tcp0"], plan["pinned"])
    action = jnp.broadcast_to(jnp.asarray(plan["actions"][0]), (2, 4))
    plain = sim.batched["step"](state, action)
    recorded, its = jax.jit(jax.vmap(lambda s, a: sim.step_recorded(s, a, lambda d: d._impl.solver_niter)))(state, action)
    # the same physics; only XLA's fusion of the two programs differs (float32 rounding)
    np.testing.assert_allclose(np.asarray(recorded.data.qpos), np.asarray(plain.data.qpos), rtol=0, atol=1e-6)
    assert its.shape == (2, scene.substeps) and int(its.min()) >= 1

    ri = benchmark_script("rollout_iterations")
    assert ri.main([str(tmp_path), "--envs", "2", "--seconds", "0.1", "--actors", "mode1,policy"]) == 0
    with np.load(tmp_path / "iterations.npz") as z:
        assert z["mode1"].shape == z["policy"].shape == (2, 1, scene.substeps)
