"""The identifiability study's bound beside the learned estimators' MAE, as a markdown table.

Usage: python benchmarks/identifiability_table.py IDENT_DIR [MODES_DIR]
IDENT_DIR holds identifiability.json (`python -m mjx_dlo identifiability`); MODES_DIR the
mode comparison's metrics_modeN.json (default benchmarks/results/modes_h100_2026-12-13).
The bound is at the study's sigma; sigma_eq is the node noise under which an efficient
estimator would make the learned estimator's (noise-free) MAE.
"""

from __future__ import annotations

import json
import os
import sys

from mjx_dlo.figures import PAPER_MAE
from mjx_dlo.identifiability import equivalent_sigma


def rows(ident: dict, learned: dict[int, float]) -> list[str]:
    sigma = ident["sigma_m"]
    out = [f"| mode | CRB on phi, mean / worst over E (sigma {sigma * 1e3:g} mm) | efficient MAE bound, mean over E "
           "| information: drag / hold / grasp+lift | info-weighted time [s] | learned MAE (ours) | paper MAE "
           "| sigma_eq of ours [mm] |",
           "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for m, report in sorted(ident["modes"].items()):
        s = report["summary"]
        f = s["phase_fraction"]
        mae = learned.get(int(m))
        crb_mean = s["mean_crb_phi"]
        eq = f"{equivalent_sigma(mae, crb_mean, sigma) * 1e3:.1f}" if mae else "-"
        ours = f"{mae:.4f}" if mae else "-"
        out.append(f"| {m} | {crb_mean:.2e} / {s['worst_crb_phi']:.2e} | {s['mean_expected_mae_bound']:.2e} | "
                   f"{f['drag']:.2f} / {f['hold']:.2f} / {f['grasp'] + f['lift']:.2f} | "
                   f"{s['information_weighted_time_s']:.2f} | {ours} | {PAPER_MAE[int(m)]:.4f} | {eq} |")
    return out


if __name__ == "__main__":
    ident_dir = sys.argv[1]
    modes_dir = sys.argv[2] if len(sys.argv) > 2 else "benchmarks/results/modes_h100_2026-12-13"
    with open(os.path.join(ident_dir, "identifiability.json")) as f:
        ident = json.load(f)
    learned = {}
    for m in (1, 2, 3):
        path = os.path.join(modes_dir, f"metrics_mode{m}.json")
        if os.path.exists(path):
            with open(path) as f:
                learned[m] = json.load(f)["test_mae"]
    print("\n".join(rows(ident, learned)))
    for m, report in sorted(ident["modes"].items()):
        if "step_check" in report:
            c = report["step_check"]
            print(f"\nstep check, mode {m} at phi {c['phi']}: |S(h/2) - S(h)| / |S(h)| = {c['relative_total']:.3f}, "
                  f"Fisher ratio {c['fisher_ratio_half_over_h']:.3f}")
