"""Model-based identification of the stiffness: phi by matching simulation, with an interval.

The scripted probes are open loop and every episode of a mode starts from the same state
(the same start posture and TCP, the cable straight at rest: bending forces vanish, so the
settled t = 0 nodes do not depend on E; `check_start` measures it on the data), so a
scripted trajectory is a function of phi alone, y(phi) (81 x 75 node displacements). The
estimator therefore simulates a grid of phi once per mode and probe (the library; C engine
or one vmapped MJX batch, each episode cached in a file written whole, so a killed build
resumes), and then, per observed episode y_obs:

  1. SSE(phi) = sum over the used coordinates of (y_obs - Y(phi))^2, where Y(phi) is a
     cubic spline in phi through the library, per coordinate (`Library`);
  2. the global minimum over a dense phi grid, refined by a bounded Brent search between
     the dense neighbours of the best point (`estimate`);
  3. a 95 % profile-likelihood interval under i.i.d. Gaussian node noise of sigma:
     {phi in [0, 1] : SSE(phi) - SSE_min <= chi2_1(0.95) sigma^2}, its connected part
     around phi_hat, end points by Brent's root finding; and beside it the Laplace interval
     phi_hat +- 1.96 sigma / |dY/dphi| (the Fisher information of the spline's slope). The
     Laplace interval replaces the profile one only where the profile is degenerate: the
     SSE did not rise above the threshold on either side within [0, 1] although the slope
     says it should, i.e. the profile carries no shape the spline can resolve.

sigma is the noise the observations were given (--noise-mm); with none it is estimated from
the residual, sqrt(SSE_min / (n - 1)), floored at `Identification.sigma_floor`. Missing
(occluded) nodes are simply left out of the residual: their coordinates get weight 0.

`python -m mjx_dlo identify` runs it on a dataset or an episode file (`command`), and
`python -m mjx_dlo robustness` under noise and occlusion beside learned estimators
(`robustness`).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable

import numpy as np

from mjx_dlo import identifiability as ident
from mjx_dlo.config import (CABLE, FEATURES_DIM, IDENTIFICATION, MODES, PANDA, PROBE, SCENE, SHORT_PROBE,
                            Identification, Probe, stiffness_from_phi)
from mjx_dlo.errors import DataError, InputError

NODES = len(CABLE.tracked_vertices)
PROBES = {"paper": PROBE, "short": SHORT_PROBE}
IMPLS = ("native", "auto", "jax", "warp")


# -- the library and the estimator ---------------------------------------------------------
class Library:
    """Trajectories Y (G, T, D) simulated at a phi grid (G,), and a cubic spline through them
    in phi (not-a-knot, per coordinate): the model y(phi) between the grid points."""

    def __init__(self, phi: np.ndarray, trajectories: np.ndarray, config: Identification = IDENTIFICATION,
                 info: dict | None = None):
        from scipy.interpolate import CubicSpline

        phi = np.asarray(phi, np.float64)
        y = np.asarray(trajectories, np.float64)
        if phi.ndim != 1 or len(phi) < 4 or np.any(np.diff(phi) <= 0):
            raise InputError("a library needs at least 4 strictly increasing phi points")
        if y.shape[0] != len(phi) or y.ndim != 3 or not np.isfinite(y).all():
            raise InputError(f"library trajectories of shape {y.shape} do not match {len(phi)} finite episodes")
        self.phi, self.trajectories, self.config, self.info = phi, y, config, dict(info or {})
        self.shape = y.shape[1:]
        self.spline = CubicSpline(phi, y.reshape(len(phi), -1), axis=0)
        self.slope = self.spline.derivative()
        self.dense_phi = np.linspace(phi[0], phi[-1], config.dense_points)
        self.dense = self.spline(self.dense_phi)  # (P, T * D)

    def at(self, phi: float) -> np.ndarray:
        """Y(phi) flattened (T * D,)."""
        return self.spline(float(phi))


def node_mask(missing_nodes, steps: int) -> np.ndarray:
    """Weights (T * D,) that drop every coordinate of the given tracked nodes at every record."""
    w = np.ones((steps, NODES, 3))
    w[:, list(missing_nodes), :] = 0.0
    return w.reshape(-1)


def estimate(library: Library, observed: np.ndarray, sigma: float | None = None,
             weights: np.ndarray | None = None) -> dict:
    """phi_hat, its 95 % profile-likelihood and Laplace intervals for one observed episode
    (T, D) [m]; sigma [m] of the node noise (None: estimated from the residual); weights
    (T * D,) of 0 or 1 (0: an occluded coordinate, left out)."""
    from scipy.optimize import brentq, minimize_scalar

    cfg = library.config
    t0 = time.perf_counter()
    y = np.asarray(observed, np.float64).reshape(-1)
    if y.shape[0] != library.dense.shape[1]:
        raise InputError(f"an observed episode of {y.shape[0]} values does not match the library's "
                         f"{library.shape} trajectories")
    w = np.ones_like(y) if weights is None else np.asarray(weights, np.float64).reshape(-1)
    used = float(w.sum())
    if used < 2:
        raise InputError("every coordinate is masked: nothing to match")

    def sse(phi: float) -> float:
        r = (y - library.at(phi)) * w
        return float(r @ r)

    dense_sse = (((library.dense - y) * w) ** 2).sum(axis=1)
    i = int(np.argmin(dense_sse))
    grid = library.dense_phi
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    refined = minimize_scalar(sse, bounds=(lo, hi), method="bounded", options={"xatol": cfg.phi_tol})
    phi_hat, sse_min = (float(refined.x), float(refined.fun)) if refined.fun <= dense_sse[i] else \
        (float(grid[i]), float(dense_sse[i]))
    sigma_hat = math.sqrt(sse_min / max(used - 1.0, 1.0))
    s = float(sigma) if sigma else max(sigma_hat, cfg.sigma_floor)
    threshold = sse_min + cfg.chi2_1dof * s * s

    def end(direction: int) -> tuple[float, bool]:
        """The interval's end below (-1) or above (+1) phi_hat; True where clipped to the grid."""
        order = np.flatnonzero(grid < phi_hat)[::-1] if direction < 0 else np.flatnonzero(grid > phi_hat)
        inside = phi_hat
        for j in order:
            if dense_sse[j] > threshold:
                a, b = sorted((float(grid[j]), inside))
                return float(brentq(lambda p: sse(p) - threshold, a, b, xtol=cfg.phi_tol)), False
            inside = float(grid[j])
        return float(grid[0] if direction < 0 else grid[-1]), True

    (lower, clip_lo), (upper, clip_hi) = end(-1), end(+1)
    slope = library.slope(phi_hat) * w
    fisher = float(slope @ slope) / (s * s)
    half = math.sqrt(cfg.chi2_1dof / fisher) if fisher > 0 else math.inf
    laplace = [max(phi_hat - half, float(grid[0])), min(phi_hat + half, float(grid[-1]))]
    degenerate = clip_lo and clip_hi and (laplace[1] - laplace[0]) < 0.5 * (grid[-1] - grid[0])
    interval = laplace if degenerate else [lower, upper]
    return {
        "phi_hat": phi_hat, "stiffness_hat_pa": float(stiffness_from_phi(phi_hat)),
        "interval": interval, "interval_method": "laplace" if degenerate else "profile",
        "profile_interval": [lower, upper], "clipped": [bool(clip_lo), bool(clip_hi)],
        "laplace_interval": laplace, "stiffness_interval_pa": [float(stiffness_from_phi(p)) for p in interval],
        "sse_min": sse_min, "sigma_m": s, "sigma_hat_m": sigma_hat, "sigma_given": bool(sigma),
        "crb_phi": ident.cramer_rao(fisher), "coordinates_used": int(used),
        "wall_s": time.perf_counter() - t0,
    }


def summary(estimates: list[dict]) -> dict:
    """MAE, RMSE and coverage on phi over the episodes that know their phi, interval width,
    time per estimate, and the Cramer-Rao bound of the library's slope at each phi_hat."""
    known = [e for e in estimates if e.get("phi_true") is not None]
    out = {"episodes": len(estimates), "with_truth": len(known),
           "mean_interval_width": float(np.mean([e["interval"][1] - e["interval"][0] for e in estimates])),
           "mean_laplace_width": float(np.mean([e["laplace_interval"][1] - e["laplace_interval"][0]
                                                for e in estimates])),
           "intervals_by_laplace": sum(e["interval_method"] == "laplace" for e in estimates),
           "mean_crb_phi": float(np.mean([e["crb_phi"] for e in estimates])),
           "mean_s_per_estimate": float(np.mean([e["wall_s"] for e in estimates])),
           "mean_sigma_m": float(np.mean([e["sigma_m"] for e in estimates]))}
    out["expected_mae_bound"] = float(ident.expected_mae(out["mean_crb_phi"]))
    if known:
        err = np.array([e["phi_hat"] - e["phi_true"] for e in known])
        out.update(mae_phi=float(np.abs(err).mean()), rmse_phi=float(np.sqrt((err**2).mean())),
                   max_abs_error_phi=float(np.abs(err).max()),
                   coverage=float(np.mean([e["interval"][0] <= e["phi_true"] <= e["interval"][1] for e in known])),
                   laplace_coverage=float(np.mean([e["laplace_interval"][0] <= e["phi_true"] <= e["laplace_interval"][1]
                                                   for e in known])))
    return out


def library_bounds(library: Library, sigma: float) -> dict:
    """The Cramer-Rao bound on phi at the library's interior grid points under node noise of
    sigma [m], from `identifiability`'s central difference over the neighbouring grid points
    (a step of the grid spacing) and from the spline's slope; their means over the grid."""
    y = library.trajectories.reshape(len(library.phi), -1)
    fd, spline = [], []
    for i in range(1, len(library.phi) - 1):
        h = 0.5 * (library.phi[i + 1] - library.phi[i - 1])
        fd.append(ident.cramer_rao(ident.fisher_information(ident.central_difference(y[i + 1], y[i - 1], h)[None],
                                                            sigma)))
        spline.append(ident.cramer_rao(ident.fisher_information(library.slope(library.phi[i])[None], sigma)))
    return {"sigma_m": sigma, "phi": library.phi[1:-1].tolist(), "crb_phi_fd": fd, "crb_phi_spline": spline,
            "mean_crb_phi_fd": float(np.mean(fd)), "worst_crb_phi_fd": float(np.max(fd)),
            "expected_mae_bound_fd": float(ident.expected_mae(float(np.mean(fd))))}


# -- building the library ------------------------------------------------------------------
def library_root(root: str, impl: str, probe: Probe) -> str:
    """Where the library's episodes of one engine and probe live (keyed by every setting)."""
    if impl == "native":
        return os.path.join(root, f"native-{ident.config_key(CABLE, SCENE, PANDA, probe)}")
    return os.path.join(root, f"mjx-{impl}-{ident.config_key('mjx', impl, CABLE, SCENE, PANDA, probe)}")


def build_library(root: str, mode: int, points: int = IDENTIFICATION.grid_points, impl: str = "native",
                  probe: Probe = PROBE, config: Identification = IDENTIFICATION,
                  log: Callable[[str], None] = lambda s: None) -> Library:
    """The library of one mode: `points` episodes evenly in phi, simulated once and cached
    under `root` (C engine one at a time; MJX as one vmapped batch of the missing ones)."""
    grid = ident.phi_grid(points)
    if points < 4:
        raise InputError(f"--grid-points {points}: the cubic spline needs at least 4")
    t0 = time.perf_counter()
    if impl == "native":
        engine = ident.NativeEpisodes(root, probe=probe, log=log, sim=native_simulator(probe))
        feats = [engine.features(mode, float(p)) for p in grid]
        wall = []
        for p in grid:
            with np.load(engine.path(mode, float(p))) as f:
                wall.append(float(f["wall_s"]))
        folder, resolved = engine.root, "native"
    else:
        from mjx_dlo.sim import resolve_impl

        resolved = resolve_impl(impl)
        folder = library_root(root, resolved, probe)
        feats, wall = _mjx_library(folder, resolved, mode, grid, probe, log)
    info = {"mode": mode, "impl": resolved, "points": points, "folder": os.path.abspath(folder),
            "probe": dataclasses.asdict(probe), "episode_s": float(np.sum(wall)),
            "this_run_s": time.perf_counter() - t0}
    log(f"library: mode {mode}, {points} episodes ({resolved}), {info['episode_s']:.1f} s of simulation "
        f"(this run {info['this_run_s']:.1f} s)")
    return Library(grid, np.stack(feats), config, info)


def _mjx_library(folder: str, impl: str, mode: int, grid: np.ndarray, probe: Probe,
                 log: Callable[[str], None]) -> tuple[list[np.ndarray], list[float]]:
    """MJX episodes of the grid; the phis not yet cached run as one vmapped batch, then each is
    saved whole (the batch's wall time shared out evenly)."""
    from mjx_dlo import probes
    from mjx_dlo.sim import Simulator

    os.makedirs(folder, exist_ok=True)
    paths = [os.path.join(folder, f"mode{mode}-phi{p:+.6f}.npz") for p in grid]
    missing = [i for i, p in enumerate(paths) if not os.path.exists(p)]
    if missing:
        log(f"library: {len(missing)} MJX episodes ({impl}) in one batch")
        t0 = time.perf_counter()
        sim = Simulator(impl=impl, probe=probe, nworld=len(missing))
        out = sim.rollout(stiffness_from_phi(grid[missing]), **probes.plan(mode, probe=probe))
        feats = np.asarray(out["features"], np.float64)
        if not np.isfinite(feats).all():
            raise RuntimeError(f"mode {mode}: the MJX library went non-finite")
        each = (time.perf_counter() - t0) / len(missing)
        for j, i in enumerate(missing):
            ident.save_npz(paths[i], features=feats[j], wall_s=np.float64(each))
    feats, wall = [], []
    for p in paths:
        with np.load(p) as f:
            feats.append(f["features"])
            wall.append(float(f["wall_s"]))
    return feats, wall


_NATIVE: dict = {}


def native_simulator(probe: Probe = PROBE):
    """One C-engine simulator per probe for the process: its controller compiles once."""
    if probe not in _NATIVE:
        from mjx_dlo.native import NativeSimulator

        _NATIVE[probe] = NativeSimulator(probe=probe)
    return _NATIVE[probe]


def start_nodes(mode: int, probe: Probe = PROBE) -> np.ndarray:
    """The tracked nodes at t = 0 of the library's episodes (25, 3) [m]: one C-engine reset
    (a settle step) at mid-range stiffness."""
    from mjx_dlo import probes

    plan = probes.plan(mode, probe=probe)
    _, ctl = native_simulator(probe).reset(float(stiffness_from_phi(0.5)), plan["q0"], plan["tcp0"],
                                                 bool(plan["pinned"]))
    return np.asarray(ctl["rest"], np.float64)


def check_start(nodes0: np.ndarray | None, reference: np.ndarray | None,
                config: Identification = IDENTIFICATION) -> dict:
    """The observed episodes' start states against each other and the library's: the spread
    [m] of their t = 0 nodes; DataError where it exceeds `max_nodes0_spread` (the library
    assumes one start state, and a scripted probe from another start is another trajectory)."""
    if nodes0 is None:
        return {"nodes0_known": False}
    n0 = np.asarray(nodes0, np.float64).reshape(-1, NODES, 3)
    spread = float(np.abs(n0 - n0[0]).max())
    out = {"nodes0_known": True, "nodes0_spread_m": spread}
    if reference is not None:
        out["nodes0_vs_library_m"] = float(np.abs(n0 - reference[None]).max())
    worst = max(spread, out.get("nodes0_vs_library_m", 0.0))
    if worst > config.max_nodes0_spread:
        raise DataError(f"the episodes' start states differ by {worst * 1e3:.2f} mm (from each other or the "
                        f"library's), more than {config.max_nodes0_spread * 1e3:g} mm: the library assumes one")
    return out


# -- observations --------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Observations:
    """Observed episodes of one mode: features (n, T, 75) [m], with phi where it is known."""

    features: np.ndarray
    mode: int
    phi: np.ndarray | None
    nodes0: np.ndarray | None
    source: dict


def observations(data_dir: str | None = None, episode: str | None = None, episodes: int | None = None,
                 mode: int | None = None, probe: Probe = PROBE) -> Observations:
    """A dataset directory (`data.load`) or one episode file (`simulate`'s npz), checked: the
    probe's number of records, 75 features, finite values, one mode."""
    from mjx_dlo import data

    if (data_dir is None) == (episode is None):
        raise InputError("give one of --data DIR or --episode FILE")
    if data_dir is not None:
        ds = data.load(data_dir, episodes)
        if ds.meta["mode"] not in MODES:
            raise DataError(f"{data_dir} holds episodes of a {ds.meta['mode']} probe: model-based identification "
                            f"and its library take modes {', '.join(map(str, MODES))}")
        if mode is not None and mode != ds.meta["mode"]:
            raise DataError(f"--mode {mode} but {data_dir} holds mode {ds.meta['mode']}")
        theirs = ds.meta.get("identity", {}).get("physics", {}).get("probe", {})
        ours = dataclasses.asdict(probe) | {"steps": probe.steps}
        if theirs and json_equal(theirs, ours) is False:
            raise DataError(f"{data_dir} was recorded with another probe than the library's (--probe)")
        obs = Observations(ds.features.astype(np.float64), int(ds.meta["mode"]), ds.phi.astype(np.float64),
                           ds.nodes0, {"data": os.path.abspath(data_dir), "impl": ds.meta.get("impl"),
                                       "episode_ids": ds.episode.tolist()})
    else:
        if not os.path.isfile(episode):
            raise DataError(f"no episode file at {episode}")
        try:
            with np.load(episode, allow_pickle=False) as f:
                z = {k: f[k] for k in f.files}
        except Exception as e:  # a truncated or foreign file: say which
            raise DataError(f"{episode} is not a readable npz ({type(e).__name__})") from None
        if "features" not in z:
            raise DataError(f"{episode} has no 'features' array")
        file_mode = int(z["mode"]) if "mode" in z else None
        if file_mode is not None and mode is not None and file_mode != mode:
            raise DataError(f"--mode {mode} but {episode} is an episode of mode {file_mode}")
        if file_mode is None and mode is None:
            raise DataError(f"{episode} does not say its mode: give --mode")
        phi = np.array([float(z["phi"])]) if "phi" in z else None
        obs = Observations(np.asarray(z["features"], np.float64)[None], file_mode or mode, phi,
                           z["nodes0"][None] if "nodes0" in z else None, {"episode": os.path.abspath(episode)})
    want = (probe.steps, FEATURES_DIM)
    if obs.features.shape[1:] != want:
        raise DataError(f"features of shape {obs.features.shape[1:]} per episode, expected {want} for this probe")
    if not np.isfinite(obs.features).all():
        raise DataError("the observed features contain NaN or inf")
    return obs


def json_equal(a, b) -> bool:
    """Equality after a JSON round trip (tuples against lists)."""
    import json

    return json.loads(json.dumps(a)) == json.loads(json.dumps(b))


def occlusion(key, episodes: int, missing: int) -> np.ndarray:
    """Per episode, which `missing` of the 25 tracked nodes are occluded (n, missing), drawn
    without replacement from jax.random keys folded per episode."""
    import jax

    if not 0 <= missing < NODES - 1:
        raise InputError(f"--missing {missing}: between 0 and {NODES - 2} of the {NODES} nodes")
    if missing == 0:
        return np.zeros((episodes, 0), np.int64)
    pick = jax.vmap(lambda i: jax.random.choice(jax.random.fold_in(key, i), NODES, (missing,), replace=False))
    return np.sort(np.asarray(pick(np.arange(episodes))), axis=1)


def noisy(features: np.ndarray, noise_mm: float, seed: int) -> np.ndarray:
    """The observations with Gaussian node noise of noise_mm [mm] (`cli.add_tracking_noise`)."""
    from mjx_dlo.cli import add_tracking_noise

    return np.asarray(add_tracking_noise(features, noise_mm * 1e-3, seed), np.float64)


def identify(library: Library, obs: Observations, noise_mm: float, seed: int = 0, missing: int = 0,
             sigma_known: bool = True) -> list[dict]:
    """Every observed episode through `estimate`, with noise of noise_mm added (seeded) and
    `missing` random nodes occluded per episode; sigma given as the noise (unless 0 or not
    `sigma_known`: then estimated)."""
    import jax

    if library.info.get("mode") is not None and library.info["mode"] != obs.mode:
        raise InputError(f"library of mode {library.info['mode']}, observations of mode {obs.mode}")
    feats = noisy(obs.features, noise_mm, seed)
    hidden = occlusion(jax.random.fold_in(jax.random.key(seed), 1), len(feats), missing)
    out = []
    for i, y in enumerate(feats):
        e = estimate(library, y, noise_mm * 1e-3 if (noise_mm > 0 and sigma_known) else None,
                     node_mask(hidden[i], y.shape[0]) if missing else None)
        e["index"] = i
        e["missing_nodes"] = hidden[i].tolist()
        e["phi_true"] = None if obs.phi is None else float(obs.phi[i])
        e["stiffness_true_pa"] = None if obs.phi is None else float(stiffness_from_phi(obs.phi[i]))
        out.append(e)
    return out


def command(args) -> dict:
    """`python -m mjx_dlo identify`: estimates, their summary, and --out JSON."""
    import sys

    from mjx_dlo.cli import _output

    if not (math.isfinite(args.noise_mm) and args.noise_mm >= 0):
        raise InputError(f"--noise-mm {args.noise_mm} must be a non-negative number")
    if not 0 <= args.missing < NODES - 1:
        raise InputError(f"--missing {args.missing}: between 0 and {NODES - 2} of the {NODES} nodes")
    out = _output(args.out, ".json") if args.out else None
    probe = PROBES[args.probe]
    obs = observations(args.data, args.episode, args.episodes, args.mode, probe)
    start = check_start(obs.nodes0, start_nodes(obs.mode, probe) if obs.nodes0 is not None else None)

    def log(s):
        print(s, file=sys.stderr, flush=True)

    library = build_library(args.library, obs.mode, args.grid_points, args.impl, probe, log=log)
    t0 = time.perf_counter()
    estimates = identify(library, obs, args.noise_mm, args.seed, args.missing)
    result = {"command": "identify", "mode": obs.mode, "noise_mm": args.noise_mm, "seed": args.seed,
              "missing_nodes": args.missing, "probe": args.probe, "observations": obs.source, "start_state": start,
              "library": library.info | {"phi_grid": library.phi.tolist()},
              "config": dataclasses.asdict(IDENTIFICATION),
              "bounds": library_bounds(library, args.noise_mm * 1e-3 if args.noise_mm > 0 else 1e-3),
              "summary": summary(estimates) | {"estimation_s": time.perf_counter() - t0,
                                               "library_build_s": library.info["episode_s"]},
              "episodes": estimates}
    if out:
        ident.write_json(out, result)
    return {"out": out, "mode": obs.mode, "noise_mm": args.noise_mm, **result["summary"],
            "mean_crb_phi_fd": result["bounds"]["mean_crb_phi_fd"], "crb_sigma_m": result["bounds"]["sigma_m"]}


# -- noise and occlusion -------------------------------------------------------------------
def interpolate_missing(features: np.ndarray, missing_nodes: np.ndarray) -> np.ndarray:
    """Occluded nodes filled by linear interpolation along the cable between the nearest seen
    nodes (an end node by its nearest seen neighbour), per record and axis: what a learned
    estimator, which needs all 75 inputs, is given in place of the hidden nodes."""
    f = np.array(features, np.float64, copy=True)
    steps = f.shape[-2]
    nodes = f.reshape(*f.shape[:-1], NODES, 3)
    flat = nodes.reshape(-1, steps, NODES, 3)
    hidden = np.asarray(missing_nodes).reshape(len(flat), -1)
    index = np.arange(NODES)
    for e in range(len(flat)):
        if hidden.shape[1] == 0:
            continue
        seen = np.setdiff1d(index, hidden[e])
        for t in range(steps):
            for a in range(3):
                flat[e, t, hidden[e], a] = np.interp(hidden[e], seen, flat[e, t, seen, a])
    return flat.reshape(f.shape)


def robustness(library: Library, obs: Observations, noise_levels, missing_levels, seed: int = 0,
               learned: dict[str, Callable[[np.ndarray], np.ndarray]] | None = None) -> dict:
    """MAE / RMSE on phi of the model-based estimator (and coverage) and of each learned one
    (name -> features (n, T, 75) -> phi (n,)) at every noise level [mm] x number of missing
    nodes; the same noisy, occluded observations for all estimators of a cell, and one noise
    draw (scaled by the level) for every cell, so that cells differ only by what they vary."""
    import jax

    if obs.phi is None:
        raise InputError("robustness needs observations that know their phi (a dataset)")
    rows = []
    for k in missing_levels:
        for noise in noise_levels:
            cell_seed = seed  # common random numbers: one noise draw (scaled) and one occlusion per K
            est = identify(library, obs, noise, cell_seed, k)
            s = summary(est)
            rows.append({"estimator": "model-based", "noise_mm": noise, "missing": k, "mae_phi": s["mae_phi"],
                         "rmse_phi": s["rmse_phi"], "coverage": s["coverage"],
                         "mean_interval_width": s["mean_interval_width"], "s_per_estimate": s["mean_s_per_estimate"],
                         "n": s["with_truth"], "missing_nodes": "excluded from the residual"})
            if learned:
                feats = noisy(obs.features, noise, cell_seed)
                hidden = occlusion(jax.random.fold_in(jax.random.key(cell_seed), 1), len(feats), k)
                filled = interpolate_missing(feats, hidden) if k else feats
                for name, predict in learned.items():
                    t0 = time.perf_counter()
                    pred = np.asarray(predict(filled.astype(np.float32)), np.float64)
                    err = pred - obs.phi
                    rows.append({"estimator": name, "noise_mm": noise, "missing": k,
                                 "mae_phi": float(np.abs(err).mean()), "rmse_phi": float(np.sqrt((err**2).mean())),
                                 "coverage": None, "mean_interval_width": None,
                                 "s_per_estimate": (time.perf_counter() - t0) / len(err), "n": len(err),
                                 "missing_nodes": "filled by linear interpolation along the cable"})
    return {"rows": rows}


def table_markdown(rows: list[dict]) -> str:
    """The robustness rows as one markdown table."""
    head = "| estimator | missing nodes | noise [mm] | MAE phi | RMSE phi | 95 % coverage | mean width | s / estimate | n |"
    lines = [head, "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        cov = "" if r["coverage"] is None else f"{r['coverage']:.2f}"
        width = "" if r["mean_interval_width"] is None else f"{r['mean_interval_width']:.2g}"
        lines.append(f"| {r['estimator']} | {r['missing']} | {r['noise_mm']:g} | {r['mae_phi']:.2g} | "
                     f"{r['rmse_phi']:.2g} | {cov} | {width} | {r['s_per_estimate']:.3g} | {r['n']} |")
    return "\n".join(lines) + "\n"


def learned_estimators(runs: list[str]) -> dict[str, Callable[[np.ndarray], np.ndarray]]:
    """The 1D CNN of each train.py modes run, as features -> phi (`supervised.predict`)."""
    from mjx_dlo import supervised

    out = {}
    for run in runs:
        loaded = supervised.load_run(run)
        name = f"1D CNN ({os.path.basename(os.path.normpath(run))}, mode {loaded['spec']['mode']})"
        out[name] = (lambda x, lo=loaded: supervised.predict(lo["model"], lo["variables"], lo["norm"], x))
        out[name].mode = loaded["spec"]["mode"]
    return out


def supervised_spec(run: str) -> dict:
    from mjx_dlo import supervised

    return supervised.load_run(run)["spec"]


def held_out(data_dir: str, spec: dict, episodes: int | None, probe: Probe) -> Observations:
    """The test split of a train.py modes run (`data.split` of its episodes by its seed) of
    the dataset it was trained on: the episodes none of its estimators saw (the first
    `episodes` of them)."""
    from mjx_dlo import data

    obs = observations(data_dir, None, int(spec["episodes"]), None, probe)
    ours = data.load(data_dir, int(spec["episodes"])).meta["identity"]
    if spec.get("data_identity") != ours:
        raise DataError(f"{data_dir} is not the dataset the run was trained on")
    test = data.split(int(spec["episodes"]), int(spec["train"]["seed"]))["test"][:episodes]
    source = dict(obs.source, episode_ids=[obs.source["episode_ids"][i] for i in test], split="test")
    return Observations(obs.features[test], obs.mode, obs.phi[test], obs.nodes0[test], source)


def robustness_command(args) -> dict:
    """`python -m mjx_dlo robustness`: the table (markdown and JSON) and the figure in --out."""
    import sys

    from mjx_dlo import figures

    for noise in args.noise_mm:
        if not (math.isfinite(noise) and noise >= 0):
            raise InputError(f"--noise-mm {noise} must be non-negative numbers")
    parent = os.path.dirname(os.path.abspath(args.out))
    if not os.path.isdir(parent):
        raise InputError(f"output directory {parent} does not exist")
    probe = PROBES[args.probe]
    learned = learned_estimators(args.run or [])
    if args.held_out:
        if not args.run:
            raise InputError("--held-out takes the test split of the first --run: give one")
        obs = held_out(args.data, supervised_spec(args.run[0]), args.episodes, probe)
    else:
        obs = observations(args.data, None, args.episodes, None, probe)
    if obs.phi is None:
        raise InputError("robustness needs a dataset with known phi")
    for k in args.missing:
        if not 0 <= k < NODES - 1:
            raise InputError(f"--missing {k}: between 0 and {NODES - 2} of the {NODES} nodes")
    for name, f in learned.items():
        if f.mode != obs.mode:
            raise InputError(f"{name} was trained on mode {f.mode}, the data is mode {obs.mode}")
    start = check_start(obs.nodes0, start_nodes(obs.mode, probe) if obs.nodes0 is not None else None)
    library = build_library(args.library, obs.mode, args.grid_points, args.impl, probe,
                            log=lambda s: print(s, file=sys.stderr, flush=True))
    result = robustness(library, obs, args.noise_mm, args.missing, args.seed, learned)
    result.update(mode=obs.mode, observations=obs.source, start_state=start, seed=args.seed,
                  library=library.info, noise_model="i.i.d. Gaussian on every node coordinate (cli.add_tracking_noise)",
                  occlusion_model="K of the 25 tracked nodes hidden at every record, drawn per episode (jax.random)")
    os.makedirs(args.out, exist_ok=True)
    ident.write_json(os.path.join(args.out, "robustness.json"), result)
    md = table_markdown(result["rows"])
    with open(os.path.join(args.out, ".tmp-robustness.md"), "w") as f:
        f.write(md)
    os.replace(os.path.join(args.out, ".tmp-robustness.md"), os.path.join(args.out, "robustness.md"))
    figures.mae_vs_noise(result["rows"], os.path.join(args.out, "mae_vs_noise.png"))
    return {"out": args.out, "mode": obs.mode, "rows": [{k: r[k] for k in ("estimator", "noise_mm", "missing",
                                                                          "mae_phi", "coverage")}
                                                       for r in result["rows"]]}

