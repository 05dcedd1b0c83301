"""How strongly each mode's trajectories change with phi, from its dataset alone.

For episodes sorted by phi, neighbours differ by a small d phi; the RMS over nodes and time of
their feature difference divided by d phi is a finite-difference sensitivity |df/dphi| [m per
unit phi]. Printed per phi decile and per phase of the probe (which steps carry the signal),
as one JSON line per mode. Usage: python benchmarks/mode_sensitivity.py DATA_ROOT [EPISODES]
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from mjx_dlo import data


def sensitivity(ds: data.Dataset) -> dict:
    order = np.argsort(ds.phi)
    phi, f = ds.phi[order], ds.features[order].astype(np.float64)
    dphi = np.diff(phi)
    keep = dphi > 1e-6
    df = (f[1:] - f[:-1])[keep] / dphi[keep, None, None]  # (m, 81, 75) [m per unit phi]
    mid = 0.5 * (phi[1:] + phi[:-1])[keep]
    per_step = np.sqrt((df.reshape(len(df), df.shape[1], -1, 3) ** 2).sum(-1).mean(-1))  # (m, 81) node RMS
    overall = np.sqrt((per_step**2).mean(-1))
    deciles = np.clip((mid * 10).astype(int), 0, 9)
    t = np.arange(df.shape[1]) / 10.0
    phases = {"grasp 0-2.6 s": t < 2.6, "drag 2.6-5.6 s": (t >= 2.6) & (t < 5.6), "hold 5.6-8 s": t >= 5.6}
    return {
        "median_mm_per_0.01phi": float(np.median(overall) * 1e3 * 0.01),
        "by_decile_mm_per_0.01phi": [float(np.median(overall[deciles == d]) * 1e3 * 0.01) for d in range(10)],
        "by_phase_mm_per_0.01phi": {k: float(np.median(np.sqrt((per_step[:, v] ** 2).mean(-1))) * 1e3 * 0.01)
                                    for k, v in phases.items()},
        "max_displacement_mm": float(np.abs(f).max() * 1e3),
        "n": len(ds),
    }


if __name__ == "__main__":
    root, n = sys.argv[1], (int(sys.argv[2]) if len(sys.argv) > 2 else None)
    for m in (1, 2, 3):
        path = os.path.join(root, f"mode{m}")
        if os.path.isdir(path):
            print(json.dumps({"mode": m} | sensitivity(data.load(path, n))))
