"""`python train.py --preset paper`: the paper's whole pipeline from one command.

Stages, in order, each kept when finished so that the same command run again continues:
1. compare-modes (`mjx_dlo.compare`): a dataset of scripted episodes per probing mode and one
   1D CNN per mode (Sec. III-A). Generation is saved shard by shard and training saves its
   whole state every 30 s, so a kill loses at most one shard or 30 s of training.
2. active perception (`mjx_dlo.active`, Sec. II-C/III-B): behaviour cloning, estimator
   pretraining, joint PPO training, checkpointed every `checkpoint_every` episodes; stopped
   cleanly by `time_limit`; a finished run evaluates itself on 100 fresh episodes.
Then `stages.json` and `stages.md` at the top of the run: wall time per stage (summed over
all invocations of a resumed run), the time of each invocation that no stage holds (its start and
imports, the setup between stages, writes), and our numbers beside the paper's.

The stages share nothing but the run directory, so each can also run alone (`train.py --task
compare-modes`, `train.py --task active`).
"""

from __future__ import annotations

import dataclasses
import os
import time
from typing import TYPE_CHECKING

from mjx_dlo.errors import InputError

if TYPE_CHECKING:  # the stages import JAX, Brax and MuJoCo; train.py's --help and bad input need none
    from mjx_dlo import active, supervised


@dataclasses.dataclass(frozen=True)
class Preset:
    """The scale of a whole pipeline."""

    name: str
    """What `--preset` calls it."""
    mode_episodes: int
    """Scripted episodes per probing mode (paper: 10,000)."""
    active_episodes: int
    """Phase-3 (joint PPO) training episodes (paper: 60,000)."""
    envs: int
    """Parallel simulated episodes of RL, unless `--envs` says otherwise. The paper's 12,000 run its
    60,000 episodes as exactly 5 iterations. Until the thirty-eighth session it was 12,288 (61,440
    episodes, as 15 of 4,096 would be): on one H200 joint training took 0.77x the time of 4,096's
    at the same moving MAE (README, thirty-fifth session), and on one H100 112.6-115.0 s per
    12,288-episode iteration (thirty-eighth), so the 1,440 episodes past the paper's cost ~13 s."""
    generation_envs: int
    """Parallel scripted episodes of each mode per generation batch, unless `--generation-envs`
    says otherwise; MJX simulates the three modes' batches as one of 3x as many episodes
    (`data.generate_together`). The paper's 10,240 hold a mode's 10,000 episodes and 240 rejected
    ones in one batch, where batches of 4,096 would simulate three (12,288: a short last batch runs
    at the compiled size) at a smaller batch's lower rate. The episodes are the same either way.
    Until the fortieth session each mode ran alone, at 10,240 episodes a batch: 50.5-51.8 s of
    simulation per mode on one H100 (1,580-1,620 simulated s per wall s), where the bench's whole
    episodes ran 1,845-1,987 at 32,768-65,536."""


PRESETS = {"paper": Preset("paper", mode_episodes=10_000, active_episodes=60_000, envs=12_000, generation_envs=10_240)}

PAPER_ACTIVE = {"eval_mae": 0.0192, "eval_rmse": 0.0252, "episodes": 60_000}
"""Sec. III-B: the active framework's error on phi over 100 episodes, after 60,000 episodes."""


def run_paper(out: str, preset: Preset, modes_config: supervised.TrainConfig, active_config: active.ActiveConfig,
              impl: str = "auto", time_limit: float | None = None, quiet: bool = False,
              data_root: str | None = None, env=None, compile_ahead: bool = True,
              started: float | None = None, prepare_during_generation: bool = False) -> dict:
    """Runs (or continues) the whole pipeline in `out`; returns the stages summary.

    `time_limit` [s] bounds this invocation: compare-modes always runs to its end (it is
    kill-safe), the active stage gets what is left and pauses with a checkpoint. `env`
    replaces the active-perception environment (tests); `data_root` is where the datasets are
    kept (default `out/modes/data`); `compile_ahead` is `active.train`'s. `started` (a
    `time.time()`) is when this invocation began, for its wall time (default: now; train.py
    passes its process's start, before the imports). `prepare_during_generation`: a fresh RL
    stage's trainers and learner are built on a host thread while the generation's step
    compiles, and its two compiles are traced and started on one while the generation's
    physics runs (the host idles then; not yet run to its end on a GPU, where two earlier forms
    of it broke Warp's graph captures: `compare.Beside`); False: after the generation, the
    compiles beside the CNNs (the forty-sixth session's order, 905 s on one H100). Either way
    the same numbers.
    """
    from mjx_dlo import active, compare

    if active_config.episodes != preset.active_episodes:
        raise InputError(f"the {preset.name} preset trains {preset.active_episodes} active episodes, "
                         f"not {active_config.episodes}")
    started = time.time() if started is None else started
    os.makedirs(out, exist_ok=True)
    modes_run, active_run = os.path.join(out, "modes"), os.path.join(out, "active")
    before = _stage_total(modes_run, active_run)  # earlier invocations' stages (a killed one's too)

    def stages(status: str) -> dict:  # stages.json, this invocation's wall time beside its stages'
        invocations = (_read(os.path.join(out, "stages.json")) or {}).get("invocations", [])
        invocation = {"wall_seconds": round(time.time() - started, 2),
                      "stage_seconds": round(_stage_total(modes_run, active_run) - before, 2)}
        return write_stages(out, preset, modes_run, active_run, status, active_config.scene, [*invocations, invocation])

    prepared, built = None, None
    # Only a fresh RL stage is built ahead; one that resumes or is done builds its own or nothing.
    ahead = compile_ahead and not active.has_checkpoint(active_run) and not _finished(active_run, active_config)

    def wanted() -> bool:  # a fresh RL stage, and time left for it in this invocation
        return ahead and (time_limit is None or time.time() - started < time_limit)

    def build() -> None:  # a fresh RL stage's trainers and learner: what runs on the device (`compare.Beside`)
        nonlocal built
        if wanted():
            built = active.build(active_config, env=env, impl=impl)

    def prepare() -> None:  # the rest, on the host: phase 3's step and the side rollout compiling
        nonlocal prepared
        if wanted():
            prepared = active.prepare(active_config, env=env, impl=impl, built=built)

    compare.compare_modes(modes_run, preset.mode_episodes, modes_config, impl=impl, envs=preset.generation_envs,
                          data_root=data_root, quiet=quiet, scene=active_config.scene,
                          beside_generation=compare.Beside(prepare, threaded=prepare_during_generation, setup=build))
    left = None if time_limit is None else time_limit - (time.time() - started)
    if left is not None and left <= 0:
        return stages("paused")
    if _finished(active_run, active_config):
        return stages("finished")  # nothing left to run
    summary = active.train(active_run, active_config, env=env, impl=impl, resume=True, quiet=quiet,
                           time_limit=left, compile_ahead=compile_ahead, prepared=prepared)
    return stages(summary["status"])


def _finished(run: str, config: active.ActiveConfig) -> bool:
    """Whether `run` holds this config's finished, evaluated run (then nothing is left to do;
    any other run goes to `active.train`, which continues it or says why it cannot)."""
    from mjx_dlo.active import config_spec

    metrics, spec = _read(os.path.join(run, "metrics.json")), _read(os.path.join(run, "run.json"))
    return bool(metrics and spec and metrics.get("status") == "finished"
                and metrics.get("episodes", 0) >= config.episodes
                and spec.get("config") == config_spec(config)
                and os.path.exists(os.path.join(run, "eval.json")))


def _records(modes_run: str, active_run: str) -> tuple[dict, dict, dict | None]:
    """What the two stages wrote of themselves: compare-modes' timings, the RL stage's metrics and
    its evaluation (None before it)."""
    timings = _read(os.path.join(modes_run, "timings.json")) or {}
    metrics = _read(os.path.join(active_run, "metrics.json")) or {}
    return timings, metrics, metrics.get("eval") or _read(os.path.join(active_run, "eval.json"))


def _stages(timings: dict, metrics: dict, evaluation: dict | None) -> list[tuple[str, float]]:
    """(stage, wall seconds summed over invocations), from `_records`."""
    stages = [(k.removesuffix("_s"), float(v)) for k, v in timings.items() if k.endswith("_s")]
    stages += [(f"active_{k}", float(v)) for k, v in metrics.get("seconds", {}).items()]
    if evaluation and "seconds" in evaluation:
        stages.append(("active_eval", float(evaluation["seconds"])))
    return stages


def _stage_total(modes_run: str, active_run: str) -> float:
    return sum(s for _, s in _stages(*_records(modes_run, active_run)))


def write_stages(out: str, preset: Preset, modes_run: str, active_run: str, status: str, scene: str,
                 invocations: list[dict] | None = None) -> dict:
    """stages.json and stages.md from what the two stages wrote (in `scene`, a `config.SCENES`
    name). `invocations`: each invocation's {"wall_seconds", "stage_seconds"}, its wall time and
    the stage time it added; what the second leaves of the first no stage holds."""
    from mjx_dlo.data import _atomic_json
    from mjx_dlo.figures import PAPER_MAE

    timings, metrics, evaluation = _records(modes_run, active_run)
    stages = _stages(timings, metrics, evaluation)
    invocations = invocations or []
    modes = _read(os.path.join(modes_run, "summary.json")) or {}
    result = {
        "preset": dataclasses.asdict(preset), "scene": scene, "status": status,
        "stages": [{"stage": name, "seconds": round(s, 2)} for name, s in stages],
        "total_seconds": round(sum(s for _, s in stages), 2),
        "invocations": invocations,
        "outside_stages_seconds": round(sum(i["wall_seconds"] - i["stage_seconds"] for i in invocations), 2),
        "modes": {m: {"mae": s["mae"], "rmse": s["rmse"], "paper_mae": PAPER_MAE.get(int(m))} for m, s in modes.items()},
        "active": {"episodes": metrics.get("episodes"), "status": metrics.get("status"),
                   "eval": {k: evaluation[k] for k in ("deterministic", "sampled") if evaluation and k in evaluation},
                   "paper": PAPER_ACTIVE},
    }
    _atomic_json(os.path.join(out, "stages.json"), result)
    _write(os.path.join(out, "stages.md"), _markdown(result))
    return result


def _markdown(r: dict) -> str:
    lines = [f"# The paper's pipeline ({r['preset']['name']} preset, scene {r['scene']}): {r['status']}", "",
             "| stage | wall time [s] |", "| --- | --- |"]
    lines += [f"| {s['stage']} | {s['seconds']:.1f} |" for s in r["stages"]]
    lines += [f"| **total** | **{r['total_seconds']:.1f}** |"]
    if r["invocations"]:  # a killed invocation's stages count above, its wall time nowhere
        n = len(r["invocations"])
        lines += [f"| outside the stages: start, imports, setup, writes ({n} invocation{'s' * (n > 1)}) | "
                  f"{r['outside_stages_seconds']:.1f} |",
                  f"| **with it** | **{r['total_seconds'] + r['outside_stages_seconds']:.1f}** |"]
    lines += ["",
              "| result | ours | paper |", "| --- | --- | --- |"]
    for m, s in sorted(r["modes"].items()):
        paper = f"{s['paper_mae']:.4f}" if s["paper_mae"] is not None else "-"
        lines.append(f"| Mode {m} test MAE (1D CNN) | {s['mae']:.4f} | {paper} |")
    det = r["active"]["eval"].get("deterministic")
    if det:
        lines.append(f"| active eval MAE (deterministic policy) | {det['eval_mae']:.4f} | {PAPER_ACTIVE['eval_mae']} |")
        lines.append(f"| active eval RMSE (deterministic policy) | {det['eval_rmse']:.4f} | "
                     f"{PAPER_ACTIVE['eval_rmse']} |")
    trained = r["active"]["episodes"]
    lines.append(f"| active training episodes | {'not started' if trained is None else trained} | "
                 f"{PAPER_ACTIVE['episodes']} |")
    return "\n".join(lines) + "\n"


def _read(path: str) -> dict | None:
    from mjx_dlo.supervised import _read_json

    return _read_json(path) if os.path.exists(path) else None


def _write(path: str, text: str) -> None:
    with open(path + ".tmp", "w") as f:
        f.write(text)
    os.replace(path + ".tmp", path)
