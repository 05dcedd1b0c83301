"""`python train.py --task compare-modes`: the paper's Sec. III-A from one command.

Generates (or reuses) a dataset per probing mode, trains one 1D CNN per mode on the same
80/10/10 split sizes, and writes summary.json, summary.md (ours beside the paper's) and
fig2.png. With `sizes`, it also trains on nested random subsets of each training split
(validation and test unchanged) and writes sizes.json and sizes.png: test MAE against the
number of training episodes. Every finished piece is kept, so a killed run continues where
it stopped when the same command is run again.
"""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable
from concurrent.futures import Future

import numpy as np

from mjx_dlo import data as datasets
from mjx_dlo import probes, supervised
from mjx_dlo._threads import on_a_thread
from mjx_dlo.config import DEFAULT_SCENE, MODES, named_scene
from mjx_dlo.errors import DataError, RunError
from mjx_dlo.figures import PAPER_MAE, learning_curves, mode_comparison, mode_name


def compare_modes(out: str, episodes: int, config: supervised.TrainConfig, impl: str = "auto", envs: int = 256,
                  data_root: str | None = None, data_seed: int = 0, sizes: tuple[int, ...] = (),
                  quiet: bool = False, overwrite: bool = False, modes: tuple[probes.ModeSpec, ...] = MODES,
                  scene: str = DEFAULT_SCENE, beside_generation: Beside | None = None) -> dict:
    """Modes 1-3 and any designed probe (`probes.Mode`; keyed "designed" in the outputs), their
    episodes run in `scene` (one of `config.SCENES`). `beside_generation`'s work (the preset's
    RL stage being built) starts once the generation's physics runs on the device, or after
    the generation where no simulated batch ran, and has ended before the CNNs train."""
    impl = datasets.resolve_generation_impl(impl)
    named_scene(scene, DataError)
    by_key = {m if isinstance(m, int) else probes.mode(m).label: m for m in modes}
    if len(by_key) != len(modes):
        raise DataError("each mode may appear once (and one designed probe at most)")
    n_train_max = len(datasets.split(episodes, config.seed)["train"])
    bad = [n for n in sizes if n > n_train_max or n < config.batch_size]
    if bad:
        raise DataError(f"--sizes {','.join(map(str, bad))}: each size must lie in "
                        f"[{config.batch_size} (batch size), {n_train_max} (training split)]")
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        raise RunError(f"output directory {parent} does not exist")
    spec = {"schema": supervised.RUN_SCHEMA, "task": "compare-modes", "episodes": episodes,
            "modes": [m if isinstance(m, int) else probes.mode(m).as_dict() for m in modes],
            "impl": impl, "data_seed": data_seed, "train": dataclasses.asdict(config)}
    if scene != DEFAULT_SCENE:  # the specs of runs made before named scenes stay valid
        spec["scene"] = scene
    spec_path = os.path.join(out, "run.json")
    if os.path.isdir(out) and os.listdir(out) and not overwrite:
        if not os.path.exists(spec_path):
            raise RunError(f"{out} is not empty and is not a compare-modes run; choose another --out")
        old = supervised._read_json(spec_path)
        if old != json.loads(json.dumps(spec)):
            raise RunError(f"{out} holds a compare-modes run of another config "
                                      f"({datasets._difference(old, json.loads(json.dumps(spec)))}); use --overwrite")
    os.makedirs(out, exist_ok=True)
    datasets._atomic_json(spec_path, spec)
    data_root = data_root or os.path.join(out, "data")
    os.makedirs(data_root, exist_ok=True)
    # Wall time per stage, summed over the invocations of a resumed run.
    timings_path = os.path.join(out, "timings.json")
    timings: dict[str, float] = supervised._read_json(timings_path) if os.path.exists(timings_path) else {}

    def clock(stage: str, t0: float) -> None:
        timings[stage] = timings.get(stage, 0.0) + time.perf_counter() - t0

    # 1. One dataset per mode (generation continues where a killed run stopped). MJX runs the
    # modes' batches together, `envs` episodes of each in one simulated batch (a GPU's rate
    # grows with the batch); the C engine runs them one mode after another.
    modes = tuple(by_key)  # from here on: 1, 2, 3 or "designed"
    data_dirs = {m: os.path.join(data_root, f"mode{m}") for m in modes}
    gens = {m: datasets.Generation.of(by_key[m], seed=data_seed, impl=impl, scene=scene) for m in modes}
    beside = beside_generation or Beside(None)
    beside.begin()  # its setup beside the generation's compile, before its steps (`Beside`)
    if impl == "native" or len(modes) == 1:
        for m in modes:
            t0 = time.perf_counter()
            meta = datasets.generate(data_dirs[m], gens[m], episodes, envs=envs, quiet=quiet)
            clock(f"generate_mode{m}_s", t0)
            timings[f"rejected_mode{m}"] = meta["rejected"]
    else:
        t0 = time.perf_counter()
        metas = datasets.generate_together([(data_dirs[m], gens[m]) for m in modes], episodes, envs=envs, quiet=quiet,
                                           started=beside.start)
        clock("generate_modes_s", t0)
        for m, meta in zip(modes, metas, strict=True):
            timings[f"rejected_mode{m}"] = meta["rejected"]
    beside.finish()

    # 2. One estimator per mode; all share one compiled training loop (same shapes).
    trainer = supervised.Trainer(config)
    results, errors = {}, {}
    loaded = {m: datasets.load(data_dirs[m], episodes) for m in modes}
    for m in modes:
        run = os.path.join(out, f"mode{m}")
        t0 = time.perf_counter()
        metrics = supervised.train_run(data_dirs[m], run, config, trainer=trainer, dataset=loaded[m], quiet=quiet,
                                       overwrite=overwrite)
        clock(f"train_mode{m}_s", t0)
        results[m] = metrics
        with np.load(os.path.join(run, "test_predictions.npz")) as z:
            errors[m] = z["phi_pred"] - z["phi"]

    write_summary(out, results, errors, {}, episodes, impl, timings)

    # 3. Learning curves on nested subsets of each training split.
    t0 = time.perf_counter()
    curves: dict[int, list[tuple[int, float]]] = {}
    if sizes:
        os.makedirs(os.path.join(out, "sizes"), exist_ok=True)
    for m in modes:
        for n in sizes:
            metrics = supervised.train_run(data_dirs[m], os.path.join(out, "sizes", f"mode{m}-n{n}"), config,
                                           n_train=n, trainer=trainer, dataset=loaded[m], quiet=quiet,
                                           figures=False, overwrite=overwrite)
            curves.setdefault(m, []).append((n, metrics["test_mae"]))
    if sizes:
        clock("train_sizes_s", t0)
        for m in modes:  # the whole training split closes each curve
            curves[m].append((results[m]["n_train"], results[m]["test_mae"]))
    return write_summary(out, results, errors, curves, episodes, impl, timings)


class Beside:
    """Runs `work` once: on a host thread from `start()` (called while the device is busy with
    other work), or in `finish()` where nothing started it (or where `threaded` is False).
    `finish` waits for it and raises its error. No `work`: both do nothing.

    `setup`, where given, runs before `work`, on a host thread from `begin()` (called before the
    device's work starts, while the host compiles it), and `start` waits for it. It is the part
    that touches the device (Simulators' Warp arrays, programs run), so that `work` only traces
    and compiles: Warp captures each of MuJoCo Warp's FFI calls as a CUDA graph the first times
    it runs (once per set of buffer addresses, so in any step that sees new ones) on the stream
    XLA runs its programs on, with that stream set as the device's stream for every thread. An
    array made beside a capture copies into it ("Warp copy error ... invalid argument"), and a
    program run beside one joins it ("capturing stream has unjoined work"; both on one H200)."""

    def __init__(self, work: Callable[[], None] | None, threaded: bool = True,
                 setup: Callable[[], None] | None = None):
        self.work, self.threaded, self.setup = work, threaded, setup
        self._setup: Future | None = None
        self._future: Future | None = None

    def begin(self) -> None:
        if self.work is None or self.setup is None or not self.threaded or self._setup is not None:
            return
        self._setup = on_a_thread(self.setup, "beside-setup")

    def start(self) -> None:
        if self.work is None or not self.threaded or self._future is not None:
            return
        if self._setup is not None and self._setup.exception() is not None:  # waits for it
            return  # `finish` raises its error
        work = self.work
        # The device's work may call back into Python (MJX's Warp step does, through FFI), and
        # a callback waits for the GIL that `work`'s tracing holds, by default up to 5 ms.
        interval = sys.getswitchinterval()
        sys.setswitchinterval(min(interval, 5e-4))

        def run() -> None:
            try:
                self._run(work)
            finally:
                sys.setswitchinterval(interval)

        self._future = on_a_thread(run, "beside")

    def finish(self) -> None:
        work, self.work = self.work, None  # never twice
        if self._future is not None:
            self._future.result()
        elif work is not None:
            self._run(work)

    def _run(self, work: Callable[[], None]) -> None:
        """`setup` (waited for where `begin` started it), then `work`."""
        if self._setup is not None:
            self._setup.result()
        elif self.setup is not None:
            self.setup()
        work()


def write_summary(out, results, errors, curves, episodes, impl, timings) -> dict:
    """summary.json, summary.md, fig2.png (and sizes.json, sizes.png) from finished runs."""
    modes = sorted(results, key=str)
    summary = {str(m): {"mae": results[m]["test_mae"], "rmse": results[m]["test_rmse"], "n": results[m]["n_test"],
                        "n_train": results[m]["n_train"], "best_epoch": results[m]["best_epoch"],
                        "paper_mae": PAPER_MAE.get(m)} for m in modes}
    datasets._atomic_json(os.path.join(out, "summary.json"), summary)
    mode_comparison(errors, os.path.join(out, "fig2.png"))
    if curves:
        datasets._atomic_json(os.path.join(out, "sizes.json"),
                              {str(m): [{"n_train": n, "test_mae": mae} for n, mae in curves[m]] for m in modes})
        learning_curves(curves, os.path.join(out, "sizes.png"))
    _write_markdown(os.path.join(out, "summary.md"), summary, results, curves, episodes, impl, timings)
    datasets._atomic_json(os.path.join(out, "timings.json"), timings)
    return summary


def _write_markdown(path, summary, results, curves, episodes, impl, timings) -> None:
    order = sorted(summary, key=lambda m: summary[m]["mae"])
    paper_modes = [m for m in summary if m in ("1", "2", "3")]
    paper_order = sorted(PAPER_MAE, key=PAPER_MAE.get)
    lines = [
        f"# Probing-mode comparison ({episodes} episodes per mode, {impl} physics)", "",
        "| mode | test MAE (ours) | test RMSE (ours) | test MAE (paper) | n test | n train | best epoch |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for m, s in summary.items():
        paper = f"{s['paper_mae']:.4f}" if s["paper_mae"] is not None else "-"
        lines.append(f"| {mode_name(m)} | {s['mae']:.4f} | {s['rmse']:.4f} | {paper} | {s['n']} | {s['n_train']} | "
                     f"{s['best_epoch']} |")
    lines += ["", f"Ordering by MAE, ours: {' < '.join(mode_name(m) for m in order)}; "
                  f"paper: {' < '.join(f'Mode {m}' for m in paper_order if str(m) in paper_modes)}.", ""]
    if curves:
        lines += ["## Test MAE against training episodes", "",
                  "| n train | " + " | ".join(mode_name(m) for m in sorted(curves, key=str)) + " |",
                  "| --- |" + " --- |" * len(curves)]
        sizes = sorted({n for c in curves.values() for n, _ in c})
        for n in sizes:
            row = [f"{dict(curves[m]).get(n, float('nan')):.4f}" for m in sorted(curves, key=str)]
            lines.append(f"| {n} | " + " | ".join(row) + " |")
        lines.append("")
    lines += ["## Wall time", "", "| stage | seconds |", "| --- | --- |"]
    lines += [f"| {k.removesuffix('_s')} | {v:.1f} |" for k, v in timings.items() if k.endswith("_s")]
    lines.append("")
    with open(path + ".tmp", "w") as f:
        f.write("\n".join(lines))
    os.replace(path + ".tmp", path)
