"""MJX's constraint solver on the state where 3.17's stalled, against MuJoCo's C engine.

tests/data/mjx_stall_state.npz is the input of one physics step as the fingers close on the rod
(E = 1e6): from it MJX 3.17's own solver (vmapped, a batch of one) returned qvel of 106 m/s,
MuJoCo's C engine 0.25 m/s (mjx_dlo._mjx_fix says why).
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjx_dlo import _mjx_fix, probes
from mjx_dlo._xla import classic_jit
from mjx_dlo.native import NativeSimulator
from mjx_dlo.sim import Simulator

STALL = Path(__file__).parent / "data" / "mjx_stall_state.npz"
FIELDS = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "eq_active", "time")


def test_pinned_mjx_gets_the_vendored_solver():
    # pyproject pins mujoco-mjx 3.17.0: importing mjx_dlo.sim must have replaced its solver.
    assert _mjx_fix.needed()
    assert _mjx_fix.installed()


def test_stall_state_steps_as_the_c_engine():
    rec = np.load(STALL)
    stiffness = float(rec["stiffness"])
    sim = Simulator(impl="jax")
    plan = probes.plan(2)
    data = sim.init(stiffness, plan["q0"], plan["tcp0"], plan["pinned"]).data
    data = data.replace(**{f: jnp.asarray(rec[f]) for f in FIELDS})
    one = jax.tree.map(lambda x: x[None], data)  # compiled as the simulator's step is: vmapped
    step = classic_jit(jax.vmap(sim.physics_step))
    mjx_qvel = np.asarray(step(one, jnp.asarray([stiffness], jnp.float32)).qvel[0])

    native = NativeSimulator(model=sim.mj_model)
    c = mujoco.MjData(sim.mj_model)
    for f in FIELDS[:-1]:
        getattr(c, f)[:] = rec[f]
    c.time = float(rec["time"])
    native.physics_step(c, stiffness)

    assert np.abs(c.qvel).max() < 1.0  # the C engine: the rod pushed by the closing fingers
    np.testing.assert_allclose(mjx_qvel, c.qvel, atol=1e-3)  # 3.17's solver: 106 m/s off
