"""Identifiability of the bending stiffness: how much a probe's trajectory says about phi.

For one probing mode at one stiffness, the sensitivity S[t, k] = d features[t, k] / d phi
(81 records x 75 node coordinates, metres per unit phi) is measured through the simulation,
two ways:

  fd   central differences in phi through MuJoCo's C engine (`mjx_dlo.native`), whole 8 s
       episodes at phi +- h. The CPU results use it (an episode takes ~10-20 s here).
  jvp  forward-mode differentiation (`jax.jvp`) of the MJX rollout (`mjx_dlo.sim`) along
       phi, through E = 10 ** (4 + 2 phi). Needs MJX's JAX implementation: MuJoCo Warp
       kernels are foreign calls without JAX derivative rules.

The two differ by construction where the dynamics are not smooth in phi: jvp holds the set
of active contacts (and stick or slip) fixed, central differences see a contact that
appears or a point that starts sliding between phi - h and phi + h. `disagreement` flags the
records where they part.

With i.i.d. Gaussian noise of standard deviation sigma on every recorded feature (as
`cli.add_tracking_noise` adds it), the log-likelihood of a record is Gaussian with a mean
that depends on the scalar phi, so the Fisher information is

    I(phi) = sum_{t,k} S[t, k]^2 / sigma^2,

and any unbiased estimator of phi has a standard deviation >= CRB = 1 / sqrt(I). Per
record, I_t = sum_k S[t, k]^2 / sigma^2 says which instants carry the information; the
cumulative sum says what an episode stopped at t could know. A Gaussian-efficient estimator
(unbiased, error N(0, CRB^2)) has MAE = sqrt(2 / pi) CRB. The bound is local (linearised
around phi) and counts only the sensor noise: the learned estimators are trained and tested
on noise-free data, so their MAE is an error of learning, and `equivalent_sigma` reads it as
the sensor noise that an efficient estimator would need to make the same error.

`python -m mjx_dlo identifiability --modes 1,2,3 --out DIR` runs it (`command`); every
simulated episode and every tangent rollout is cached under DIR/cache, each written whole,
so a killed run continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import tempfile
import time
from collections.abc import Callable

import numpy as np

from mjx_dlo._xla import classic_jit
from mjx_dlo.config import CABLE, PANDA, PROBE, SCENE, Cable, Panda, Probe, Scene, stiffness_from_phi
from mjx_dlo.errors import InputError

DEFAULT_H = 0.02
"""Central-difference step in phi. A step of 0.02 changes E by 10^0.04 = 9.6 %, so the
trajectories differ by millimetres (~1.4 mm RMS per node, from the datasets' 0.7 mm per
0.01 phi), far above the C engine's float64 round-off and the JAX bending forces' float32
(~1e-7 relative); the truncation error is O(h^2) of the curvature of the response in phi,
which the sensitivity varies over a scale of ~0.2-0.5 phi (the datasets' deciles). `command`
repeats the middle point of each mode at h / 2 and reports the change."""

FLAG_RELATIVE = 0.2
"""jvp and fd are flagged as disagreeing at a record whose sensitivities differ by more
than this fraction of the fd one's norm..."""
FLAG_FLOOR = 0.05
"""...among records whose fd sensitivity is at least this fraction of the largest record's
(the first records barely move, and a ratio of two near-zeros says nothing)."""


# -- the information in a sensitivity ------------------------------------------------------
def information_per_step(sensitivity: np.ndarray, sigma: float) -> np.ndarray:
    """Fisher information on phi of each record (T,) [1 / phi^2] for S (T, D) [m / phi]
    under i.i.d. Gaussian noise of sigma [m] on every feature."""
    s = np.asarray(sensitivity, np.float64)
    return (s * s).sum(axis=-1) / sigma**2


def fisher_information(sensitivity: np.ndarray, sigma: float) -> float:
    """Fisher information of a whole episode: the records' noise is independent, so it adds."""
    return float(information_per_step(sensitivity, sigma).sum())


def cramer_rao(fisher) -> np.ndarray | float:
    """The Cramer-Rao bound on the standard deviation of an unbiased estimate of phi."""
    fisher = np.asarray(fisher, np.float64)
    with np.errstate(divide="ignore"):
        out = np.where(fisher > 0, 1.0 / np.sqrt(np.where(fisher > 0, fisher, 1.0)), np.inf)
    return float(out) if out.ndim == 0 else out


def expected_mae(crb_std) -> np.ndarray | float:
    """MAE of an estimator whose error is N(0, crb_std^2): E|e| = sqrt(2 / pi) std."""
    return math.sqrt(2.0 / math.pi) * np.asarray(crb_std) if np.ndim(crb_std) else \
        math.sqrt(2.0 / math.pi) * float(crb_std)


def cumulative_crb(info_per_step: np.ndarray) -> np.ndarray:
    """The bound an episode stopped after record t would have (T,) (inf before any signal)."""
    return cramer_rao(np.cumsum(info_per_step))


def information_weighted_time(info_per_step: np.ndarray, times: np.ndarray) -> float:
    """The information's centre in time [s]: sum_t t I_t / sum_t I_t."""
    total = float(np.sum(info_per_step))
    return float(np.dot(times, info_per_step) / total) if total > 0 else float("nan")


def phases(probe: Probe = PROBE) -> dict[str, tuple[float, float]]:
    """The probe's phase windows [s), from `Probe`; hold runs to the end, the last record included."""
    return {
        "descend": (0.0, probe.t_descend[1]),
        "grasp": (probe.t_close[0], probe.t_close[1]),
        "lift": (probe.t_lift[0], probe.t_lift[1]),
        "drag": (probe.t_drag[0], probe.t_drag[1]),
        "hold": (probe.t_drag[1], probe.duration + 1e-9),
    }


def phase_fractions(info_per_step: np.ndarray, times: np.ndarray, probe: Probe = PROBE) -> dict[str, float]:
    """Share of the episode's information in each phase; a record belongs to the window
    [t0, t1) that holds its instant (the state it shows was reached in that phase)."""
    total = float(np.sum(info_per_step))
    return {name: (float(info_per_step[(times >= t0) & (times < t1)].sum()) / total if total > 0 else float("nan"))
            for name, (t0, t1) in phases(probe).items()}


def equivalent_sigma(mae: float, crb_std_at_sigma: float, sigma: float) -> float:
    """The sensor noise [m] under which an efficient estimator would reach `mae`: the bound
    scales linearly with sigma, so sigma_eq = sigma * mae / (sqrt(2 / pi) CRB(sigma))."""
    return sigma * mae / expected_mae(crb_std_at_sigma)


def summarise(sensitivity: np.ndarray, sigma: float, times: np.ndarray, probe: Probe = PROBE) -> dict:
    """Everything the report keeps of one sensitivity (JSON-ready)."""
    info_t = information_per_step(sensitivity, sigma)
    fisher = float(info_t.sum())
    crb = cramer_rao(fisher)
    nodes = np.asarray(sensitivity, np.float64).reshape(len(times), -1, 3)
    return {
        "fisher": fisher,
        "crb_phi": crb,
        "expected_mae_bound": expected_mae(crb),
        "information_per_step": info_t.tolist(),
        "cumulative_crb": [x if math.isfinite(x) else None for x in cumulative_crb(info_t).tolist()],
        "information_weighted_time_s": information_weighted_time(info_t, times),
        "phase_fraction": phase_fractions(info_t, times, probe),
        # The datasets' measure (benchmarks/mode_sensitivity.py): node-RMS over all records.
        "rms_node_sensitivity_mm_per_0.01phi": float(np.sqrt((nodes**2).sum(-1).mean()) * 1e3 * 0.01),
    }


# -- comparing two sensitivities -----------------------------------------------------------
def central_difference(plus: np.ndarray, minus: np.ndarray, h: float) -> np.ndarray:
    """d f / d phi from f(phi + h) and f(phi - h)."""
    return (np.asarray(plus, np.float64) - np.asarray(minus, np.float64)) / (2.0 * h)


def disagreement(candidate: np.ndarray, reference: np.ndarray, times: np.ndarray,
                 relative: float = FLAG_RELATIVE, floor: float = FLAG_FLOOR, probe: Probe = PROBE) -> dict:
    """Per record, |S_candidate - S_reference| / |S_reference| (norms over the 75 features),
    the records flagged (above `relative`, where the reference is at least `floor` of its
    largest record), their phases, and the whole-episode relative difference and ratio of
    the two Fisher informations."""
    a, b = np.asarray(candidate, np.float64), np.asarray(reference, np.float64)
    diff, ref = np.linalg.norm(a - b, axis=-1), np.linalg.norm(b, axis=-1)
    rel = np.where(ref > 0, diff / np.where(ref > 0, ref, 1.0), np.where(diff > 0, np.inf, 0.0))
    meaningful = ref >= floor * ref.max() if ref.max() > 0 else np.zeros_like(ref, bool)
    flagged = np.flatnonzero(meaningful & (rel > relative))
    windows = phases(probe)

    def phase_of(t):
        return next((name for name, (t0, t1) in windows.items() if t0 <= t < t1), "hold")

    return {
        "relative_per_step": [x if math.isfinite(x) else None for x in rel.tolist()],
        "flagged_steps": flagged.tolist(),
        "flagged_times_s": [float(times[i]) for i in flagged],
        "flagged_phases": sorted({phase_of(times[i]) for i in flagged}),
        "relative_total": float(np.linalg.norm(a - b) / max(np.linalg.norm(b), 1e-300)),
        "fisher_ratio": float((a * a).sum() / max((b * b).sum(), 1e-300)),
        "median_relative_meaningful": float(np.median(rel[meaningful])) if meaningful.any() else float("nan"),
    }


def difference_step_check(native: "NativeEpisodes", mode: int, phi: float, h: float, times: np.ndarray,
                          probe: Probe = PROBE) -> dict:
    """The difference step checked at one point: S from h and from h / 2 (2 more episodes)."""
    s_h, s_half = native.sensitivity(mode, phi, h), native.sensitivity(mode, phi, h / 2)
    d = disagreement(s_half, s_h, times, probe=probe)
    return {"phi": phi, "h": h, "h_half": h / 2, "relative_total": d["relative_total"],
            "fisher_ratio_half_over_h": d["fisher_ratio"], "flagged_steps": d["flagged_steps"],
            "flagged_phases": d["flagged_phases"], "fisher_h": fisher_information(s_h, 1.0)}


# -- engines -------------------------------------------------------------------------------
def config_key(*parts) -> str:
    """A short hash of everything that defines an episode (dataclasses and plain values)."""
    blob = json.dumps([dataclasses.asdict(p) if dataclasses.is_dataclass(p) else p for p in parts],
                      sort_keys=True, default=str)
    return hashlib.sha1(blob.encode()).hexdigest()[:12]


def save_npz(path: str, **arrays) -> None:
    """np.savez through a temporary file renamed into place: a killed run leaves no partial
    file under the final name."""
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".tmp-", suffix=".npz")
    os.close(fd)
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def write_json(path: str, obj) -> None:
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".tmp-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(obj, f, indent=1, allow_nan=True)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def cached(path: str, compute: Callable[[], dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The arrays in `path` if it exists (a whole file: see `save_npz`), else computed and saved."""
    if os.path.exists(path):
        with np.load(path) as f:
            return {k: f[k] for k in f.files}
    arrays = compute()
    save_npz(path, **arrays)
    return arrays


class NativeEpisodes:
    """Scripted episodes in the C engine at a given phi, cached per (mode, phi) under `root`."""

    def __init__(self, root: str | None, cable: Cable = CABLE, scene: Scene = SCENE, panda: Panda = PANDA,
                 probe: Probe = PROBE, log: Callable[[str], None] | None = None, sim=None):
        from mjx_dlo.native import NativeSimulator

        self.probe, self.log = probe, log
        # A simulator of the same settings may be shared: each one compiles its controller.
        self.sim = sim if sim is not None else NativeSimulator(cable, scene, panda, probe)
        self.root = None if root is None else os.path.join(root, f"native-{config_key(cable, scene, panda, probe)}")
        if self.root:
            os.makedirs(self.root, exist_ok=True)

    def features(self, mode: int, phi: float) -> np.ndarray:
        """(T, 75) float64 [m] of one episode at stiffness E(phi); phi may leave [0, 1] by a
        difference step (E = 9.1e3 Pa at phi = -0.02: the physics does not care)."""
        def run():
            if self.log:
                self.log(f"episode: mode {mode} at phi {phi:+.4f}")
            t0 = time.perf_counter()
            ep = self.sim.run(mode, float(stiffness_from_phi(phi)))
            if not np.isfinite(ep["features"]).all():
                raise RuntimeError(f"mode {mode} at phi {phi:.4f} went non-finite")
            return {"features": np.asarray(ep["features"], np.float64), "wall_s": np.float64(time.perf_counter() - t0)}

        if self.root is None:
            return run()["features"]
        return cached(self.path(mode, phi), run)["features"]

    def path(self, mode: int, phi: float) -> str:
        """The cache file of one episode (features and its wall time wall_s)."""
        return os.path.join(self.root, f"mode{mode}-phi{phi:+.6f}.npz")

    def sensitivity(self, mode: int, phi: float, h: float = DEFAULT_H) -> np.ndarray:
        """Central difference S (T, 75) [m per unit phi]."""
        return central_difference(self.features(mode, phi + h), self.features(mode, phi - h), h)


class TangentRollout:
    """jax.jvp of MJX scripted episodes along phi: features and d features / d phi together.

    The rollout is stepped from the host one control step at a time, as `Simulator.rollout`
    does (on XLA:CPU a scan over all control steps takes many minutes to compile), and each
    step is pushed forward with its tangent: by the chain rule the composition of the
    per-step jvps is the jvp of the whole episode. The tangent enters as d E / d phi =
    E ln(10) 2 on the state's stiffness leaf (`sim.SimState.stiffness`) and flows through
    the bending forces and every MJX step. Worlds are vmapped, one per phi.
    """

    def __init__(self, impl: str = "jax", cable: Cable = CABLE, scene: Scene = SCENE, panda: Panda = PANDA,
                 probe: Probe = PROBE):
        import jax

        from mjx_dlo.sim import Simulator, resolve_impl

        self.impl = resolve_impl(impl)
        if self.impl != "jax":
            raise InputError(f"--method jvp needs --impl jax (MJX's JAX implementation): impl {self.impl} runs "
                             "MuJoCo Warp kernels, which have no JAX derivative rules")
        self.probe = probe
        self.sim = Simulator(impl=self.impl, cable=cable, scene=scene, panda=panda, probe=probe)
        self.key = config_key("mjx", self.impl, cable, scene, panda, probe)
        sim = self.sim
        # init is pushed forward from the stiffness alone: the state's only seed of phi.
        # classic_jit: XLA:CPU's classic emitters, as for the simulator's own step (mjx_dlo._xla).
        self._init = classic_jit(jax.vmap(lambda e, de, q0, tcp0, pin: _split_jvp(
            lambda x: sim.init(x, q0, tcp0, pin), e, de), in_axes=(0, 0, None, None, None)))
        self._step = classic_jit(jax.vmap(_pushforward(sim.step), in_axes=(0, 0, None)))
        self._mark_rest = classic_jit(jax.vmap(_pushforward(sim.mark_rest)))
        self._features = classic_jit(jax.vmap(_pushforward(sim.features)))

    def run(self, mode: int, phi) -> tuple[np.ndarray, np.ndarray]:
        """features (B, T, 75) and S = d features / d phi (B, T, 75) [m per unit phi] for phi (B,)."""
        import jax.numpy as jnp

        from mjx_dlo import probes

        plan = probes.plan(mode, self.sim.cable, self.sim.scene, self.probe)
        phi = np.atleast_1d(np.asarray(phi, np.float64))
        stiffness = stiffness_from_phi(phi)
        dstiffness = stiffness * math.log(10.0) * 2.0  # d E / d phi for phi = (log10 E - 4) / 2
        e, de = jnp.asarray(stiffness, jnp.float32), jnp.asarray(dstiffness, jnp.float32)
        state, tangent = self._init(e, de, plan["q0"], plan["tcp0"], plan["pinned"])
        batch = len(phi)
        zero = jnp.zeros((batch, 4))
        state, tangent = self._mark_rest(*self._step(state, tangent, zero[0]))
        actions = jnp.asarray(plan["actions"], jnp.float32)
        feats, sens = [], []
        for k in range(actions.shape[0]):
            f, df = self._features(state, tangent)
            feats.append(np.asarray(f, np.float64))
            sens.append(np.asarray(df, np.float64))
            if k + 1 < actions.shape[0]:
                state, tangent = self._step(state, tangent, actions[k])
        return np.stack(feats, axis=1), np.stack(sens, axis=1)


def _pushforward(f):
    """(primal, tangent, *args) -> (f(primal, *args), its jvp along tangent), for f from a
    pytree with integer leaves (contact ids, step counters: no tangents) to any pytree."""

    def run(primal, tangent, *args):
        return _split_jvp(lambda p: f(p, *args), primal, tangent)

    return run


def _split_jvp(g, primal, tangent):
    """jax.jvp of g at primal along tangent, differentiating only the inexact leaves.

    An integer leaf's tangent slot carries the primal as a placeholder, in and out, so
    primal and tangent share one tree structure and jit sees no float0 arrays."""
    import jax
    import jax.numpy as jnp

    def inexact(x):
        return jnp.issubdtype(jnp.result_type(x), jnp.inexact)

    leaves, tree = jax.tree.flatten(primal)
    tleaves = jax.tree.leaves(tangent)
    mask = [inexact(x) for x in leaves]
    floats = tuple(x for x, m in zip(leaves, mask, strict=True) if m)
    dfloats = tuple(t for t, m in zip(tleaves, mask, strict=True) if m)
    out_tree = []

    def h(*fl):
        it = iter(fl)
        out = g(jax.tree.unflatten(tree, [next(it) if m else x for x, m in zip(leaves, mask, strict=True)]))
        ol, otree = jax.tree.flatten(out)
        om = [inexact(x) for x in ol]
        out_tree[:] = [otree, om]
        return [x for x, m in zip(ol, om, strict=True) if m], [x for x, m in zip(ol, om, strict=True) if not m]

    fo, dfo, ints = jax.jvp(h, floats, dfloats, has_aux=True)
    otree, om = out_tree

    def merge(fs):
        fi, ii = iter(fs), iter(ints)
        return jax.tree.unflatten(otree, [next(fi) if m else next(ii) for m in om])

    return merge(fo), merge(dfo)


# -- the study -----------------------------------------------------------------------------
METHODS = ("fd", "jvp", "both")


def phi_grid(points: int) -> np.ndarray:
    """`points` values of phi evenly over [0, 1]: a log grid of E over [1e4, 1e6] Pa."""
    if points < 2:
        raise InputError(f"--stiffness-points {points}: need at least 2")
    return np.linspace(0.0, 1.0, points)


def _mode_summary(entries: list[dict]) -> dict:
    """Over the stiffness grid (uniform in phi, so a mean over it is a mean over the
    datasets' log-uniform E): worst and mean bound, and where the information lies."""
    crb = np.array([e["crb_phi"] for e in entries])
    worst = int(np.argmax(crb))
    return {
        "worst_crb_phi": float(crb[worst]),
        "worst_at_phi": entries[worst]["phi"],
        "best_crb_phi": float(crb.min()),
        "mean_crb_phi": float(crb.mean()),
        "mean_expected_mae_bound": float(np.mean([e["expected_mae_bound"] for e in entries])),
        "phase_fraction": {k: float(np.mean([e["phase_fraction"][k] for e in entries]))
                           for k in entries[0]["phase_fraction"]},
        "information_weighted_time_s": float(np.mean([e["information_weighted_time_s"] for e in entries])),
        "rms_node_sensitivity_mm_per_0.01phi": float(np.median([e["rms_node_sensitivity_mm_per_0.01phi"]
                                                                for e in entries])),
    }


def study(out: str, modes=(1, 2, 3), method: str = "fd", points: int = 9, sigma: float = 1e-3,
          h: float = DEFAULT_H, impl: str = "auto", probe: Probe = PROBE, step_check: bool = True,
          log: Callable[[str], None] = lambda s: None) -> dict:
    """Sensitivities, Fisher information and Cramer-Rao bounds per mode over a phi grid;
    writes out/identifiability.json (after each mode, `complete` false until the last) and
    the two figures. Episodes and tangent rollouts are cached under out/cache."""
    from mjx_dlo import figures, probes

    if method not in METHODS:
        raise InputError(f"unknown method {method!r}: choose one of {', '.join(METHODS)}")
    if not (math.isfinite(sigma) and sigma > 0):
        raise InputError(f"sigma {sigma} must be a positive number")
    if not (0 < h <= 0.25):
        raise InputError(f"difference step h {h} must be in (0, 0.25]")
    grid = phi_grid(points)
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        raise InputError(f"output directory {parent} does not exist")
    cache = os.path.join(out, "cache")
    tangents = TangentRollout(impl, probe=probe) if method in ("jvp", "both") else None
    os.makedirs(cache, exist_ok=True)
    native = NativeEpisodes(cache, probe=probe, log=log) if method in ("fd", "both") else None
    times = probes.times(probe, SCENE)
    result = {
        "complete": False, "method": method, "sigma_m": sigma, "h_phi": h if native else None,
        "fd_engine": "MuJoCo C engine (mjx_dlo.native), float64" if native else None,
        "jvp_engine": f"MJX impl {tangents.impl}, float32" if tangents else None,
        "noise_model": "i.i.d. Gaussian on each of the T x 75 features", "probe": dataclasses.asdict(probe),
        "phases_s": phases(probe), "times_s": times.tolist(), "phi_grid": grid.tolist(), "modes": {},
    }
    path = os.path.join(out, "identifiability.json")
    for mode in modes:
        t0 = time.perf_counter()
        jvp_s = _jvp_sensitivities(tangents, mode, grid, cache) if tangents else None
        entries = []
        for i, phi in enumerate(grid):
            entry = {"phi": float(phi), "stiffness_pa": float(stiffness_from_phi(phi))}
            s_fd = native.sensitivity(mode, float(phi), h) if native else None
            if s_fd is not None:
                entry["fd"] = summarise(s_fd, sigma, times, probe)
            if jvp_s is not None:
                entry["jvp"] = summarise(jvp_s[i], sigma, times, probe)
            if s_fd is not None and jvp_s is not None:
                entry["jvp_vs_fd"] = disagreement(jvp_s[i], s_fd, times, probe=probe)
            primary = entry["fd"] if s_fd is not None else entry["jvp"]
            entry.update({k: v for k, v in primary.items()})
            entries.append(entry)
            log(f"mode {mode} phi {phi:.3f} (E {entry['stiffness_pa']:.3g} Pa): CRB {entry['crb_phi']:.3g}, "
                f"{time.perf_counter() - t0:.0f} s")
        report = {"points": entries, "summary": _mode_summary(entries)}
        if native and step_check and mode == modes[0]:
            # The difference step checked at one point (2 more episodes): the first mode, the
            # middle of the grid.
            mid = float(grid[len(grid) // 2])
            report["step_check"] = difference_step_check(native, mode, mid, h, times, probe)
            log(f"mode {mode} step check at phi {mid:.3f}: |S(h/2) - S(h)| / |S(h)| = "
                f"{report['step_check']['relative_total']:.3f}")
        result["modes"][str(mode)] = report
        write_json(path, result)
    result["complete"] = True
    write_json(path, result)
    figures.crb_vs_stiffness(result, os.path.join(out, "crb_vs_stiffness.png"))
    figures.information_vs_time(result, os.path.join(out, "information_vs_time.png"))
    if tangents and native:
        figures.jvp_vs_fd(result, os.path.join(out, "jvp_vs_fd.png"))
    return result


def _jvp_sensitivities(tangents: TangentRollout, mode: int, grid: np.ndarray, cache: str) -> np.ndarray:
    """S (len(grid), T, 75) by jvp; the phis not yet cached run as one vmapped batch."""
    root = os.path.join(cache, f"jvp-{tangents.key}")
    os.makedirs(root, exist_ok=True)
    paths = [os.path.join(root, f"mode{mode}-phi{phi:+.6f}.npz") for phi in grid]
    missing = [i for i, p in enumerate(paths) if not os.path.exists(p)]
    if missing:
        feats, sens = tangents.run(mode, grid[missing])
        if not (np.isfinite(feats).all() and np.isfinite(sens).all()):
            raise RuntimeError(f"mode {mode}: the tangent rollout went non-finite")
        for j, i in enumerate(missing):
            save_npz(paths[i], features=feats[j], sensitivity=sens[j])
    out = []
    for p in paths:
        with np.load(p) as f:
            out.append(f["sensitivity"])
    return np.stack(out)


def command(args) -> dict:
    """`python -m mjx_dlo identifiability`: the study, and a one-line summary per mode."""
    import sys

    from mjx_dlo.config import SHORT_PROBE

    probe = {"paper": PROBE, "short": SHORT_PROBE}[args.probe]
    result = study(args.out, modes=args.modes, method=args.method, points=args.stiffness_points,
                   sigma=args.sigma_mm * 1e-3, h=args.h, impl=args.impl, probe=probe,
                   log=lambda s: print(s, file=sys.stderr, flush=True))
    return {"out": os.path.join(args.out, "identifiability.json"), "method": args.method, "sigma_mm": args.sigma_mm,
            "modes": {m: {k: r["summary"][k] for k in ("worst_crb_phi", "mean_crb_phi", "mean_expected_mae_bound")}
                      for m, r in result["modes"].items()}}
