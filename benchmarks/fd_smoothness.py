"""How smoothly a setting's trajectories follow the stiffness (issue 5): the finite-difference
sensitivity S = d features / d phi of scripted C-engine episodes at phi = 0.5, from steps h
and h / 2, compared as the identifiability study's step check does
(`mjx_dlo.identifiability.disagreement`). A time step may keep node positions within 1 mm of the
reference and still make the response to E rough (contacts switching at thresholds that the
step moves), which is what the Fisher information, the Cramer-Rao bounds and probe design are
computed from.

    python benchmarks/fd_smoothness.py OUT_DIR [--settings explicit_1ms,implicit_2ms_finger8]
        [--modes 2] [--probe full|short]

Settings are `benchmarks/warp_accuracy.py`'s names. OUT_DIR/rows.jsonl: one row per setting and
mode; episodes are cached under OUT_DIR/cache.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # warp_accuracy's named settings

from mjx_dlo import identifiability  # noqa: E402
from mjx_dlo.cli import UsageError, _list, _mode, _Parser  # noqa: E402
from mjx_dlo.config import PROBE, SHORT_PROBE  # noqa: E402

from warp_accuracy import SETTINGS  # noqa: E402

PHI = 0.5


def check(name: str, mode: int, probe, cache: str, h: float = identifiability.DEFAULT_H) -> dict:
    """The h versus h / 2 disagreement of one setting's sensitivity at phi = 0.5."""
    episodes = identifiability.NativeEpisodes(cache, scene=SETTINGS[name].scene(), probe=probe)
    s_h, s_half = episodes.sensitivity(mode, PHI, h), episodes.sensitivity(mode, PHI, h / 2)
    times = np.arange(s_h.shape[0]) / episodes.sim.scene.control_hz
    d = identifiability.disagreement(s_half, s_h, times, probe=probe)
    return {"setting": name, "mode": mode, "phi": PHI, "h": h, "probe_s": probe.duration,
            "relative_total": d["relative_total"], "fisher_ratio_half_over_h": d["fisher_ratio"],
            "flagged_steps": len(d["flagged_steps"]), "flagged_phases": d["flagged_phases"],
            "fisher_h": float((s_h * s_h).sum())}


def main(argv=None) -> int:
    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("--settings", default="explicit_1ms,implicit_2ms_finger8", help=f"of {', '.join(SETTINGS)}")
    p.add_argument("--modes", type=_list(_mode), default=(2,))
    p.add_argument("--probe", choices=("full", "short"), default="full")
    try:
        args = p.parse_args(argv)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    names = [s for s in args.settings.split(",") if s]
    unknown = [s for s in names if s not in SETTINGS]
    if unknown:
        print(f"error: unknown setting {', '.join(unknown)}: choose from {', '.join(SETTINGS)}", file=sys.stderr)
        return 2
    probe = PROBE if args.probe == "full" else SHORT_PROBE
    os.makedirs(args.out, exist_ok=True)
    for name in names:
        for mode in args.modes:
            row = check(name, mode, probe, os.path.join(args.out, "cache"))
            print(json.dumps(row), flush=True)
            with open(os.path.join(args.out, "rows.jsonl"), "a") as f:
                f.write(json.dumps(row) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
