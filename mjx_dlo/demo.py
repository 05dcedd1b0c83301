"""`make demo`: the paper's Sec. III-A pipeline at a tiny scale on a CPU, then its report.

A few scripted episodes per probing mode in MuJoCo's C engine (the physics, not a stand-in),
one 1D CNN per mode trained for a few epochs (`train.py --task compare-modes`), and
`eval.py RUN --report`, whose tables are printed. Active perception (Sec. III-B) is not run:
its training step needs MJX, which on a CPU steps ~30 physics steps/s (an episode is 8,000);
the README shows the full-scale GPU commands. A run directory already there is continued.
`--physics` instead prints the earlier summary of a batch of episodes per mode (displacements,
grasp slip, pinned end, distance between stiffnesses)."""

from __future__ import annotations

import argparse
import time

import numpy as np

from mjx_dlo import metrics, probes
from mjx_dlo.config import MODES, phi_from_stiffness


def pipeline(out: str, episodes: int, epochs: int, frames: bool) -> int:
    """Tiny compare-modes run in `out` (C engine, CPU), then its report; prints the tables."""
    import os

    from mjx_dlo import compare, report, supervised

    t0 = time.perf_counter()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    config = supervised.TrainConfig(epochs=epochs, patience=epochs, batch_size=4, lr=3e-3, chunk=epochs)
    # Shards of 5: generation simulates a whole shard (`envs` episodes) at a time, even past
    # `episodes`, and a stopped demo continues from its last shard.
    compare.compare_modes(out, episodes, config, impl="native", envs=5, quiet=False)
    result = report.report([out], frames=frames)
    print(report.tables(result["markdown"]), end="")
    for path in result["paths"]:
        if path.endswith((".md", ".html")):
            print(path)
    print(f"demo: {episodes} episodes per mode, {epochs} epochs, {time.perf_counter() - t0:.0f} s wall")
    return 0


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m mjx_dlo.demo", description=__doc__)
    p.add_argument("--out", default="runs/demo", help="run directory (continued when it exists)")
    p.add_argument("--episodes", type=int, default=10, help="scripted episodes per mode (80/10/10 split: 8 / 1 / 1)")
    p.add_argument("--epochs", type=int, default=6, help="1D CNN epochs")
    p.add_argument("--no-frames", action="store_true", help="skip the report's rendered frame strips")
    p.add_argument("--physics", action="store_true", help="instead: a batch of episodes per mode, summarised")
    p.add_argument("--stiffness", default="1e4,1e5,1e6", help="--physics: comma-separated E [Pa]")
    p.add_argument("--impl", choices=("native", "jax", "warp", "auto"), default="native", help="--physics: engine")
    args = p.parse_args(argv)
    if not args.physics:
        if args.episodes < 10 or args.epochs < 1:
            p.error("--episodes must be at least 10 (the 80/10/10 split needs a test episode) and --epochs >= 1")
        raise SystemExit(pipeline(args.out, args.episodes, args.epochs, not args.no_frames))
    stiffness = [float(s) for s in args.stiffness.split(",")]
    if args.impl == "native":
        from mjx_dlo.native import NativeSimulator

        native = NativeSimulator()

        def batch(mode):
            eps = [native.run(mode, e) for e in stiffness]
            return {k: np.stack([ep[k] for ep in eps]) for k in eps[0]}
    else:
        from mjx_dlo.sim import Simulator

        sim = Simulator(impl=args.impl, nworld=len(stiffness))

        def batch(mode):
            return sim.run(mode, stiffness)

    print(f"{'mode':>4} {'E [Pa]':>8} {'phi':>5} {'max node disp [mm]':>19} {'grasp slip [mm]':>16} "
          f"{'end 0 moved [mm]':>17} {'vs previous E [mm]':>19}")
    for mode in MODES:
        t0 = time.perf_counter()
        ep = batch(mode)
        grasp = probes.mode(mode).grasp_vertex
        slip = metrics.grasp_slip(ep["nodes0"], ep["features"], ep["state"], grasp)
        disp = np.linalg.norm(ep["features"].reshape(len(stiffness), 81, 25, 3), axis=-1)
        for b, e in enumerate(stiffness):
            signal = (f"{metrics.trajectory_distance(ep['features'][b], ep['features'][b - 1])[0] * 1e3:19.1f}"
                      if b else f"{'':>19}")
            print(f"{mode:>4} {e:8.0e} {phi_from_stiffness(e):5.2f} {disp[b].max() * 1e3:19.1f} "
                  f"{slip[b] * 1e3:16.2f} {disp[b, :, 0].max() * 1e3:17.2f} {signal}")
        print(f"     ({len(stiffness)} episodes of 8 s in {time.perf_counter() - t0:.0f} s, {args.impl})")


if __name__ == "__main__":
    main()
