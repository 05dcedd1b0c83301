"""Recorded node tracks of a real cable -> the model's 75-D features -> E with an uncertainty.

`python eval.py RUN --tracks FILE [--mode M] [--noise-mm S] [--bootstrap B] [--seed K]`.

Schema (README, "Real cables"): positions of N >= 5 tracked points along the cable over time,
in metres, in the robot base frame of the model (the cable lying along y, the drag along +x,
z up), ordered from the cable's -y end (the model's vertex 0: Mode 1's pinned end, the end
nearer Mode 3's grasp), with timestamps in seconds at any rate; the first frame is the probe's
t = 0 and at least the probe's 8 s must follow.

- NPZ: `t` (T,) and `points` (T, N, 3).
- CSV: a header `t,point,x,y,z` and one row per point per frame (point = 0..N-1 along the
  cable), in any row order.

Handling: a frame with any non-finite coordinate is dropped; gaps (between kept frames) up to
`MAX_GAP_S` are bridged by the cubic interpolation in time, longer ones are an error; frames
after the probe's 8 s are ignored. The points are taken as material points (markers): each
keeps its arc-length fraction of the first frame, every frame is resampled at the 25 nodes'
fractions (a cubic spline along the cable), then each node in time at the model's 10 Hz, 81
records; features are displacements from t = 0, node-major, as `sim.deformation` writes them.
"""

from __future__ import annotations

import csv
import math
import os

import numpy as np

from mjx_dlo.config import CABLE, PROBE, SCENE, stiffness_from_phi
from mjx_dlo.errors import InputError

MIN_POINTS = 5
MAX_GAP_S = 0.5
"""Longest hole in time (dropped frames) bridged by interpolation: a quarter of the 2 s drag
phase's minimum-jerk time scale would already bend the estimate, so no more."""
LENGTH_TOLERANCE = 0.2
"""The tracked cable's length at t = 0 may differ from the model's 0.96 m by this fraction
(chords of sparse points, a cable that is not straight); more is another cable or other units."""
NODES = len(CABLE.tracked_vertices)


class TrackError(InputError):
    """Tracks that cannot be what the schema describes."""


def load(path: str) -> tuple[np.ndarray, np.ndarray]:
    """(t (T,), points (T, N, 3)) from an NPZ or CSV file, shapes checked."""
    if not os.path.isfile(path):
        raise TrackError(f"{path} is not a file")
    ext = os.path.splitext(path)[1].lower()
    if ext == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                if "t" not in z.files or "points" not in z.files:
                    raise TrackError(f"{path} needs arrays `t` (T,) [s] and `points` (T, N, 3) [m]; it has "
                                     f"{', '.join(z.files) or 'none'}")
                t, points = np.asarray(z["t"], np.float64), np.asarray(z["points"], np.float64)
        except TrackError:
            raise
        except (OSError, ValueError) as e:
            raise TrackError(f"{path} cannot be read as NPZ ({type(e).__name__})") from None
    elif ext == ".csv":
        t, points = _read_csv(path)
    else:
        raise TrackError(f"{path}: tracks are .npz or .csv files")
    if t.ndim != 1 or points.ndim != 3 or points.shape[0] != t.shape[0] or points.shape[2] != 3:
        raise TrackError(f"tracks need t (T,) and points (T, N, 3); got t {t.shape} and points {points.shape}")
    if points.shape[1] < MIN_POINTS:
        raise TrackError(f"{points.shape[1]} tracked points: at least {MIN_POINTS} along the cable are needed")
    if len(t) < 4:
        raise TrackError(f"{len(t)} frames: at least 4 are needed")
    return t, points


def _read_csv(path: str) -> tuple[np.ndarray, np.ndarray]:
    try:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or not {"t", "point", "x", "y", "z"} <= set(reader.fieldnames):
                raise TrackError(f"{path}: the CSV header must name t, point, x, y, z; it is {reader.fieldnames}")
            rows = [(float(r["t"]), int(r["point"]), float(r["x"]), float(r["y"]), float(r["z"])) for r in reader]
    except (OSError, UnicodeDecodeError) as e:
        raise TrackError(f"{path} cannot be read ({type(e).__name__})") from None
    except (TypeError, ValueError) as e:
        raise TrackError(f"{path}: a row is not t (number), point (integer), x, y, z (numbers): {e}") from None
    if not rows:
        raise TrackError(f"{path} has no rows")
    a = np.array(rows)
    times, frame = np.unique(a[:, 0], return_inverse=True)
    ids = a[:, 1].astype(int)
    n = ids.max() + 1
    if ids.min() < 0 or len(np.unique(ids)) != n:
        raise TrackError(f"{path}: points must be numbered 0..N-1 along the cable")
    points = np.full((len(times), n, 3), np.nan)
    count = np.zeros((len(times), n), int)
    np.add.at(count, (frame, ids), 1)
    if count.max() > 1:
        raise TrackError(f"{path}: a point appears twice in one frame")
    points[frame, ids] = a[:, 2:]  # a missing (frame, point) row stays NaN: the frame is dropped
    return times, points


def clean(t: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
    """Drops non-finite frames, checks time order, gaps, duration, units and orientation."""
    if not np.isfinite(t).all():
        raise TrackError("a timestamp is not finite")
    if np.any(np.diff(t) <= 0):
        raise TrackError("timestamps must increase strictly (one frame per time)")
    ok = np.isfinite(points).all(axis=(1, 2))
    if not ok[0]:
        raise TrackError("the first frame (the probe's t = 0, the reference of every displacement) has "
                         "non-finite coordinates")
    dropped = int((~ok).sum())
    t, points = t[ok] - t[0], points[ok]
    duration = PROBE.duration
    if t[-1] < duration - 0.5 / SCENE.control_hz:
        raise TrackError(f"the tracks cover {t[-1]:.2f} s after the first frame; the probe lasts {duration:g} s")
    keep = t <= duration + 1.0  # a little beyond 8 s for the spline's last interval
    t, points = t[keep], points[keep]
    gaps = np.diff(t)
    if gaps.max() > MAX_GAP_S:
        k = int(np.argmax(gaps))
        raise TrackError(f"a gap of {gaps[k]:.2f} s in the tracks (from t = {t[k]:.2f} s): at most {MAX_GAP_S} s "
                         "is interpolated")
    length = float(np.linalg.norm(np.diff(points[0], axis=0), axis=-1).sum())
    if abs(length / CABLE.length - 1) > LENGTH_TOLERANCE:
        raise TrackError(f"the tracked cable is {length:.4g} long at t = 0, the model's {CABLE.length} m; "
                         "coordinates must be metres and span the whole cable")
    chord = points[0, -1] - points[0, 0]
    if chord[1] < 0.8 * np.linalg.norm(chord):
        raise TrackError("at t = 0 the points must run along +y of the robot base frame (the model's cable lies "
                         "along y, first point at its -y end, vertex 0); reorder or transform them")
    rate = (len(t) - 1) / t[-1]
    return t, points, {"frames_dropped": dropped, "largest_gap_s": float(gaps.max()), "rate_hz": float(rate),
                       "points": int(points.shape[1]), "length_m": length}


def along_cable(points: np.ndarray, nodes: int = NODES) -> np.ndarray:
    """(T, N, 3) -> (T, nodes, 3) at `nodes` equal fractions of the cable's length.

    The tracked points are material points (markers: the same bit of cable in every frame), so
    each keeps its arc-length fraction of the first frame, where the cable lies at rest; each
    frame is a cubic spline of the points against those fractions."""
    from scipy.interpolate import CubicSpline

    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points[0], axis=0), axis=-1))])
    if np.any(np.diff(s) <= 0):
        raise TrackError("two consecutive tracked points coincide at t = 0")
    return CubicSpline(s / s[-1], points, axis=1)(np.linspace(0.0, 1.0, nodes))


def in_time(t: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """(T, n, 3) at times t -> (81, n, 3) at the model's 10 Hz over the probe."""
    from scipy.interpolate import CubicSpline

    target = np.arange(PROBE.steps) / SCENE.control_hz
    return CubicSpline(t, nodes, axis=0)(target)


def features(t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Cleaned tracks -> (81, 75) float32, the model's layout."""
    nodes = in_time(t, along_cable(points))
    return (nodes - nodes[:1]).reshape(PROBE.steps, -1).astype(np.float32)


def noise_level(t: np.ndarray, points: np.ndarray) -> float:
    """Tracking noise std [m] from the tracks themselves: robust (median) second differences
    in time, whose variance is 6 sigma^2 where the motion is smooth (descent, static phase)."""
    if len(t) < 3:
        return 0.0
    d2 = points[2:] - 2 * points[1:-1] + points[:-2]
    return float(np.median(np.abs(d2)) / 0.6745 / math.sqrt(6.0))


def estimator(run: str, mode: int | None) -> tuple[str, dict]:
    """The modes run (path, loaded) whose 1D CNN reads tracks of `mode`."""
    from mjx_dlo import report, supervised

    kind = report.kind_of(run)
    if kind == "active":
        raise TrackError(f"{run} is an active run: its estimator reads the robot's state and actions along its own "
                         "policy; give a modes or compare-modes run (or a preset run) for scripted-probe tracks")
    if kind == "modes":
        loaded = supervised.load_run(run)
        if mode is not None and mode != loaded["spec"]["mode"]:
            raise TrackError(f"{run} is Mode {loaded['spec']['mode']}'s estimator, not Mode {mode}'s")
        return run, loaded
    root = os.path.join(run, "modes") if kind == "preset" else run
    have = [m for m in (1, 2, 3) if os.path.exists(os.path.join(root, f"mode{m}", "checkpoint"))]
    if not have:
        raise TrackError(f"{run} holds no trained estimator (no modeN/checkpoint): the tracks need one")
    if mode is None:
        if len(have) > 1:
            raise TrackError(f"{run} has estimators for modes {', '.join(map(str, have))}: say which mode the "
                             "recording probed with --mode")
        mode = have[0]
    if mode not in have:
        raise TrackError(f"{run} has no Mode {mode} estimator (it has {', '.join(map(str, have))})")
    path = os.path.join(root, f"mode{mode}")
    return path, supervised.load_run(path)


def estimate(run: str, path: str, mode: int | None = None, noise: float | None = None, replicas: int = 64,
             seed: int = 0) -> dict:
    """E from recorded tracks, with a parametric bootstrap over tracking noise: `replicas`
    copies of the tracks with Gaussian noise of std `noise` [m] (default: estimated from the
    tracks) added to every coordinate, each resampled and estimated as the original. The
    interval also folds in the estimator's own test RMSE (its error on clean simulated data)."""
    import jax

    from mjx_dlo import supervised

    t, points, info = clean(*load(path))
    where, loaded = estimator(run, mode)
    x = features(t, points)
    sigma = noise_level(t, points) if noise is None else float(noise)
    if not (math.isfinite(sigma) and sigma >= 0):
        raise TrackError(f"noise {sigma} is not a non-negative number")
    z = np.asarray(jax.random.normal(jax.random.key(seed), (replicas, *points.shape)), np.float64)
    batch = np.stack([x] + [features(t, points + sigma * zk) for zk in z])
    pred = supervised.predict(loaded["model"], loaded["variables"], loaded["norm"], batch).astype(np.float64)
    phi, boot = float(pred[0]), pred[1:]
    boot_std = float(boot.std(ddof=1)) if replicas > 1 else 0.0
    model_rmse = float(loaded["metrics"]["test_rmse"])
    std = math.sqrt(boot_std**2 + model_rmse**2)
    lo, hi = max(0.0, phi - std), min(1.0, phi + std)
    return {"tracks": path, "run": where, "mode": int(loaded["spec"]["mode"]), **info,
            "noise_m": sigma, "replicas": replicas, "seed": seed,
            "phi": phi, "phi_std_noise": boot_std, "phi_rmse_model": model_rmse, "phi_std": std,
            "phi_bootstrap_16_84": [float(np.percentile(boot, 16)), float(np.percentile(boot, 84))] if replicas else None,
            "stiffness_pa": float(stiffness_from_phi(phi)),
            "stiffness_interval_pa": [float(stiffness_from_phi(lo)), float(stiffness_from_phi(hi))]}


def describe(r: dict) -> str:
    lo, hi = r["stiffness_interval_pa"]
    return (f"E = {r['stiffness_pa']:.4g} Pa (68% interval {lo:.3g} - {hi:.3g} Pa); phi = {r['phi']:.4f} +- "
            f"{r['phi_std']:.4f} (tracking noise {r['phi_std_noise']:.4f} from {r['replicas']} replicas at "
            f"{r['noise_m'] * 1e3:.2f} mm, estimator test RMSE {r['phi_rmse_model']:.4f}); Mode {r['mode']}'s 1D CNN "
            f"({r['run']}); {r['points']} points at {r['rate_hz']:.1f} Hz, {r['frames_dropped']} frame(s) dropped")


def write_npz(path: str, t: np.ndarray, points: np.ndarray) -> None:
    """Tracks in the NPZ schema (whole file, renamed into place)."""
    tmp = path + ".tmp.npz"
    np.savez(tmp, t=np.asarray(t, np.float64), points=np.asarray(points, np.float64))
    os.replace(tmp, path)


def write_csv(path: str, t: np.ndarray, points: np.ndarray) -> None:
    """Tracks in the CSV schema (t, point, x, y, z; one row per point per frame)."""
    tmp = path + ".tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "point", "x", "y", "z"])
        for tk, frame in zip(t, points, strict=True):
            for i, (x, y, z) in enumerate(frame):
                w.writerow([f"{tk:.6f}", i, f"{x:.7f}", f"{y:.7f}", f"{z:.7f}"])
    os.replace(tmp, path)


def from_episode(nodes0: np.ndarray, feats: np.ndarray) -> np.ndarray:
    """(81, 25, 3) absolute node positions of a simulated episode (its rest + displacements)."""
    return nodes0[None] + feats.reshape(len(feats), -1, 3)
