"""Accuracy-speed curve of the physics time step, explicit and implicit bending, in MuJoCo's
C engine: node error against an explicit 0.25 ms reference (`mjx_dlo.timestep`), grasp slip
and wall time per 8 s episode, for every mode and E in {1e4, 1e5, 1e6}.

    python benchmarks/timestep_accuracy.py OUT_DIR [--dts 0.5,1,2,2.5,4] [--integrations explicit,implicit]
        [--modes 1,2,3] [--stiffness 1e4,1e5,1e6] [--hessian exact]
        [--finger-solref-2dt | --finger-solref S] [--table-solref S]
        [--iterations N] [--ls-iterations N] [--tolerance X] [--cone pyramidal] [--solver cg] [--impratio R]
        [--tag NAME]
    python benchmarks/timestep_accuracy.py OUT_DIR --plot     # figure and summary from rows.jsonl

Every measured row is appended to OUT_DIR/rows.jsonl as it comes (a rerun skips rows already
there), `--plot` writes OUT_DIR/summary.json and OUT_DIR/timestep_accuracy.png. Wall times
are of one CPU core of whatever machine runs it: use them for ratios.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import numpy as np

from mjx_dlo import timestep
from mjx_dlo.scene import OPTIONS


def _floats(text):
    return [float(t) for t in text.split(",") if t]


def _row_key(row: dict) -> str:
    """What identifies a row: its tag, mode, stiffness and every field of its setting."""
    keys = ("tag", "mode", "stiffness", *(f.name for f in dataclasses.fields(timestep.Setting)))
    return json.dumps([row.get(k) for k in keys], default=str)


def run(args) -> None:
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "rows.jsonl")
    done = set()
    if os.path.exists(path):
        with open(path) as f:
            done = {_row_key(json.loads(line)) for line in f if line.strip()}
    fixed_finger = (args.finger_solref, 1.0) if args.finger_solref else None
    table = (args.table_solref, 1.0) if args.table_solref else None
    # A fixed contact time constant is the physics: the reference gets it too.
    ref_setting = timestep.Setting(timestep.REFERENCE_DT, "explicit", finger_solref=fixed_finger, table_solref=table)
    for mode in [int(m) for m in args.modes.split(",")]:
        for e in _floats(args.stiffness):
            for dt_ms in _floats(args.dts):
                for integration in args.integrations.split(","):
                    dt = dt_ms * 1e-3
                    finger = (2 * dt, 1.0) if args.finger_solref_2dt else fixed_finger
                    setting = timestep.Setting(
                        dt, integration, args.hessian, theta=args.theta, gamma=args.gamma, lagged=args.lagged,
                        finger_solref=finger, table_solref=table, iterations=args.iterations,
                        ls_iterations=args.ls_iterations,
                        tolerance=args.tolerance, cone=args.cone, solver=args.solver, impratio=args.impratio,
                    )
                    probe_row = setting.label() | {"mode": mode, "stiffness": e, "tag": args.tag}
                    if _row_key(probe_row) in done:
                        continue
                    row = timestep.measure(mode, e, setting, reference_setting=ref_setting) | {"tag": args.tag}
                    print(json.dumps(row), flush=True)
                    with open(path, "a") as f:
                        f.write(json.dumps(row) + "\n")


def spectrum(args) -> None:
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "spectrum.jsonl"), "a") as f:
        for mode in [int(m) for m in args.modes.split(",")]:
            for e in _floats(args.stiffness):
                for dt_ms in _floats(args.dts):
                    row = timestep.hessian_spectrum(mode, e, timestep.Setting(dt_ms * 1e-3, "implicit"))
                    print(json.dumps(row), flush=True)
                    f.write(json.dumps(row) + "\n")


PANELS = {
    "main": "finger contact 2 ms (the scene's; clamped by MuJoCo to 2 dt above 1 ms)",
    "finger8ms": "finger contact 8 ms in the runs and the reference (valid up to dt = 4 ms)",
}


def plot(out: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with open(os.path.join(out, "rows.jsonl")) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    tags = list(dict.fromkeys(r.get("tag") for r in rows))  # every group, in the order measured
    summary = {}
    fig, axes = plt.subplots(len(tags), 3, figsize=(15, 4.2 * len(tags)), squeeze=False)
    styles = {"explicit": "--", "implicit": "-"}
    colours = {1e4: "tab:blue", 1e5: "tab:orange", 1e6: "tab:green"}
    for row_axes, tag in zip(axes, tags):
        sel_tag = [r for r in rows if r.get("tag") == tag]
        summary[tag] = {}
        for integration in ("explicit", "implicit"):
            for e in sorted({r["stiffness"] for r in sel_tag}):
                sel = [r for r in sel_tag if r["integration"] == integration and r["stiffness"] == e]
                dts = sorted({r["timestep"] for r in sel})
                if not dts:
                    continue
                worst = [max(r["max_mm"] for r in sel if r["timestep"] == dt) for dt in dts]
                mean = [float(np.mean([r["mean_mm"] for r in sel if r["timestep"] == dt])) for dt in dts]
                slip = [max(r["slip_mm"] for r in sel if r["timestep"] == dt) for dt in dts]
                speed = [float(np.mean([r["physics_steps"] / r.get("physics_s", r["wall_s"]) for r in sel
                                        if r["timestep"] == dt])) for dt in dts]
                label = f"{integration}, E={e:g}"
                ms = [d * 1e3 for d in dts]
                kw = dict(ls=styles[integration], color=colours.get(e), marker="o")
                row_axes[0].plot(ms, np.minimum(worst, 1e3), label=label, **kw)
                row_axes[1].plot(ms, np.minimum(mean, 1e3), label=label, **kw)
                row_axes[2].plot(ms, [s * d for s, d in zip(speed, dts)], label=label, **kw)
                summary[tag][label] = {"timestep_ms": ms, "max_mm_worst_mode": worst, "mean_mm_over_modes": mean,
                                       "max_slip_mm": slip, "physics_steps_per_s": speed}
        for ax, title in zip(row_axes, ("max node error, worst mode [mm]", "mean node error, mean of modes [mm]",
                                        "C engine physics: simulated s per wall s")):
            ax.set_xlabel("time step [ms]")
            ax.set_title(title, fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
        for ax in row_axes[:2]:
            ax.set_yscale("log")
            ax.axhline(1.0, color="k", lw=0.8)
        row_axes[0].legend(fontsize=7)
        row_axes[0].text(0.0, 1.12, PANELS.get(tag, tag), transform=row_axes[0].transAxes, fontsize=10, weight="bold")
    fig.suptitle("Node error against an explicit 0.25 ms reference (diverged runs clipped at 1 m)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "timestep_accuracy.png"), dpi=110)
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(table(rows))


def _variant(r: dict) -> str:
    parts = [r["integration"]]
    for k in [f.name for f in dataclasses.fields(timestep.Setting)][2:]:  # after timestep, integration
        v = r.get(k)
        if v is None or (k == "hessian" and v == "exact"):
            continue
        if k == "lagged":
            parts.append("lagged" if v else "unlagged")
        else:
            v = v[0] if isinstance(v, list) else v
            parts.append(f"{k} {v}" if isinstance(v, str) else f"{k} {v:g}")
    return ", ".join(parts)


def table(rows: list[dict]) -> str:
    """Markdown, one line per run: node error [mm], grasp slip [mm], C-engine seconds."""
    lines = []
    for tag in dict.fromkeys(r.get("tag") for r in rows):
        sel = sorted((r for r in rows if r.get("tag") == tag),
                     key=lambda r: (r["timestep"], _variant(r), r["stiffness"], r["mode"]))
        lines += [f"\n### {tag}\n", "| dt [ms] | integration | E [Pa] | mode | mean [mm] | max [mm] | slip [mm] "
                  "| ref slip [mm] | diverged | physics s / episode | episode wall s | solver it. (at limit) |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in sel:
            big = r["max_mm"] > 1e3
            lines.append(
                f"| {r['timestep'] * 1e3:g} | {_variant(r)} | {r['stiffness']:.0e} | {r['mode']} | "
                + (f"{r['mean_mm']:.3g} | {r['max_mm']:.3g} | {r['slip_mm']:.3g}" if not big else "> 1e3 | > 1e3 | -")
                + f" | {r['reference_slip_mm']:.2f} | {'yes' if r['diverged'] else ''} | {r.get('physics_s', float('nan')):.1f}"
                f" | {r['wall_s']:.1f} | {r.get('solver_iterations', float('nan')):.2f} "
                f"({100 * r.get('solver_iterations_at_limit', float('nan')):.1f} %) |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("out")
    p.add_argument("--dts", default="0.5,1,2,2.5,4", help="time steps [ms]")
    p.add_argument("--integrations", default="explicit,implicit")
    p.add_argument("--modes", default="1,2,3")
    p.add_argument("--stiffness", default="1e4,1e5,1e6")
    p.add_argument("--hessian", default="exact", choices=("exact", "gauss_newton"))
    p.add_argument("--theta", type=float, help="implicit step: elastic force at x + h (theta v' - gamma v)")
    p.add_argument("--gamma", type=float)
    p.add_argument("--lagged", action=argparse.BooleanOptionalAction, default=None,
                   help="implicit step: filter the last step's constraint and gravity forces too (scene default)")
    p.add_argument("--finger-solref-2dt", action="store_true",
                   help="finger contact time constant 2 dt (the reference keeps the scene's)")
    p.add_argument("--finger-solref", type=float,
                   help="finger contact time constant [s] for every run and the reference")
    p.add_argument("--table-solref", type=float,
                   help="cable-table contact time constant [s] for every run and the reference")
    p.add_argument("--iterations", type=int)
    p.add_argument("--ls-iterations", type=int)
    p.add_argument("--tolerance", type=float)
    p.add_argument("--cone", choices=tuple(OPTIONS["cone"]))
    p.add_argument("--solver", choices=tuple(OPTIONS["solver"]))
    p.add_argument("--impratio", type=float,
                   help="frictional-to-normal impedance ratio of the elliptic cones (the reference keeps the scene's)")
    p.add_argument("--tag", default="main", help="a name for this group of rows")
    p.add_argument("--plot", action="store_true")
    p.add_argument("--spectrum", action="store_true",
                   help="instead: the bending Hessian's extreme eigenvalues over each episode (spectrum.jsonl)")
    args = p.parse_args(argv)
    try:  # a step that does not divide the control interval: one line, before any episode runs
        for dt_ms in _floats(args.dts):
            timestep.Setting(dt_ms * 1e-3).scene()
    except ValueError as e:
        print(f"error: --dts: {e}", file=sys.stderr)
        return 2
    if args.plot:
        plot(args.out)
    elif args.spectrum:
        spectrum(args)
    else:
        run(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
