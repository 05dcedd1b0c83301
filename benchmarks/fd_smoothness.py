"""How smoothly a setting's trajectories follow the stiffness (issue 5): the finite-difference
sensitivity S = d features / d phi of scripted C-engine episodes at phi = 0.5, from steps h
and h / 2, compared as the identifiability study's step check does
(`mjx_dlo.identifiability.disagreement`). A setting may keep node positions within 1 mm of the
reference and still make their response to E rough, and S is what the Fisher information, the
Cramer-Rao bounds and probe design are computed from.

    python benchmarks/fd_smoothness.py OUT_DIR [--settings explicit_1ms,implicit_2ms_finger8]
        [--modes 2] [--probe full|short]

Settings are `benchmarks/warp_accuracy.py`'s names and seven more (SETTINGS). OUT_DIR/rows.jsonl:
one row per setting and mode (appended), OUT_DIR/table.md all of them; episodes are cached under
OUT_DIR/cache.
"""

from __future__ import annotations

import argparse
import json
import os
import sys


sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))  # warp_accuracy's named settings

from mjx_dlo import identifiability, probes  # noqa: E402
from mjx_dlo.cli import UsageError, _list, _mode, _Parser  # noqa: E402
from mjx_dlo.config import PROBE, SHORT_PROBE  # noqa: E402

from mjx_dlo.timestep import Setting  # noqa: E402
from warp_accuracy import FINGER_8MS, SETTINGS as WARP_SETTINGS, TABLE_10MS, setting_list  # noqa: E402

SETTINGS = WARP_SETTINGS | {
    # Which part of implicit 2 ms makes the response rough: the step, or the implicit scheme's
    # lagged other forces, or its exact (indefinite) Hessian. Explicit bending at 2 ms diverges
    # at E = 1e6 but is stable at phi = 0.5 (E = 1e5, omega dt = 0.75): the step without the
    # implicit scheme.
    "explicit_2ms_finger8": Setting(2e-3, "explicit", finger_solref=FINGER_8MS),
    "implicit_1ms_finger8": Setting(1e-3, "implicit", finger_solref=FINGER_8MS),
    "implicit_2ms_finger8_unlagged": Setting(2e-3, "implicit", finger_solref=FINGER_8MS, lagged=False),
    "implicit_2ms_finger8_gauss_newton": Setting(2e-3, "implicit", hessian="gauss_newton", finger_solref=FINGER_8MS),
    # The table contact's 5 ms time constant is 2.5 steps at 2 ms (MuJoCo's floor is 2); warp_accuracy
    # has implicit_2ms_finger8_table10.
    "explicit_1ms_finger8_table10": Setting(1e-3, "explicit", finger_solref=FINGER_8MS, table_solref=TABLE_10MS),
    "implicit_2ms_finger8_table20": Setting(2e-3, "implicit", finger_solref=FINGER_8MS, table_solref=(0.020, 1.0)),
    "implicit_2ms_finger16_table10": Setting(2e-3, "implicit", finger_solref=(0.016, 1.0), table_solref=TABLE_10MS),
}
"""warp_accuracy's named settings and seven more (C engine only)."""
PHI = 0.5
ONE_SIDED_H = 0.05
"""Probe design's one-sided difference step (tests/test_design.py compares its forward and
backward Fisher information at phi 0.5 +- 0.05)."""


def check(name: str, mode: int, probe, cache: str, h: float = identifiability.DEFAULT_H) -> dict:
    """The h versus h / 2 disagreement of one setting's sensitivity at phi = 0.5
    (`identifiability.difference_step_check`)."""
    scene = SETTINGS[name].scene()
    episodes = identifiability.NativeEpisodes(cache, scene=scene, probe=probe)
    d = identifiability.difference_step_check(episodes, mode, PHI, h, probes.times(probe, scene), probe)
    f0, up, down = (episodes.features(mode, PHI + s * ONE_SIDED_H) for s in (0, 1, -1))
    forward, backward = (identifiability.fisher_information(identifiability.central_difference(a, b, ONE_SIDED_H / 2), 1.0)
                         for a, b in ((up, f0), (f0, down)))
    return {"setting": name, "mode": mode, "probe_s": probe.duration, **d, "flagged_steps": len(d["flagged_steps"]),
            "forward_over_backward": float(forward / backward)}


def table(rows: list[dict]) -> str:
    """Markdown, one line per setting (its modes side by side, in the order measured)."""
    lines = ["| setting | probe [s] | modes | norm(S(h/2) - S(h)) / norm(S(h)) [%] | Fisher ratio h/2 over h "
             "| records flagged | one-sided Fisher, forward over backward |",
             "|---|---|---|---|---|---|---|"]
    def join(sel: list[dict], fmt: str, key: str, scale: float = 1.0) -> str:
        return " / ".join(fmt.format(scale * r[key]) for r in sel)

    for name, probe_s in dict.fromkeys((r["setting"], r["probe_s"]) for r in rows):
        sel = sorted((r for r in rows if r["setting"] == name and r["probe_s"] == probe_s), key=lambda r: r["mode"])
        one_sided = " / ".join(f"{r['forward_over_backward']:.2f}" if "forward_over_backward" in r else "-" for r in sel)
        lines.append(f"| {name} | {probe_s:g} | {join(sel, '{:g}', 'mode')} | {join(sel, '{:.1f}', 'relative_total', 100.0)} "
                     f"| {join(sel, '{:.2f}', 'fisher_ratio_half_over_h')} | {join(sel, '{:g}', 'flagged_steps')} "
                     f"| {one_sided} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("--settings", type=setting_list(SETTINGS), default="explicit_1ms,implicit_2ms_finger8",
                   help=f"comma-separated, of {', '.join(SETTINGS)}")
    p.add_argument("--modes", type=_list(_mode), default=(2,))
    p.add_argument("--probe", choices=("full", "short"), default="full")
    try:
        args = p.parse_args(argv)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    probe = PROBE if args.probe == "full" else SHORT_PROBE
    os.makedirs(args.out, exist_ok=True)
    for name in args.settings:
        for mode in args.modes:
            row = check(name, mode, probe, os.path.join(args.out, "cache"))
            print(json.dumps(row), flush=True)
            with open(os.path.join(args.out, "rows.jsonl"), "a") as f:
                f.write(json.dumps(row) + "\n")
    with open(os.path.join(args.out, "rows.jsonl")) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
