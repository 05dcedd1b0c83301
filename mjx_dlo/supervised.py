"""Supervised stiffness estimation from a probing mode's dataset (paper Sec. II-B).

Read top to bottom: the config, input normalisation, the compiled epoch loop (shuffle,
minibatch Adam steps, validation, early stopping, best weights kept, all inside one
`jax.jit`), then the run directory: an orbax checkpoint, metrics.json, history.csv,
test predictions and errors.png.

The compiled loop takes the training-set size as data, not shape: all the training sets of
`compare-modes --sizes` (and all three modes) share one compilation.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import shutil
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from models.cnn import StiffnessCNN
from mjx_dlo import data as datasets
from mjx_dlo.config import stiffness_from_phi
from mjx_dlo.errors import DataError, RunError
from mjx_dlo.progress import Progress

RUN_SCHEMA = 1
SAVE_EVERY_S = 30.0
"""Wall seconds between saves of an unfinished training's state (a killed run loses at most this)."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    epochs: int = 400
    """Most training epochs (paper: up to 400)."""
    patience: int = 40
    """Early stopping: stop after this many epochs without a lower validation loss (paper:
    40); the weights of the best epoch are restored."""
    batch_size: int = 64
    """Minibatch size (the paper gives none). The last partial minibatch of an epoch is
    dropped; the order is reshuffled every epoch, so every episode is used."""
    lr: float = 1e-3
    """Adam step size at the start (the paper gives none; PyTorch's default)."""
    lr_drop: float = 0.5
    """The step is multiplied by this after every lr_patience epochs without a lower validation
    loss (PyTorch's ReduceLROnPlateau); 1 keeps it constant. 0.5 since the thirty-seventh
    session's trial (benchmarks/cnn_lr_drop.py on the paper preset's three 10,000-episode
    datasets, 3 seeds each): test MAE 1.9-4.5x lower than the constant step in all 9 pairs
    (benchmarks/results/cnn_lr_drop_h200_2026-12-22/)."""
    lr_patience: int = 10
    """Epochs without a lower validation loss before each drop of the step (with lr_drop < 1)."""
    seed: int = 0
    """Seeds the 80/10/10 split, the initial weights and the minibatch order."""
    std_floor: float = 1e-4
    """Smallest per-channel standard deviation in the input normalisation [m]: a channel
    that hardly moves (a pinned node) is not blown up into numerical noise."""
    chunk: int = 10
    """Epochs per compiled call; between calls the host reports progress."""

    def __post_init__(self):
        for name in ("epochs", "patience", "batch_size", "chunk", "lr_patience"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1")
        if not self.lr > 0:
            raise ValueError("lr must be positive")
        if not 0 < self.lr_drop <= 1:
            raise ValueError("lr_drop must be in (0, 1]")


# -- normalisation -------------------------------------------------------------------------
def fit_normaliser(features: np.ndarray, std_floor: float) -> dict[str, np.ndarray]:
    """Per-channel mean and std over episodes and time, from the training split only."""
    flat = features.reshape(-1, features.shape[-1]).astype(np.float64)
    return {"mean": flat.mean(0).astype(np.float32), "std": np.maximum(flat.std(0), std_floor).astype(np.float32)}


# -- the compiled epoch loop ---------------------------------------------------------------
class Fit(struct.PyTreeNode):
    params: dict
    batch_stats: dict
    opt_state: optax.OptState
    best_params: dict
    best_stats: dict
    best_val: jax.Array  # lowest validation loss so far
    best_epoch: jax.Array  # its epoch (0-based), -1 before the first
    epoch: jax.Array  # epochs run
    history: jax.Array  # (epochs, 3): train loss, val loss, val MAE; NaN where not run
    key: jax.Array  # raw uint32 key data (jax.random.key_data), so that orbax can store it


def _forward(model, params, stats, x, norm, train: bool):
    x = (x - norm["mean"]) / norm["std"]
    if train:
        return model.apply({"params": params, "batch_stats": stats}, x, train=True, mutable=["batch_stats"])
    return model.apply({"params": params, "batch_stats": stats}, x, train=False)


class Trainer:
    """One model, optimiser and config; `run` trains to early stopping."""

    def __init__(self, config: TrainConfig, model: StiffnessCNN | None = None):
        self.config = config
        self.model = model or StiffnessCNN()
        # The step is a hyperparameter in the optimiser's state, so that the epoch loop can lower it.
        self.tx = optax.inject_hyperparams(optax.adam)(learning_rate=config.lr)
        self._chunk = jax.jit(self._epochs)
        # One compile: run eagerly, Flax's initialisers are dozens of small ones (a 2-core CPU:
        # 5.5 s eagerly, 1.6 s jitted; the same values).
        self._init = jax.jit(self._fresh, static_argnums=1)

    def init(self, key, example: np.ndarray) -> Fit:
        """A fresh Fit for episodes shaped like example's (its values are not read)."""
        return self._init(key, tuple(example.shape[1:]))

    def _fresh(self, key, shape: tuple[int, ...]) -> Fit:
        init_key, key = jax.random.split(key)
        variables = self.model.init(init_key, jnp.zeros((1, *shape)), train=False)
        params, stats = variables["params"], variables["batch_stats"]
        history = jnp.full((self.config.epochs, 3), jnp.nan)
        return Fit(params=params, batch_stats=stats, opt_state=self.tx.init(params), best_params=params,
                   best_stats=stats, best_val=jnp.array(jnp.inf), best_epoch=jnp.array(-1), epoch=jnp.array(0),
                   history=history, key=jax.random.key_data(key))

    def finished(self, fit: Fit) -> bool:
        epoch, best = int(fit.epoch), int(fit.best_epoch)
        return epoch >= self.config.epochs or epoch >= best + 1 + self.config.patience

    def _epochs(self, fit: Fit, x_train, y_train, n_train, x_val, y_val, norm, stop_at) -> Fit:
        """Epochs from fit.epoch until stop_at or early stopping: one compiled while loop."""
        cfg, model, tx = self.config, self.model, self.tx
        bs = cfg.batch_size
        capacity = x_train.shape[0]

        def loss_fn(params, stats, x, y):
            pred, updates = _forward(model, params, stats, x, norm, train=True)
            return jnp.mean((pred - y) ** 2), updates["batch_stats"]

        def sgd_step(i, carry):
            params, stats, opt_state, order, total = carry
            idx = jax.lax.dynamic_slice(order, (i * bs,), (bs,))
            (loss, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, stats, x_train[idx], y_train[idx])
            updates, opt_state = tx.update(grads, opt_state, params)
            return optax.apply_updates(params, updates), stats, opt_state, order, total + loss

        def one_epoch(fit: Fit) -> Fit:
            key, sub = jax.random.split(jax.random.wrap_key_data(fit.key))
            # A random order of the first n_train rows (the rest of the buffer sorts last).
            noise = jax.random.uniform(sub, (capacity,))
            order = jnp.argsort(jnp.where(jnp.arange(capacity) < n_train, noise, 2.0))
            steps = n_train // bs
            params, stats, opt_state, _, total = jax.lax.fori_loop(
                0, steps, sgd_step, (fit.params, fit.batch_stats, fit.opt_state, order, jnp.zeros(())))
            pred = _forward(model, params, stats, x_val, norm, train=False)
            val_loss = jnp.mean((pred - y_val) ** 2)
            val_mae = jnp.mean(jnp.abs(pred - y_val))
            better = val_loss < fit.best_val
            drop = ~better & ((fit.epoch - fit.best_epoch) % cfg.lr_patience == 0)  # epochs since the best
            lr = opt_state.hyperparams["learning_rate"] * jnp.where(drop, cfg.lr_drop, 1.0)
            opt_state = opt_state._replace(hyperparams={**opt_state.hyperparams, "learning_rate": lr})
            pick = lambda new, old: jax.tree.map(lambda a, b: jnp.where(better, a, b), new, old)  # noqa: E731
            row = jnp.stack([total / steps, val_loss, val_mae])
            return fit.replace(
                params=params, batch_stats=stats, opt_state=opt_state, key=jax.random.key_data(key),
                best_params=pick(params, fit.best_params), best_stats=pick(stats, fit.best_stats),
                best_val=jnp.where(better, val_loss, fit.best_val),
                best_epoch=jnp.where(better, fit.epoch, fit.best_epoch),
                epoch=fit.epoch + 1, history=fit.history.at[fit.epoch].set(row),
            )

        def running(fit: Fit):
            return (fit.epoch < stop_at) & (fit.epoch < fit.best_epoch + 1 + cfg.patience)

        return jax.lax.while_loop(running, one_epoch, fit)

    def run(self, x_train, y_train, x_val, y_val, n_train: int | None = None, label: str = "",
            quiet: bool = False, resume: Callable[[Fit], Fit | None] | None = None,
            save: Callable[[Fit], None] | None = None) -> tuple[Fit, dict]:
        """Trains on the first n_train rows of x_train (all by default) to early stopping.

        `save(fit)` is called after every chunk of epochs; `resume(template)` may return a
        saved fit to continue from. The fit carries its key, so a resumed run draws the same
        minibatches as an uninterrupted one and ends with the same weights.
        """
        cfg = self.config
        n_train = len(x_train) if n_train is None else n_train
        if n_train < cfg.batch_size:
            raise DataError(f"the training split ({n_train} episodes) is smaller than the batch size "
                            f"{cfg.batch_size}: use more episodes or a smaller --batch-size")
        norm = {k: jnp.asarray(v) for k, v in fit_normaliser(x_train[:n_train], cfg.std_floor).items()}
        args = [jnp.asarray(a) for a in (x_train, y_train)] + [jnp.asarray(n_train)] + \
               [jnp.asarray(a) for a in (x_val, y_val)]
        fit = self.init(jax.random.key(cfg.seed), x_train)
        restored = resume(fit) if resume is not None else None
        if restored is not None:
            fit = restored
        bar = Progress(cfg.epochs, "epochs", label, done=int(fit.epoch), quiet=quiet)
        while not self.finished(fit):
            stop_at = min(int(fit.epoch) + cfg.chunk, cfg.epochs)
            fit = self._chunk(fit, *args, norm, jnp.asarray(stop_at))
            if save is not None:
                save(fit)
            bar.update(int(fit.epoch), f"val loss {float(fit.best_val):.2e} (best epoch {int(fit.best_epoch) + 1})")
        bar.close()
        return fit, {k: np.asarray(v) for k, v in norm.items()}


def predict(model: StiffnessCNN, variables: dict, norm: dict, x: np.ndarray, batch: int = 1024) -> np.ndarray:
    """phi for every episode of x (n, T, C), in fixed-size chunks (one compile)."""
    apply = _predict_fn(model)
    size = min(batch, len(x))
    out = []
    for i in range(0, len(x), size):
        chunk = x[i:i + size]
        pad = size - len(chunk)
        if pad:
            chunk = np.concatenate([chunk, np.zeros((pad, *chunk.shape[1:]), chunk.dtype)])
        out.append(np.asarray(apply(variables["params"], variables["batch_stats"], jnp.asarray(chunk), norm))[:size - pad])
    return np.concatenate(out)


_PREDICT: dict = {}


def _predict_fn(model):
    key = (tuple(model.channels), tuple(model.kernels), model.hidden)
    if key not in _PREDICT:
        _PREDICT[key] = jax.jit(lambda p, s, x, norm: _forward(model, p, s, x, norm, train=False))
    return _PREDICT[key]


def errors_of(pred: np.ndarray, phi: np.ndarray) -> dict[str, float]:
    err = pred - phi
    return {"mae": float(np.abs(err).mean()), "rmse": float(np.sqrt((err**2).mean())), "n": int(len(err))}


# -- run directories -----------------------------------------------------------------------
def _run_spec(data_dir: str, dataset: datasets.Dataset, config: TrainConfig, n_train: int | None) -> dict:
    return json.loads(json.dumps({
        "schema": RUN_SCHEMA, "task": "modes", "model": "StiffnessCNN",
        "model_config": {f.name: getattr(StiffnessCNN(), f.name) for f in dataclasses.fields(StiffnessCNN)
                         if f.name in ("channels", "kernels", "hidden")},
        "data": os.path.abspath(data_dir), "data_identity": dataset.meta["identity"], "episodes": len(dataset),
        "mode": dataset.meta["mode"], "train": dataclasses.asdict(config), "n_train_limit": n_train,
    }))


def train_run(data_dir: str, out: str, config: TrainConfig, n_train: int | None = None,
              overwrite: bool = False, quiet: bool = False, figures: bool = True, trainer: Trainer | None = None,
              dataset: datasets.Dataset | None = None) -> dict:
    """Trains the 1D CNN on one dataset and writes the run directory `out`.

    A finished run of the same spec in `out` is reused (its metrics returned); one of another
    spec is refused unless `overwrite`. `n_train` limits training to that prefix of the
    (random-order) training split, with validation and test unchanged.
    """
    dataset = dataset if dataset is not None else datasets.load(data_dir)
    spec = _run_spec(data_dir, dataset, config, n_train)
    if os.path.exists(out):
        if not os.path.isdir(out):
            raise RunError(f"{out} exists and is not a directory")
        done = os.path.exists(os.path.join(out, "metrics.json"))
        old = _read_json(os.path.join(out, "run.json")) if os.path.exists(os.path.join(out, "run.json")) else None
        if overwrite or (old is None and not os.listdir(out)):
            shutil.rmtree(out)
        elif old is None:
            raise RunError(f"{out} is not empty and is not a training run; choose another --out")
        elif old != spec:
            raise RunError(f"{out} holds a run of another config ({datasets._difference(old, spec)}); "
                           "use --overwrite or another --out")
        elif done:
            return _read_json(os.path.join(out, "metrics.json"))
        # else: an interrupted run of the same spec, continued from its last saved chunk
    parent = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(parent):
        raise RunError(f"output directory {parent} does not exist")
    t0 = time.perf_counter()
    parts = datasets.split(len(dataset), config.seed)
    train = parts["train"] if n_train is None else parts["train"][:n_train]
    if n_train is not None and n_train > len(parts["train"]):
        raise DataError(f"--sizes {n_train} is larger than the training split ({len(parts['train'])})")
    if len(train) < config.batch_size:
        raise DataError(f"the training split ({len(train)} episodes) is smaller than the batch size "
                        f"{config.batch_size}: use more episodes or a smaller --batch-size")
    os.makedirs(out, exist_ok=True)
    _write_json(os.path.join(out, "run.json"), spec)
    partial = os.path.abspath(os.path.join(out, "partial"))
    last_save = [time.perf_counter()]

    def save(fit):  # at most every SAVE_EVERY_S: a save costs more than a chunk on a GPU
        if time.perf_counter() - last_save[0] >= SAVE_EVERY_S:
            _save_partial(partial, fit)
            last_save[0] = time.perf_counter()
    trainer = trainer or Trainer(config)
    x, y = dataset.features, dataset.phi.astype(np.float32)
    # The buffer is the whole training split (same shape for every n_train): one compile.
    fit, norm = trainer.run(x[parts["train"]], y[parts["train"]], x[parts["val"]], y[parts["val"]],
                            n_train=len(train), label=f"mode {dataset.meta['mode']} n={len(train)} ", quiet=quiet,
                            resume=lambda template: _restore_partial(partial, template), save=save)
    train_seconds = time.perf_counter() - t0
    variables = {"params": fit.best_params, "batch_stats": fit.best_stats}
    pred_test = predict(trainer.model, variables, norm, x[parts["test"]])
    pred_val = predict(trainer.model, variables, norm, x[parts["val"]])
    test, val = errors_of(pred_test, y[parts["test"]]), errors_of(pred_val, y[parts["val"]])

    save_checkpoint(out, variables, norm)
    history = np.asarray(fit.history)[: int(fit.epoch)]
    with open(os.path.join(out, "history.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["epoch", "train_loss", "val_loss", "val_mae"])
        for i, (tl, vl, vm) in enumerate(history, start=1):
            w.writerow([i, f"{tl:.6e}", f"{vl:.6e}", f"{vm:.6e}"])
    ids = dataset.episode[parts["test"]]
    np.savez(os.path.join(out, "test_predictions.npz"), episode=ids, phi=y[parts["test"]], phi_pred=pred_test,
             stiffness=dataset.stiffness[parts["test"]], stiffness_pred=stiffness_from_phi(pred_test.astype(np.float64)))
    if figures:
        from mjx_dlo.figures import error_distribution

        error_distribution(pred_test - y[parts["test"]], os.path.join(out, "errors.png"),
                           f"Mode {dataset.meta['mode']}, 1D CNN, test split")
    metrics = {
        "test_mae": test["mae"], "test_rmse": test["rmse"], "val_mae": val["mae"], "val_rmse": val["rmse"],
        "n_train": int(len(train)), "n_val": int(len(parts["val"])), "n_test": int(len(parts["test"])),
        "best_epoch": int(fit.best_epoch) + 1, "epochs_run": int(fit.epoch), "seconds": time.perf_counter() - t0,
        "train_seconds": train_seconds, "mode": dataset.meta["mode"], "device": str(jax.devices()[0]),
    }
    _write_json(os.path.join(out, "metrics.json"), metrics)  # its presence marks a finished run
    shutil.rmtree(partial, ignore_errors=True)
    return metrics


def _save_partial(path: str, fit: Fit) -> None:
    """The whole training state after a chunk of epochs (orbax writes to a temporary
    directory and renames it, so a kill leaves the previous chunk's state)."""
    import orbax.checkpoint as ocp

    ckpt = ocp.StandardCheckpointer()
    ckpt.save(path + ".new", jax.device_get(fit))
    ckpt.wait_until_finished()
    if os.path.exists(path):
        shutil.rmtree(path)
    os.replace(path + ".new", path)


def _restore_partial(path: str, template: Fit) -> Fit | None:
    import orbax.checkpoint as ocp

    if os.path.exists(path + ".new") and not os.path.exists(path):
        os.replace(path + ".new", path)  # killed between the save and the rename
    shutil.rmtree(path + ".new", ignore_errors=True)
    if not os.path.isdir(path):
        return None
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
    try:
        return ocp.StandardCheckpointer().restore(path, abstract)
    except Exception:  # a partial state from other code or a torn write: start over
        shutil.rmtree(path, ignore_errors=True)
        return None


def save_checkpoint(out: str, variables: dict, norm: dict) -> None:
    import orbax.checkpoint as ocp

    tree = {"params": variables["params"], "batch_stats": variables["batch_stats"],
            "norm": {k: np.asarray(v) for k, v in norm.items()}}
    path = os.path.abspath(os.path.join(out, "checkpoint"))
    shutil.rmtree(path, ignore_errors=True)  # left by a run killed before its metrics.json
    ckpt = ocp.StandardCheckpointer()
    ckpt.save(path, jax.device_get(tree))
    ckpt.wait_until_finished()


def load_run(run: str) -> dict:
    """A finished modes run: its spec, metrics, model and variables. RunError otherwise."""
    spec_path, metrics_path, ckpt = (os.path.join(run, n) for n in ("run.json", "metrics.json", "checkpoint"))
    if not os.path.isdir(run):
        raise RunError(f"{run} is not a run directory")
    if not os.path.exists(spec_path) or not os.path.isdir(ckpt):
        raise RunError(f"{run} is not a checkpoint of train.py (no run.json or checkpoint/)")
    if not os.path.exists(metrics_path):
        raise RunError(f"{run} is an unfinished run (no metrics.json): train it again")
    spec = _read_json(spec_path)
    if spec.get("schema") != RUN_SCHEMA or spec.get("task") != "modes":
        raise RunError(f"{run} is not a modes run of schema {RUN_SCHEMA}")
    import orbax.checkpoint as ocp

    try:
        tree = ocp.StandardCheckpointer().restore(os.path.abspath(ckpt))
    except Exception as e:  # orbax raises many kinds; the user needs one line
        raise RunError(f"{run}: the checkpoint cannot be read ({type(e).__name__})") from None
    model = StiffnessCNN(**{k: tuple(v) if isinstance(v, list) else v for k, v in spec["model_config"].items()})
    return {"spec": spec, "metrics": _read_json(metrics_path), "model": model,
            "variables": {"params": tree["params"], "batch_stats": tree["batch_stats"]},
            "norm": {k: jnp.asarray(v) for k, v in tree["norm"].items()}}


def _read_json(path: str):
    return datasets.read_json(path, RunError)


def _write_json(path: str, obj) -> None:
    datasets._atomic_json(path, obj)
