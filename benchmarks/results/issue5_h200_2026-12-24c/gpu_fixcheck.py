"""GPU check of the Beside split (fiftieth session): the generation's warp rollout (3 modes)
with the RL stage's trainers and learner built from `begin` (`active.build`: Warp arrays, programs
run) and only its compiles traced and started from `started` (`active.prepare(built=)`), on Beside
threads, as in the preset."""
import os
import time

import numpy as np

t0 = time.time()
from mjx_dlo import active, compare, data  # noqa: E402

SCENE = "implicit_2ms_warp_fused_tol1e-4"
ENVS = int(os.environ.get("ENVS", 1024))
seconds = {}


CONFIG = active.ActiveConfig(envs=int(os.environ.get("ACTIVE_ENVS", 12_000)), scene=SCENE)
built = {}


def build() -> None:  # as the preset's: trainers and learner, before the generation's first step
    t = time.time()
    built["rl"] = active.build(CONFIG, impl="warp")
    seconds["setup_built"] = time.time() - t


def work() -> None:  # as the preset's prepare, beside the generation's steps
    t = time.time()
    seconds["work_started_at"] = t - t0
    prepared = active.prepare(CONFIG, impl="warp", built=built["rl"])
    seconds["work_host"] = time.time() - t
    prepared.iteration.result()
    seconds["prepare"] = time.time() - t


beside = compare.Beside(work, setup=build)
beside.begin()  # compare_modes' order: before the generation's Simulator is built
run = data.simulator_rollouts([1, 2, 3], "warp", ENVS, SCENE, started=beside.start)
print(f"imports+setup {time.time() - t0:.1f} s", flush=True)
t = time.time()
out = run([np.geomspace(1e4, 1e6, ENVS)] * 3)
seconds["rollout"] = time.time() - t
beside.finish()
f = np.stack([o["features"] for o in out])
print("seconds", {k: (round(v, 1) if isinstance(v, float) else v) for k, v in seconds.items()})
print("features", f.shape, "finite", bool(np.isfinite(f).all()), "max", float(np.abs(f).max()))
print(f"total {time.time() - t0:.1f} s")
