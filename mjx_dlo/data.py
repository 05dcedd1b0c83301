"""Datasets of scripted probing episodes: batched generation, sharded `.npz`, load and split.

A dataset directory holds `meta.json` and shards `shard-FFFFFFF.npz`, one per batch, named by
the first episode id of the batch. Episode `i` of a dataset always has the stiffness drawn
from `jax.random.fold_in(jax.random.key(seed), i)`, log-uniform in [E_MIN, E_MAX], so
the episodes do not depend on how often the run was interrupted or on which shard holds them,
nor, but for the solver's rounding, on the batch size (MJX's JAX implementation: 0.23 mm at
most between an episode alone and in a batch, `tests/test_mjx.py`; MuJoCo Warp on the CPU: 0.11
mm between batches of 2 and 6, the same batch giving the same episodes to the bit).

Fault policy (record and skip): an episode whose trajectory goes non-finite, or whose
grasped point moves more than `Generation.max_slip` relative to the TCP while it is held
(every mode grasps the cable), is never stored as valid. Its id, stiffness and reason are
kept in its shard and counted in `meta.json`; generation goes on with the next ids until
`episodes` valid ones exist. The dataset is the first `episodes` valid episodes by id, so it
is the same whatever the batch size (the rejected ids are the same too, since an episode's
physics depends on its stiffness alone).

Shards are written to a temporary file and renamed into place, so a killed run leaves only
whole shards; running the same command again continues after the last one.
"""

from __future__ import annotations

import dataclasses
import datetime
import glob
import json
import os
import subprocess
import time
from collections.abc import Callable

import numpy as np

from mjx_dlo import __version__, metrics, probes
from mjx_dlo.config import (ACTION_DIM, CABLE, DEFAULT_SCENE, E_MAX, E_MIN, FEATURES_DIM, MODES, PANDA, PROBE, SCENE,
                            SCENES, STATE_DIM, WARP_ONLY_SCENES, Scene, named_scene, phi_from_stiffness,
                            scene_identity, stiffness_from_phi)
from mjx_dlo.errors import DataError, InputError
from mjx_dlo.progress import Progress

SCHEMA = 1
"""Version of the on-disk layout; bumped when a field changes meaning."""

SHARD_PATTERN = "shard-*.npz"
ARRAYS = ("features", "state", "action", "stiffness", "phi", "episode", "nodes0")
NODES = len(CABLE.tracked_vertices)


def shapes(steps: int = PROBE.steps) -> dict[str, tuple[int, ...]]:
    """Per-episode shape of every stored array: the dataset contract."""
    return {
        "features": (steps, FEATURES_DIM), "state": (steps, STATE_DIM), "action": (steps, ACTION_DIM),
        "stiffness": (), "phi": (), "episode": (), "nodes0": (NODES, 3),
    }


@dataclasses.dataclass(frozen=True)
class Generation:
    """What defines a dataset: two runs with equal settings store the same episodes."""

    mode: int | str
    """Probing mode (1, 2 or 3), or "designed" (a probe of `mjx_dlo.design`)."""
    seed: int = 0
    """Root of the per-episode `jax.random` keys."""
    impl: str = "native"
    """Simulator that stepped the physics: native (C MuJoCo), jax or warp (MJX). Resolved:
    never 'auto', since the two MJX implementations differ at the solver-tolerance level."""
    max_slip: float = 5.0e-3
    """Largest movement of the grasped point relative to the TCP while held [m] for a
    valid episode. A good grasp measures under 2 mm (SIM_NOTES, tests); a lost grasp
    leaves the point behind by centimetres."""

    design: dict | None = None
    """A designed probe's `probes.Mode` (`Mode.as_dict()`: grasp, pin, heading, timing);
    None for modes 1-3. Part of the identity: another design is another dataset."""
    scene: str = DEFAULT_SCENE
    """Which of `config.SCENES` the episodes ran in (time step, bending integration, contacts)."""

    def __post_init__(self):
        if self.mode == "designed":
            if not isinstance(self.design, dict):
                raise DataError("a designed mode needs its design (design.json of `python -m mjx_dlo design-probe`)")
        elif self.mode not in MODES:
            raise DataError(f"unknown mode {self.mode!r}: choose one of {', '.join(map(str, MODES))} or designed:DIR")
        elif self.design is not None:
            raise DataError(f"mode {self.mode} takes no design")
        if self.impl not in ("native", "jax", "warp"):
            raise DataError(f"impl must be resolved to native, jax or warp, not {self.impl!r}")
        named_scene(self.scene, DataError)
        if self.impl == "native" and self.scene in WARP_ONLY_SCENES:
            raise DataError(f"scene {self.scene} is for MuJoCo Warp only (at its solver tolerance the C engine's "
                            "nodes move by 4.1 mm): use --impl warp")

    @property
    def probe_mode(self) -> probes.Mode:
        """The motion the episodes run."""
        return probes.Mode.from_dict(self.design) if self.design is not None else probes.mode(self.mode)

    @staticmethod
    def of(mode: probes.ModeSpec, **settings) -> Generation:
        """The generation of a mode number or a (designed) `probes.Mode`."""
        m = probes.mode(mode)
        return Generation(mode=m.number, design=m.as_dict() if m.number == "designed" else None, **settings)


def resolve_generation_impl(impl: str) -> str:
    """'auto' -> warp on a GPU with MuJoCo Warp, else native: on a CPU the C engine runs an
    episode in ~7 s, MJX's JAX implementation ~30 env-steps/s (SIM_NOTES, README)."""
    if impl == "native":
        return impl
    from mjx_dlo.sim import resolve_impl

    resolved = resolve_impl(impl)
    return "native" if impl == "auto" and resolved == "jax" else resolved


def physics_constants(scene: Scene = SCENE) -> dict:
    """Every constant the episodes in `scene` depend on, with the derived ones, for meta.json."""
    return {
        "cable": dataclasses.asdict(CABLE) | {
            "vertices": CABLE.vertices, "segment_length": CABLE.segment_length,
            "second_moment": CABLE.second_moment, "linear_density": CABLE.linear_density,
            "tracked_vertices": CABLE.tracked_vertices.tolist(),
        },
        "scene": dataclasses.asdict(scene) | {"substeps": scene.substeps},
        "panda": dataclasses.asdict(PANDA),
        "probe": dataclasses.asdict(PROBE) | {"steps": PROBE.steps},
        "stiffness_range": [E_MIN, E_MAX],
    }


def identity(gen: Generation) -> dict:
    """What must agree between a dataset on disk and a run that extends it (JSON types)."""
    generation = dataclasses.asdict(gen)
    if generation["design"] is None:  # modes 1-3: the identity of datasets made before designs existed
        del generation["design"]
    if generation["scene"] == DEFAULT_SCENE:  # and before named scenes
        del generation["scene"]
    scene = SCENES[gen.scene]
    physics = physics_constants(scene) | {"scene": scene_identity(scene) | {"substeps": scene.substeps}}
    return json.loads(json.dumps({"schema": SCHEMA, "generation": generation, "physics": physics}))


def stiffness_of(seed: int, episodes) -> np.ndarray:
    """E [Pa] of the given episode ids: log-uniform, from keys folded per episode."""
    import jax

    key = jax.random.key(seed)
    ids = np.asarray(episodes, np.uint32)
    u = jax.vmap(lambda i: jax.random.uniform(jax.random.fold_in(key, i)))(ids)
    return stiffness_from_phi(np.asarray(u, np.float64))


def faults(batch: dict[str, np.ndarray], mode: probes.ModeSpec, max_slip: float, probe=PROBE) -> list[str]:
    """Per episode: '' when valid, else why it is rejected. `probe`: the timing of a mode
    without its own (the grasp is checked from the end of the lift)."""
    finite = np.ones(len(batch["features"]), bool)
    for name in ("features", "state", "nodes0"):
        finite &= np.isfinite(batch[name].reshape(len(finite), -1)).all(axis=1)
    m = probes.mode(mode)
    with np.errstate(invalid="ignore"):
        slip = metrics.grasp_slip(batch["nodes0"], batch["features"], batch["state"], m.grasp_vertex, m.probe or probe)
    reasons = []
    for ok, s in zip(finite, slip, strict=True):
        if not ok:
            reasons.append("non-finite")
        elif not s <= max_slip:
            reasons.append(f"grasp slipped {s * 1e3:.1f} mm")
        else:
            reasons.append("")
    return reasons


MAX_REJECTED = 0.5
"""Generation stops with an error once more than this fraction of the episodes so far was
rejected: then the physics is broken, and resampling would run for ever."""

ROLLOUT_ARRAYS = ("features", "state", "action", "nodes0")
"""What a rollout returns per episode, each stored in float32."""
Rollout = Callable[[np.ndarray], dict[str, np.ndarray]]
"""A batch of stiffnesses (B,) [Pa] -> features, state, action, nodes0 with leading axis B."""


def simulator_rollout(mode: probes.ModeSpec, impl: str, envs: int, scene: str = DEFAULT_SCENE) -> Rollout:
    """The scripted episodes of a mode in one of `config.SCENES` on one of the simulators
    (compiled once per impl, scene and batch size and shared by all modes: the mode enters as
    data)."""
    plan = probes.plan(mode, scene=SCENES[scene])
    if impl == "native":
        sim = _native(scene)

        def run(stiffness):
            eps = [sim.episode(float(e), **plan) for e in stiffness]
            return {k: np.stack([np.asarray(ep[k]) for ep in eps]) for k in ROLLOUT_ARRAYS}

        return run
    sim = _mjx(impl, envs, scene)

    def run(stiffness):
        pad = envs - len(stiffness)  # a short last batch reuses the compiled batch size
        padded = np.concatenate([stiffness, np.full(pad, stiffness[-1])]) if pad > 0 else stiffness
        out = sim.rollout(padded, **plan)
        return {k: np.asarray(out[k])[: len(stiffness)] for k in ROLLOUT_ARRAYS}

    return run


Rollouts = Callable[[list[np.ndarray]], list[dict[str, np.ndarray]]]
"""A batch of stiffnesses (B,) [Pa] per mode -> that mode's `Rollout` output, in order."""


def simulator_rollouts(modes: list[probes.ModeSpec], impl: str, envs: int, scene: str = DEFAULT_SCENE,
                       started: Callable[[], None] | None = None) -> Rollouts:
    """The scripted episodes of several modes in one simulated batch of len(modes) x `envs`
    episodes, each under its own mode's plan (`Simulator.rollout`'s plan per episode); MJX
    only (impl "jax" or "warp"). `started` is called once, when the first batch's steps run
    on the device (`Simulator.rollout`'s)."""
    plans = [probes.plan(mode, scene=SCENES[scene]) for mode in modes]
    each = {k: np.concatenate([np.broadcast_to(p[k], (envs, *np.shape(p[k]))) for p in plans]) for k in plans[0]}
    sim = _mjx(impl, envs * len(modes), scene)

    def run(stiffness: list[np.ndarray]) -> list[dict[str, np.ndarray]]:
        nonlocal started
        if [len(s) for s in stiffness] != [envs] * len(modes):
            raise ValueError(f"expected {len(modes)} batches of {envs} stiffnesses")
        out = sim.rollout(np.concatenate(stiffness), **each, started=started)
        started = None  # the first batch's alone
        return [{k: np.asarray(out[k])[i * envs:(i + 1) * envs] for k in ROLLOUT_ARRAYS}
                for i in range(len(modes))]

    return run


_SIMULATORS: dict = {}


def _native(scene: str = DEFAULT_SCENE):
    if ("native", scene) not in _SIMULATORS:
        from mjx_dlo.native import NativeSimulator

        _SIMULATORS[("native", scene)] = NativeSimulator(scene=SCENES[scene])
    return _SIMULATORS[("native", scene)]


def _mjx(impl: str, envs: int, scene: str = DEFAULT_SCENE):
    if (impl, envs, scene) not in _SIMULATORS:
        from mjx_dlo.sim import Simulator

        # Only `rollout` runs this Simulator, so Warp's modules may build while its step compiles.
        _SIMULATORS[(impl, envs, scene)] = Simulator(impl=impl, nworld=envs, scene=SCENES[scene], build_ahead=True)
    return _SIMULATORS[(impl, envs, scene)]


# -- writing -------------------------------------------------------------------------------
def _atomic_save(path: str, arrays: dict) -> None:
    tmp = os.path.join(os.path.dirname(path), f".tmp-{os.path.basename(path)}")
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path: str, error: type[InputError] = DataError):
    """A JSON file's content; an unreadable or malformed file raises `error`, in one line."""
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise error(f"{path} cannot be read as JSON ({e})") from None


def _atomic_json(path: str, obj) -> None:
    tmp = os.path.join(os.path.dirname(path), f".tmp-{os.path.basename(path)}")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
        f.write("\n")
    os.replace(tmp, path)


def git_commit() -> str | None:
    """The source tree's commit, when it is a git checkout (else None)."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def git_dirty() -> bool | None:
    """Whether the checkout differs from its commit (None outside git): a commit alone does
    not name the code that ran when the tree was copied or edited."""
    here = os.path.dirname(os.path.abspath(__file__))
    try:
        out = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return bool(out.stdout.strip()) if out.returncode == 0 else None


def environment() -> dict:
    import jax
    import mujoco

    return {"mjx_dlo": __version__, "git_commit": git_commit(), "git_dirty": git_dirty(), "mujoco": mujoco.__version__,
            "jax": jax.__version__, "device": str(jax.devices()[0]), "numpy": np.__version__}


def _shard_files(out: str) -> list[str]:
    return sorted(glob.glob(os.path.join(out, SHARD_PATTERN)))


def _read_shard(path: str) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except Exception as e:  # a truncated or foreign file: say which
        raise DataError(f"{path} is not a readable shard ({type(e).__name__}: {e})") from None


def prepare(out: str, gen: Generation, overwrite: bool = False) -> dict:
    """Makes `out` ready for `gen`: creates it, or checks that it holds the same dataset, or
    clears it with `overwrite`. Returns the meta.json content to continue from."""
    meta_path = os.path.join(out, "meta.json")
    if os.path.exists(out) and not os.path.isdir(out):
        raise DataError(f"{out} exists and is not a directory")
    if os.path.isdir(out):
        for tmp in glob.glob(os.path.join(out, ".tmp-*")):  # left by a killed run
            os.remove(tmp)
        ours = os.path.exists(meta_path)
        if not ours and os.listdir(out):
            raise DataError(f"{out} is not empty and holds no dataset (meta.json); choose another --out")
        if ours:
            meta = _read_meta(out)
            if overwrite:
                for path in _shard_files(out):
                    os.remove(path)
                os.remove(meta_path)
            elif meta.get("identity") != identity(gen):
                raise DataError(f"{out} holds a dataset of another config ({_difference(meta.get('identity'), identity(gen))});"
                                " use --overwrite to start over or another --out")
            else:
                return meta
    else:
        parent = os.path.dirname(os.path.abspath(out))
        if not os.path.isdir(parent):
            raise DataError(f"output directory {parent} does not exist")
        os.makedirs(out)
    meta = {"schema": SCHEMA, "identity": identity(gen), "mode": gen.mode, "impl": gen.impl, "seed": gen.seed,
            "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "fault_policy": "record and skip: rejected ids are stored in their shard and counted here; "
                            "generation continues with the next ids until `episodes` valid ones exist",
            "time": probes.times(PROBE, SCENES[gen.scene]).tolist(), "complete": False}
    _atomic_json(meta_path, meta)
    return meta


def _difference(old, new) -> str:
    """The first differing setting, as 'key: old -> new'."""
    def walk(a, b, path):
        if isinstance(a, dict) and isinstance(b, dict):
            for k in sorted(set(a) | set(b)):
                found = walk(a.get(k), b.get(k), f"{path}.{k}" if path else k)
                if found:
                    return found
            return None
        return None if a == b else f"{path}: {a} -> {b}"

    return walk(old, new, "") or "unknown"


@dataclasses.dataclass
class _Building:
    """A dataset being generated: what its shards hold so far."""

    out: str
    gen: Generation
    meta: dict
    episodes: int
    """Valid episodes it is to hold."""
    next_id: int
    valid_ids: list[np.ndarray]
    rejected: list[tuple[int, str]]
    seconds: float
    """Wall time of its batches [s]."""

    @property
    def valid(self) -> int:
        return sum(len(ids) for ids in self.valid_ids)

    @property
    def done(self) -> bool:
        return self.valid >= self.episodes

    def draw(self, envs: int) -> tuple[np.ndarray, np.ndarray]:
        """The next batch's episode ids and stiffnesses [Pa]."""
        ids = np.arange(self.next_id, self.next_id + envs)
        return ids, stiffness_of(self.gen.seed, ids)


def _open(out: str, gen: Generation, episodes: int, overwrite: bool) -> _Building:
    """`out` made ready for `gen` (`prepare`) and read back: where its generation continues.
    Asking for fewer episodes than a finished dataset holds keeps the dataset whole."""
    meta = prepare(out, gen, overwrite)
    shards = [_read_shard(p) for p in _shard_files(out)]
    return _Building(
        out, gen, meta, max(episodes, int(meta.get("episodes", 0))),
        next_id=max((int(s["first"]) + int(s["count"]) for s in shards), default=0),
        valid_ids=[s["episode"] for s in shards],
        rejected=[(int(i), str(r)) for s in shards for i, r in zip(s["rejected"], s["reasons"], strict=True)],
        seconds=sum(float(s["seconds"]) for s in shards))


def _add(b: _Building, ids: np.ndarray, stiffness: np.ndarray, batch: dict[str, np.ndarray], seconds: float) -> None:
    """Checks a simulated batch of `b`'s episodes and saves it as `b`'s next shard."""
    reasons = faults(batch, b.gen.probe_mode, b.gen.max_slip)
    keep = np.array([not r for r in reasons])
    shard = {
        **{k: batch[k][keep].astype(np.float32) for k in ROLLOUT_ARRAYS},
        "stiffness": stiffness[keep], "phi": phi_from_stiffness(stiffness[keep]), "episode": ids[keep],
        "first": np.int64(b.next_id), "count": np.int64(len(ids)), "seconds": np.float64(seconds),
        "rejected": ids[~keep], "rejected_stiffness": stiffness[~keep],
        "reasons": np.array([r for r in reasons if r], dtype=str).reshape(-1),
    }
    _atomic_save(os.path.join(b.out, f"shard-{b.next_id:07d}.npz"), shard)
    b.rejected += [(int(i), r) for i, r in zip(ids[~keep], shard["reasons"], strict=True)]
    b.valid_ids.append(ids[keep])
    b.seconds += seconds
    b.next_id += len(ids)
    if len(b.rejected) > MAX_REJECTED * b.next_id:
        raise DataError(f"{len(b.rejected)} of {b.next_id} episodes rejected ({_by_reason(b.rejected)}): "
                        "the simulation is not producing valid episodes; nothing more is generated")


def _finish(b: _Building) -> dict:
    """`b`'s meta.json, complete; returns it."""
    # The dataset is the first `episodes` valid ids; rejections beyond its last id do not count.
    last = int(np.sort(np.concatenate(b.valid_ids))[b.episodes - 1])
    counted = [(i, r) for i, r in b.rejected if i <= last]
    b.meta.update(
        episodes=b.episodes, complete=True, simulation_seconds=b.seconds, episodes_per_s=(last + 1) / b.seconds,
        attempted=last + 1, rejected=len(counted), rejected_by_reason=_by_reason(counted),
        rejected_ids=[i for i, _ in counted], environment=environment(), generation=dataclasses.asdict(b.gen),
        shapes=shapes(), finished=datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    )
    _atomic_json(os.path.join(b.out, "meta.json"), b.meta)
    return b.meta


def generate(out: str, gen: Generation, episodes: int, envs: int = 256, overwrite: bool = False,
             quiet: bool = False, rollout: Rollout | None = None) -> dict:
    """Generates (or continues) the dataset `out` until it holds `episodes` valid episodes.

    `rollout` replaces the simulator (tests); by default the one of `gen.impl`. Returns the
    final meta.json content.
    """
    if episodes < 1 or envs < 1:
        raise DataError("episodes and envs must be positive")
    b = _open(out, gen, episodes, overwrite)
    bar = Progress(b.episodes, "episodes", f"mode {gen.mode} ", done=min(b.valid, b.episodes), quiet=quiet)
    if not b.done and rollout is None:
        rollout = simulator_rollout(gen.probe_mode, gen.impl, envs, gen.scene)
    return _run([b], envs, lambda stiffness: [rollout(stiffness[0])], bar)[0]


def generate_together(jobs: list[tuple[str, Generation]], episodes: int, envs: int = 256, overwrite: bool = False,
                      quiet: bool = False, rollout: Rollouts | None = None,
                      started: Callable[[], None] | None = None) -> list[dict]:
    """`generate` for several datasets (out, gen) at once: each batch runs `envs` episodes of
    every one of them in one simulated batch of len(jobs) x envs, so a GPU simulates them at a
    larger batch's rate. Every dataset holds the episodes `generate` gives it at a batch of
    len(jobs) x envs (to the bit in MuJoCo Warp on the CPU, 2 episodes of each mode; the batch
    size itself moves them by the solver's rounding, module docstring). Their generations must share
    impl and scene (not "native", whose C engine runs episode by episode). A batch's wall time
    is split evenly among the datasets still being generated; one already complete rides along
    at the compiled batch size and keeps nothing. `rollout` replaces the simulator (tests).
    `started` is called once, when the simulator's first batch runs on the device (never when
    every dataset is complete already, or with `rollout`, which says nothing of its device).
    Returns each dataset's final meta.json content, in order."""
    if episodes < 1 or envs < 1:
        raise DataError("episodes and envs must be positive")
    gens = [gen for _, gen in jobs]
    if not gens or len({(g.impl, g.scene) for g in gens}) != 1 or gens[0].impl == "native":
        raise DataError("datasets generated together share one impl and scene, not native")
    if len({os.path.abspath(out) for out, _ in jobs}) != len(jobs):
        raise DataError("each dataset may appear once")
    builds = [_open(out, gen, episodes, overwrite) for out, gen in jobs]
    total = sum(b.episodes for b in builds)
    labels = ",".join(str(g.mode) for g in gens)
    bar = Progress(total, "episodes", f"modes {labels} ", done=sum(min(b.valid, b.episodes) for b in builds),
                   quiet=quiet)
    if not all(b.done for b in builds) and rollout is None:
        rollout = simulator_rollouts([g.probe_mode for g in gens], gens[0].impl, envs, gens[0].scene, started)
    return _run(builds, envs, rollout, bar)


def _run(builds: list[_Building], envs: int, rollout: Rollouts, bar: Progress) -> list[dict]:
    """Simulates batches of `envs` episodes per dataset until every one of `builds` is complete,
    then completes their meta.json (returned, in order). A complete dataset rides along on the
    first running one's stiffnesses and keeps nothing; a batch's time is split among the rest."""
    while not all(b.done for b in builds):
        drawn = [None if b.done else b.draw(envs) for b in builds]
        running = [d for d in drawn if d is not None]
        t0 = time.perf_counter()
        batches = rollout([(d or running[0])[1] for d in drawn])
        seconds = (time.perf_counter() - t0) / len(running)
        for b, d, batch in zip(builds, drawn, batches, strict=True):
            if d is not None:
                _add(b, *d, batch, seconds)
        bar.update(sum(min(b.valid, b.episodes) for b in builds),
                   f"({sum(len(b.rejected) for b in builds)} rejected)")
    bar.close()
    return [_finish(b) for b in builds]


def _by_reason(rejected: list[tuple[int, str]]) -> dict[str, int]:
    counts: dict[str, int] = {}
    for _, reason in rejected:
        key = "grasp slipped" if reason.startswith("grasp slipped") else reason
        counts[key] = counts.get(key, 0) + 1
    return counts


# -- reading -------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Dataset:
    """The episodes of one dataset directory, ordered by episode id."""

    features: np.ndarray  # (n, 81, 75) float32, node displacements from t = 0 [m]
    state: np.ndarray  # (n, 81, 22) float32, proprioception
    action: np.ndarray  # (n, 81, 4) float32
    stiffness: np.ndarray  # (n,) E [Pa]
    phi: np.ndarray  # (n,) eq. 1
    episode: np.ndarray  # (n,) episode ids
    nodes0: np.ndarray  # (n, 25, 3) tracked node positions at t = 0 [m]
    meta: dict

    def __len__(self) -> int:
        return len(self.phi)

    def take(self, index) -> Dataset:
        arrays = {k: getattr(self, k)[index] for k in ARRAYS}
        return Dataset(**arrays, meta=self.meta)


def _read_meta(path: str) -> dict:
    meta_path = os.path.join(path, "meta.json")
    if not os.path.isdir(path):
        raise DataError(f"no dataset at {path}: not a directory")
    if not os.path.exists(meta_path):
        raise DataError(f"{path} is not a dataset: it has no meta.json")
    try:
        with open(meta_path) as f:
            meta = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise DataError(f"{meta_path} is not valid JSON ({e})") from None
    if not isinstance(meta, dict) or meta.get("schema") != SCHEMA:
        raise DataError(f"{meta_path} is not an mjx_dlo dataset of schema {SCHEMA}")
    return meta


def load(path: str, episodes: int | None = None) -> Dataset:
    """Reads and checks a complete dataset directory (the first `episodes` valid ones; by
    default as many as meta.json says). Raises DataError on anything malformed."""
    meta = _read_meta(path)
    if not meta.get("complete"):
        raise DataError(f"dataset {path} is incomplete (generation was interrupted): run the same generate "
                        "command again to finish it")
    want = int(meta["episodes"]) if episodes is None else episodes
    if want > int(meta["episodes"]):
        raise DataError(f"dataset {path} holds {meta['episodes']} episodes, fewer than the {want} asked for")
    parts = [_read_shard(p) for p in _shard_files(path)]
    if not parts:
        raise DataError(f"dataset {path} has no shards")
    expected = shapes(len(meta["time"]))
    for file, part in zip(_shard_files(path), parts, strict=True):
        n = len(part.get("episode", ()))
        for name, shape in expected.items():
            if name not in part:
                raise DataError(f"dataset {path}: {os.path.basename(file)} lacks the array {name!r}")
            if part[name].shape != (n, *shape):
                raise DataError(f"dataset {path}: {name} has shape {part[name].shape} in {os.path.basename(file)}, "
                                f"expected {(n, *shape)}")
    arrays = {name: np.concatenate([p[name] for p in parts]) for name in ARRAYS}
    order = np.argsort(arrays["episode"], kind="stable")[:want]
    if len(order) < want:
        raise DataError(f"dataset {path}: meta.json promises {want} episodes, the shards hold {len(order)}")
    arrays = {k: v[order] for k, v in arrays.items()}
    for name in ("features", "state", "action", "stiffness", "phi", "nodes0"):
        if not np.isfinite(arrays[name]).all():
            raise DataError(f"dataset {path}: {name} contains NaN or inf")
    if np.unique(arrays["episode"]).size != want:
        raise DataError(f"dataset {path}: duplicate episode ids")
    e = arrays["stiffness"]
    if (e < E_MIN * (1 - 1e-9)).any() or (e > E_MAX * (1 + 1e-9)).any():
        raise DataError(f"dataset {path}: stiffness outside [{E_MIN:g}, {E_MAX:g}] Pa")
    if not np.allclose(arrays["phi"], phi_from_stiffness(e), atol=1e-6):
        raise DataError(f"dataset {path}: phi disagrees with eq. 1 of its stiffness")
    return Dataset(**arrays, meta=meta)


def split(n: int, seed: int = 0, fractions: tuple[float, float, float] = (0.8, 0.1, 0.1)) -> dict[str, np.ndarray]:
    """Seeded random split of n episodes into train / val / test index arrays (80/10/10).

    Validation and test get round(fraction * n) episodes each, at least one; the rest trains.
    """
    import jax

    n_val, n_test = (max(1, int(round(f * n))) for f in fractions[1:])
    n_train = n - n_val - n_test
    if n_train < 1 or n < 10:
        raise DataError(f"too few episodes to split {'/'.join(str(round(100 * f)) for f in fractions)}: "
                        f"{n} (need at least 10)")
    perm = np.asarray(jax.random.permutation(jax.random.key(seed), n))
    # Train stays in permuted order: its prefixes are the nested random subsets of --sizes.
    return {"train": perm[:n_train], "val": np.sort(perm[n_train:n_train + n_val]),
            "test": np.sort(perm[n_train + n_val:])}
