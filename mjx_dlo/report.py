"""`python eval.py RUN --report`: one reproduction report, our numbers beside the paper's.

RUN may be a modes run (`train.py --task modes`), a compare-modes run (or the flattened copy of
one under benchmarks/results: summary.json, metrics_modeN.json, ...), an active run, or a
preset run (RUN/modes + RUN/active + stages.json). Everything is read from the run's own files;
the paper's numbers are the constants in `figures.PAPER_MAE` and `preset.PAPER_ACTIVE`. Figures
are regenerated from the run's predictions and histories where those are present (else the
run's own PNG is copied). All inputs are read and checked before anything is written, and every
output is written whole (tmp + os.replace), so bad input leaves nothing half-written.
"""

from __future__ import annotations

import base64
import csv
import html
import os
import platform
import re
import shutil
import time

import numpy as np

from mjx_dlo.config import MODES, PROBE, SCENE, Probe
from mjx_dlo.data import read_json
from mjx_dlo.errors import InputError
from mjx_dlo.figures import PAPER_MAE
from mjx_dlo.preset import PAPER_ACTIVE

def frame_times(probe: Probe = PROBE) -> tuple[float, ...]:
    """Frame strip [s]: start, end of descent, gripper closed, lifted, mid-drag, drag end, end."""
    return (0.0, probe.t_descend[1], probe.t_close[1], probe.t_lift[1], sum(probe.t_drag) / 2,
            probe.t_drag[1], probe.duration)


FRAME_STIFFNESS = 1e5


# -- what a run directory is -----------------------------------------------------------------
def _json(path: str):
    return read_json(path, InputError)


def _maybe(path: str):
    return _json(path) if os.path.exists(path) else None


def kind_of(run: str) -> str:
    """'modes', 'compare-modes', 'active' or 'preset'; InputError for anything else."""
    if not os.path.isdir(run):
        raise InputError(f"{run} is not a run directory")
    spec = _maybe(os.path.join(run, "run.json"))
    task = spec.get("task") if isinstance(spec, dict) else None
    if task in ("modes", "compare-modes", "active"):
        return task
    if os.path.exists(os.path.join(run, "stages.json")) or (
            os.path.isdir(os.path.join(run, "modes")) and os.path.isdir(os.path.join(run, "active"))):
        return "preset"
    if os.path.exists(os.path.join(run, "summary.json")):
        return "compare-modes"
    raise InputError(f"{run} is not a modes, compare-modes, active or preset run directory")


def _history(path: str) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _mode_files(run: str, m: int) -> dict[str, str]:
    """Where mode m's files live: RUN/modeN/x (a real run) or RUN/x_modeN (a flattened copy)."""
    out = {}
    for name in ("metrics", "history", "meta", "test_predictions"):
        ext = {"history": ".csv", "test_predictions": ".npz"}.get(name, ".json")
        nested = os.path.join(run, f"mode{m}", name + ext)
        flat = os.path.join(run, f"{name}_mode{m}{ext}")
        for p in (nested, flat):
            if os.path.exists(p):
                out[name] = p
                break
    if "meta" not in out:
        spec = _maybe(os.path.join(run, f"mode{m}", "run.json"))
        if spec and os.path.exists(os.path.join(str(spec.get("data", "")), "meta.json")):
            out["meta"] = os.path.join(spec["data"], "meta.json")
    return out


def _modes_section(run: str, single: bool) -> dict:
    """Sec. III-A rows, the errors for Fig. 2, the learning curves and the timings."""
    rows, errors, histories, metas = {}, {}, {}, {}
    if single:
        spec = _json(os.path.join(run, "run.json"))
        metrics = _maybe(os.path.join(run, "metrics.json"))
        if metrics is None:
            raise InputError(f"{run} is an unfinished modes run (no metrics.json)")
        files = {m: {"metrics": os.path.join(run, "metrics.json"), "history": os.path.join(run, "history.csv"),
                     "test_predictions": os.path.join(run, "test_predictions.npz"),
                     "meta": os.path.join(spec.get("data", ""), "meta.json")} for m in [int(spec["mode"])]}
    else:
        files = {m: _mode_files(run, m) for m in MODES}
        files = {m: f for m, f in files.items() if "metrics" in f}
        summary = _maybe(os.path.join(run, "summary.json")) or {}
        if not files and not summary:
            raise InputError(f"{run} holds no finished mode run (no summary.json or modeN/metrics.json)")
    for m, f in files.items():
        met = _json(f["metrics"])
        rows[m] = {"mae": met["test_mae"], "rmse": met["test_rmse"], "n": met["n_test"], "n_train": met["n_train"],
                   "best_epoch": met["best_epoch"], "epochs_run": met.get("epochs_run"),
                   "device": met.get("device"), "train_s": met.get("seconds"), "paper_mae": PAPER_MAE.get(m)}
        if os.path.exists(f.get("test_predictions", "")):
            with np.load(f["test_predictions"]) as z:
                errors[m] = z["phi_pred"] - z["phi"]
        if os.path.exists(f.get("history", "")):
            histories[m] = _history(f["history"])
        if os.path.exists(f.get("meta", "")):
            metas[m] = _json(f["meta"])
    if not single:
        for key, s in (_maybe(os.path.join(run, "summary.json")) or {}).items():
            m = int(key)
            rows.setdefault(m, {"mae": s["mae"], "rmse": s["rmse"], "n": s["n"], "n_train": s["n_train"],
                                "best_epoch": s["best_epoch"], "paper_mae": PAPER_MAE.get(m)})
    sizes = _maybe(os.path.join(run, "sizes.json"))
    timings = _maybe(os.path.join(run, "timings.json")) or {}
    spec = _maybe(os.path.join(run, "run.json")) or {}
    return {"run": run, "rows": dict(sorted(rows.items())), "errors": errors, "histories": histories,
            "metas": metas, "sizes": sizes, "timings": timings, "spec": spec,
            "fig2": _existing(run, "fig2.png"), "sizes_png": _existing(run, "sizes.png")}


def _existing(run: str, name: str) -> str | None:
    p = os.path.join(run, name)
    return p if os.path.exists(p) else None


def _active_section(run: str) -> dict:
    metrics = _maybe(os.path.join(run, "metrics.json"))
    evaluation = _maybe(os.path.join(run, "eval.json")) or (metrics or {}).get("eval")
    if metrics is None and evaluation is None:
        raise InputError(f"{run} is an active run with no metrics.json or eval.json yet")
    rows = _history(os.path.join(run, "history.csv")) if os.path.exists(os.path.join(run, "history.csv")) else []
    return {"run": run, "metrics": metrics or {}, "eval": evaluation, "history": rows,
            "spec": _maybe(os.path.join(run, "run.json")) or {}, "fig3": _existing(run, "fig3.png")}


def collect(run: str) -> dict:
    """Everything the report says about one run, read and checked (nothing written)."""
    kind = kind_of(run)
    out = {"run": os.path.normpath(run), "kind": kind, "modes": None, "active": None, "stages": None}
    if kind in ("modes", "compare-modes"):
        out["modes"] = _modes_section(run, single=kind == "modes")
    elif kind == "active":
        out["active"] = _active_section(run)
    else:
        out["stages"] = _maybe(os.path.join(run, "stages.json"))
        if os.path.isdir(os.path.join(run, "modes")):
            out["modes"] = _modes_section(os.path.join(run, "modes"), single=False)
        if os.path.isdir(os.path.join(run, "active")) and os.listdir(os.path.join(run, "active")):
            out["active"] = _active_section(os.path.join(run, "active"))
    return out


def merge(parts: list[dict]) -> dict:
    """Several runs in one report (e.g. a modes run and an active run made separately)."""
    merged = {"runs": [p["run"] for p in parts], "kinds": [p["kind"] for p in parts], "modes": None,
              "active": None, "stages": None}
    for p in parts:
        for key in ("modes", "active", "stages"):
            if p[key] is not None and merged[key] is None:
                merged[key] = p[key]
    return merged


# -- figures -----------------------------------------------------------------------------------
def _epoch_curves(histories: dict[int, list[dict]], path: str) -> None:
    """Validation MAE on phi against epoch, one line per mode (the runs' history.csv)."""
    from mjx_dlo.figures import _pyplot, _save

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.4))
    for m, rows in sorted(histories.items()):
        ax.plot([int(r["epoch"]) for r in rows], [float(r["val_mae"]) for r in rows], color=f"C{m - 1}",
                label=f"Mode {m}")
    ax.set(yscale="log", xlabel="epoch", ylabel=r"validation MAE on $\phi$", title="1D CNN training")
    ax.grid(alpha=0.3, which="both")
    ax.legend()
    _save(fig, path)


def opengl_error() -> str | None:
    """Why MuJoCo's renderer cannot start here (None when it can), found on a one-geom model
    before any episode is simulated."""
    import warnings

    import mujoco

    try:
        with warnings.catch_warnings():  # glfw warns before it fails; the one line below says why
            warnings.simplefilter("ignore")
            model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
            renderer = mujoco.Renderer(model, 8, 8)
            renderer.close()
    except Exception as e:  # no OpenGL context: MuJoCo and PyOpenGL raise several kinds
        return f"{type(e).__name__}: {e}".splitlines()[0][:300]
    return None


def frame_strip(mode: int, path: str, stiffness: float = FRAME_STIFFNESS, size=(180, 240)) -> None:
    """A row of rendered frames of a scripted episode (C engine + MuJoCo's renderer).
    Raises RunError where there is no OpenGL context (a headless CPU machine)."""
    from mjx_dlo import render
    from mjx_dlo.figures import _pyplot, _save

    frames = render.frames(mode, stiffness, size=size)
    pick = [min(int(round(t * SCENE.control_hz)), len(frames) - 1) for t in frame_times()]
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(pick), figsize=(2.0 * len(pick), 1.8))
    for ax, k in zip(axes, pick, strict=True):
        ax.imshow(frames[k])
        ax.set_title(f"t = {k / 10:.1f} s", fontsize=7)
        ax.axis("off")
    _save(fig, path)


# -- the report ---------------------------------------------------------------------------------
def _fmt(x, digits: int = 4) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{digits}f}"


def _table(header: list[str], rows: list[list]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)] + \
        ["| " + " | ".join(str(c) for c in r) + " |" for r in rows] + [""]


def modes_table(section: dict) -> list[str]:
    rows = [[f"Mode {m}", _fmt(r["mae"]), _fmt(r["rmse"]), _fmt(r["paper_mae"]),
             _fmt(r["mae"] / r["paper_mae"], 2) if r["paper_mae"] else "-", r["n"], r["n_train"], r["best_epoch"]]
            for m, r in section["rows"].items()]
    return _table(["mode", "test MAE (ours)", "test RMSE (ours)", "test MAE (paper)", "ours / paper",
                   "n test", "n train", "best epoch"], rows)


def active_table(section: dict) -> list[str]:
    ev, met = section["eval"] or {}, section["metrics"]
    episodes = ev.get("phase3_episodes", met.get("episodes"))
    rows = [["paper (Sec. III-B)", f"{PAPER_ACTIVE['episodes']:,}", _fmt(PAPER_ACTIVE["eval_mae"]),
             _fmt(PAPER_ACTIVE["eval_rmse"]), "100"]]
    for name in ("sampled", "deterministic"):
        if name in ev:
            r = ev[name]
            rows.append([f"mjx_dlo, {name} policy", f"{episodes:,}", _fmt(r["eval_mae"]), _fmt(r["eval_rmse"]),
                         f"{r['n']} ({r['faults']} failed)"])
    if "moving_mae" in met:
        rows.append([f"mjx_dlo, training moving average (last {met.get('window', '?'):,} episodes)",
                     f"{met.get('episodes', 0):,}", _fmt(met["moving_mae"]), _fmt(met["moving_rmse"]), "-"])
    return _table(["", "phase-3 episodes", "MAE on phi", "RMSE on phi", "eval episodes"], rows)


def stage_times(report: dict) -> list[tuple[str, float]]:
    """Wall time per stage, from the runs' own records (stages.json, timings.json, metrics.json)."""
    if report["stages"]:
        return [(s["stage"], s["seconds"]) for s in report["stages"]["stages"]]
    out = []
    if report["modes"]:
        t = report["modes"]["timings"]
        out += [(k.removesuffix("_s"), float(v)) for k, v in t.items() if k.endswith("_s")]
        if not t:
            out += [(f"train_mode{m}", float(r["train_s"])) for m, r in report["modes"]["rows"].items()
                    if r.get("train_s") is not None]
    if report["active"]:
        met = report["active"]["metrics"]
        out += [(f"active_{k}", float(v)) for k, v in (met.get("seconds") or {}).items()]
        ev = report["active"]["eval"] or {}
        if "seconds" in ev:
            out.append(("active_eval", float(ev["seconds"])))
    return out


def environment(report: dict) -> list[str]:
    """Where the numbers were made (the runs' metadata) and where this report was made."""
    lines = []
    if report["modes"]:
        for m, meta in sorted(report["modes"]["metas"].items()):
            env = meta.get("environment", {})
            made = (f" simulated in {meta['simulation_seconds']:.1f} s ({meta.get('episodes_per_s', 0):.1f} episodes/s;"
                    " a reused dataset's time is not in the stage table)," if "simulation_seconds" in meta else "")
            lines.append(f"- Mode {m} dataset: {meta.get('episodes')} episodes, {meta.get('impl')} physics,{made} "
                         + ", ".join(f"{k} {v}" for k, v in env.items() if v is not None))
        devices = sorted({r.get("device") for r in report["modes"]["rows"].values() if r.get("device")})
        if devices:
            lines.append(f"- 1D CNN training device: {', '.join(devices)}")
    if report["active"]:
        spec, met = report["active"]["spec"], report["active"]["metrics"]
        env = spec.get("environment", {})
        lines.append(f"- active run: {met.get('envs', spec.get('config', {}).get('envs'))} envs on "
                     f"{spec.get('devices', '?')} device(s), {env.get('impl', '?')} physics, "
                     f"dt {env.get('timestep', '?')} s, {_fmt(met.get('episodes_per_s'), 1)} episodes/s "
                     f"(compiled step), {_fmt(met.get('episodes_per_s_end_to_end'), 1)} end to end")
    import jax
    import mujoco

    from mjx_dlo import __version__
    from mjx_dlo.data import git_commit

    lines.append(f"- this report: mjx_dlo {__version__} (git {git_commit()}), mujoco {mujoco.__version__}, "
                 f"jax {jax.__version__}, numpy {np.__version__}, python {platform.python_version()}, "
                 f"device {jax.devices()[0]}, {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    return lines + [""]


def build(report: dict, out_dir: str, frames: bool = True) -> dict[str, str]:
    """The report's markdown and its figures as {file name: content path or text}; figures go
    to a staging directory inside out_dir, moved into place by `write`."""
    stage = os.path.join(out_dir, f".report-{os.getpid()}")
    os.makedirs(stage, exist_ok=True)
    files: dict[str, str] = {}
    title = ", ".join(os.path.basename(r.rstrip("/")) for r in report.get("runs", [report.get("run", "")]))
    md = [f"# mjx_dlo reproduction report: {title}", "",
          "Dong, Caporali, Lan and Palli, *Active Perception for Deformable Linear Objects Stiffness "
          "Estimation*, rebuilt on MuJoCo MJX. Errors are on phi = (log10 E - 4) / 2 in [0, 1].", ""]
    md += [f"Runs: {', '.join(f'`{r}` ({k})' for r, k in zip(report.get('runs', [report.get('run')]), report.get('kinds', [report.get('kind')]), strict=True))}", ""]
    modes = report["modes"]
    md += ["## Sec. III-A: the probing modes (scripted episodes, one 1D CNN per mode)", ""]
    if modes:
        md += modes_table(modes)
        ours = sorted(modes["rows"], key=lambda m: modes["rows"][m]["mae"])
        md += [f"Ordering by MAE, ours: {' < '.join(f'Mode {m}' for m in ours)}; paper: "
               f"{' < '.join(f'Mode {m}' for m in sorted(PAPER_MAE, key=PAPER_MAE.get))}.", ""]
        md += ["### Fig. 2: error distribution per mode", ""]
        if modes["errors"]:
            from mjx_dlo.figures import mode_comparison

            mode_comparison(modes["errors"], os.path.join(stage, "fig2.png"))
            files["fig2.png"] = os.path.join(stage, "fig2.png")
            md += ["![Fig. 2](fig2.png)", "", "(regenerated from the runs' test predictions)", ""]
        elif modes["fig2"]:
            shutil.copyfile(modes["fig2"], os.path.join(stage, "fig2.png"))
            files["fig2.png"] = os.path.join(stage, "fig2.png")
            md += ["![Fig. 2](fig2.png)", "", "(the run's own fig2.png; its test predictions are not here)", ""]
        else:
            md += ["Not available: the run has neither test predictions nor fig2.png.", ""]
        if modes["sizes"]:
            curves = {int(m): [(c["n_train"], c["test_mae"]) for c in v] for m, v in modes["sizes"].items()}
            sizes = sorted({n for c in curves.values() for n, _ in c})
            md += ["### Test MAE against training episodes", ""]
            md += _table(["n train"] + [f"Mode {m}" for m in sorted(curves)],
                         [[n] + [_fmt(dict(curves[m]).get(n)) for m in sorted(curves)] for n in sizes])
            from mjx_dlo.figures import learning_curves

            learning_curves(curves, os.path.join(stage, "sizes.png"))
            files["sizes.png"] = os.path.join(stage, "sizes.png")
            md += ["![learning curves](sizes.png)", ""]
        if modes["histories"]:
            _epoch_curves(modes["histories"], os.path.join(stage, "epochs.png"))
            files["epochs.png"] = os.path.join(stage, "epochs.png")
            md += ["### Training curves", "", "![validation MAE per epoch](epochs.png)", ""]
    else:
        md += ["No mode comparison in these runs.", ""]
    md += ["## Sec. III-B: active perception", ""]
    act = report["active"]
    if act:
        md += active_table(act)
        md += ["### Fig. 3: estimator error during joint training", ""]
        if act["history"]:
            from mjx_dlo.active import PAPER  # Fig. 3's reference line
            from mjx_dlo.figures import training_curves

            met = act["metrics"]
            envs = int(met.get("envs") or act["spec"].get("config", {}).get("envs") or 1)
            window = max(1, round(int(met.get("window", envs)) / envs))
            training_curves(act["history"], window, os.path.join(stage, "fig3.png"), PAPER)
            files["fig3.png"] = os.path.join(stage, "fig3.png")
            md += ["![Fig. 3](fig3.png)", "", f"(moving averages over {window} iteration(s), from history.csv)", ""]
        elif act["fig3"]:
            shutil.copyfile(act["fig3"], os.path.join(stage, "fig3.png"))
            files["fig3.png"] = os.path.join(stage, "fig3.png")
            md += ["![Fig. 3](fig3.png)", ""]
        else:
            md += ["Not available: no history.csv or fig3.png.", ""]
    else:
        md += ["No active-perception run in these runs.", ""]
    md += ["## Frame strips (scripted probe of each mode, E = 1e5 Pa, MuJoCo's C engine)", ""]
    gl_error = opengl_error() if frames else None
    if gl_error:
        md += [f"Not rendered: MuJoCo's renderer needs OpenGL, which this machine lacks ({gl_error}). Run the "
               "report where OpenGL works (MUJOCO_GL=egl on a GPU machine, MUJOCO_GL=osmesa with libOSMesa on a "
               "CPU one).", ""]
    elif frames:
        from mjx_dlo.errors import RunError

        for m in MODES:
            try:
                frame_strip(m, os.path.join(stage, f"frames_mode{m}.png"))
            except RunError as e:
                md += [f"Not rendered: {e}. Run the report where OpenGL works (MUJOCO_GL=egl on a GPU machine, "
                       "osmesa with libOSMesa on a CPU one).", ""]
                break
            files[f"frames_mode{m}.png"] = os.path.join(stage, f"frames_mode{m}.png")
            md += [f"Mode {m}:", "", f"![Mode {m} frames](frames_mode{m}.png)", ""]
    else:
        md += ["Not rendered (--no-frames).", ""]
    md += ["## Wall time per stage", ""]
    stages = stage_times(report)
    if stages:
        total = sum(s for _, s in stages)
        outside = (report["stages"] or {}).get("outside_stages_seconds")  # a preset's invocations
        rows = [[n, f"{s:.1f}"] for n, s in stages] + [["**total**", f"**{total:.1f}**"]]
        if outside is not None:
            rows += [["outside the stages: start, imports, setup, writes", f"{outside:.1f}"],
                     ["**with it**", f"**{total + outside:.1f}**"]]
        md += _table(["stage", "wall time [s]"], rows)
    else:
        md += ["No timings recorded in these runs.", ""]
    md += ["## Environment", ""] + environment(report)
    files["report.md"] = "\n".join(md)
    files["report.html"] = markdown_to_html(files["report.md"], images=stage)
    files[".stage"] = stage
    return files


def write(files: dict[str, str], out_dir: str) -> list[str]:
    """Moves the staged figures into place, then the markdown and HTML, each whole."""
    stage = files.pop(".stage")
    written = []
    try:
        for name, content in files.items():
            target = os.path.join(out_dir, name)
            if name.endswith(".png"):
                os.replace(content, target)
            else:
                tmp = os.path.join(out_dir, f".tmp-{name}")
                with open(tmp, "w") as f:
                    f.write(content)
                os.replace(tmp, target)
            written.append(target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    return written


def report(runs: list[str], out_dir: str | None = None, frames: bool = True) -> dict:
    """Reads `runs`, writes report.md / report.html (and figures) to out_dir (default: the
    first run); returns the report's data and the paths written."""
    parts = [collect(r) for r in runs]
    data = merge(parts) if len(parts) > 1 else dict(parts[0], runs=[parts[0]["run"]], kinds=[parts[0]["kind"]])
    out_dir = out_dir or runs[0]
    if not os.path.isdir(out_dir):
        raise InputError(f"output directory {out_dir} does not exist")
    files = build(data, out_dir, frames=frames)
    try:
        paths = write(files, out_dir)
    except BaseException:
        shutil.rmtree(files.get(".stage", ""), ignore_errors=True)
        raise
    return {"data": data, "paths": paths, "markdown": files["report.md"]}


def tables(markdown: str) -> str:
    """The report's tables (and their headings), for the terminal."""
    keep, out, heading = False, [], ""
    for line in markdown.splitlines():
        if line.startswith("#"):
            heading = line
            keep = False
        elif line.startswith("|"):
            if not keep:
                out += ["", heading]
                keep = True
            out.append(line)
        else:
            keep = False
    return "\n".join(out).strip() + "\n"


# -- markdown -> HTML (the subset the report uses) ----------------------------------------------
def _inline(text: str) -> str:
    text = html.escape(text, quote=False)
    text = re.sub(r"`([^`]+)`", r"<code>\1</code>", text)
    text = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", text)
    return re.sub(r"(?<![\w*])\*([^*]+)\*(?![\w*])", r"<em>\1</em>", text)


def markdown_to_html(text: str, images: str | None = None) -> str:
    """Headings, pipe tables, images (embedded as data URIs when found in `images`, so the
    HTML is one self-contained file), bullet lists and paragraphs."""
    body, lines, i = [], text.splitlines(), 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
        elif m := re.match(r"^(#{1,6}) (.*)$", line):
            body.append(f"<h{len(m[1])}>{_inline(m[2])}</h{len(m[1])}>")
            i += 1
        elif line.startswith("|"):
            rows = []
            while i < len(lines) and lines[i].startswith("|"):
                rows.append([c.strip() for c in lines[i].strip().strip("|").split("|")])
                i += 1
            head, rest = rows[0], [r for r in rows[1:] if not all(re.fullmatch(r":?-+:?", c) for c in r)]
            body.append("<table><thead><tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr></thead><tbody>"
                        + "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>" for r in rest)
                        + "</tbody></table>")
        elif m := re.match(r"^!\[([^\]]*)\]\(([^)]+)\)$", line.strip()):
            src = m[2]
            local = os.path.join(images, src) if images else None
            if local and os.path.exists(local):
                with open(local, "rb") as f:
                    src = "data:image/png;base64," + base64.b64encode(f.read()).decode()
            body.append(f'<p><img alt="{html.escape(m[1])}" src="{src}" style="max-width:100%"></p>')
            i += 1
        elif line.startswith("- "):
            items = []
            while i < len(lines) and lines[i].startswith("- "):
                items.append(f"<li>{_inline(lines[i][2:])}</li>")
                i += 1
            body.append("<ul>" + "".join(items) + "</ul>")
        else:
            para = []
            while i < len(lines) and lines[i].strip() and not re.match(r"^(#|\||!\[|- )", lines[i]):
                para.append(lines[i])
                i += 1
            body.append(f"<p>{_inline(' '.join(para))}</p>")
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;line-height:1.4}"
             "table{border-collapse:collapse;margin:0.5em 0}td,th{border:1px solid #bbb;padding:3px 8px}"
             "th{background:#eee}code{background:#f4f4f4}")
    title = _inline(lines[0].lstrip("# ")) if lines else "report"
    return (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{title}</title><style>{style}</style>"
            f"</head><body>\n" + "\n".join(body) + "\n</body></html>\n")
