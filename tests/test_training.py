"""The paper's 1D CNN, its training loop, run directories, eval.py and compare-modes.

Trained on synthetic datasets (conftest.synthetic_rollout): what is tested is the estimator
and its pipeline, not the physics. XLA:CPU runs loop bodies slowly, so the sets are tiny.
"""

from __future__ import annotations

import csv
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import eval as eval_cli
import train as train_cli
from conftest import benchmark_script
from models.cnn import StiffnessCNN
from mjx_dlo import data, supervised
from mjx_dlo.errors import RunError

CONFIG = supervised.TrainConfig(epochs=40, patience=8, batch_size=8, lr=3e-3, chunk=20)


def test_cnn_is_the_papers_architecture():
    model = StiffnessCNN()
    x = jax.random.normal(jax.random.key(0), (3, 81, 75))
    variables = model.init(jax.random.key(1), x)
    params = variables["params"]
    kernels = [params[f"Conv_{i}"]["kernel"].shape for i in range(3)]
    assert kernels == [(7, 75, 64), (5, 64, 128), (3, 128, 256)]
    assert [params[f"Dense_{i}"]["kernel"].shape for i in range(2)] == [(256, 64), (64, 1)]
    assert set(variables["batch_stats"]) == {"BatchNorm_0", "BatchNorm_1", "BatchNorm_2"}
    n = sum(p.size for p in jax.tree.leaves(params))
    conv = (7 * 75 + 1) * 64 + (5 * 64 + 1) * 128 + (3 * 128 + 1) * 256
    assert n == conv + 2 * (64 + 128 + 256) + (256 + 1) * 64 + 64 + 1
    phi = model.apply(variables, x)
    assert phi.shape == (3,) and bool(((phi > 0) & (phi < 1)).all())
    # 'SAME' padding and average pooling: any sequence length is accepted.
    assert model.apply(variables, x[:, :40]).shape == (3,)


def test_normaliser_uses_the_training_rows_only():
    x = np.zeros((10, 4, 3), np.float32)
    x[:, :, 0] = np.arange(10)[:, None]
    norm = supervised.fit_normaliser(x[:5], std_floor=1e-4)
    np.testing.assert_allclose(norm["mean"], [2.0, 0.0, 0.0])
    np.testing.assert_allclose(norm["std"], [np.std(np.arange(5)), 1e-4, 1e-4], rtol=1e-6)


@pytest.fixture(scope="session")
def trained(tmp_path_factory, synthetic_data):
    out = str(tmp_path_factory.mktemp("runs") / "mode2")
    assert train_cli.main(["--task", "modes", "--data", synthetic_data[2], "--out", out, "--epochs", "40",
                           "--patience", "8", "--batch-size", "8", "--lr", "3e-3", "--quiet"]) == 0
    return out


def test_training_learns_and_writes_a_run(trained, synthetic_data):
    with open(os.path.join(trained, "metrics.json")) as f:
        m = json.load(f)
    for key in ("test_mae", "test_rmse", "val_mae", "n_train", "n_val", "n_test", "best_epoch", "epochs_run",
                "seconds"):
        assert key in m
    assert (m["n_train"], m["n_val"], m["n_test"]) == (48, 6, 6)
    ds = data.load(synthetic_data[2])
    parts = data.split(len(ds), 0)
    baseline = np.abs(ds.phi[parts["test"]] - ds.phi[parts["train"]].mean()).mean()
    assert m["test_mae"] < 0.5 * baseline, (m["test_mae"], baseline)
    # Early stopping with patience 8 and the best epoch's weights restored.
    with open(os.path.join(trained, "history.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == m["epochs_run"] <= 40
    val = np.array([float(r["val_loss"]) for r in rows])
    assert m["best_epoch"] == int(np.argmin(val)) + 1
    assert m["epochs_run"] == 40 or m["epochs_run"] == m["best_epoch"] + 8
    assert float(rows[m["best_epoch"] - 1]["val_mae"]) == pytest.approx(m["val_mae"], rel=1e-4)
    for name in ("errors.png", "run.json", "test_predictions.npz"):
        assert os.path.getsize(os.path.join(trained, name)) > 0
    assert os.path.isdir(os.path.join(trained, "checkpoint"))


def test_a_killed_training_resumes_to_the_same_numbers(tmp_path, trained, synthetic_data, monkeypatch):
    """Killed after its first chunk of epochs and run again, training continues from the saved
    state (weights, optimiser, best-so-far, key) and ends exactly where an uninterrupted run does."""
    again = str(tmp_path / "again")
    argv = ["--task", "modes", "--data", synthetic_data[2], "--out", again, "--epochs", "40", "--patience", "8",
            "--batch-size", "8", "--lr", "3e-3", "--quiet"]
    real_save = supervised._save_partial

    def save_then_die(path, fit):
        real_save(path, fit)
        raise KeyboardInterrupt

    monkeypatch.setattr(supervised, "_save_partial", save_then_die)
    monkeypatch.setattr(supervised, "SAVE_EVERY_S", 0.0)
    with pytest.raises(KeyboardInterrupt):
        train_cli.main(argv)
    monkeypatch.setattr(supervised, "_save_partial", real_save)
    assert os.path.isdir(os.path.join(again, "partial")) and not os.path.exists(os.path.join(again, "metrics.json"))
    assert eval_cli.main([again]) == 2  # an unfinished run is not a checkpoint to evaluate
    assert train_cli.main(argv) == 0
    metrics = {}
    for run in (trained, again):
        with open(os.path.join(run, "metrics.json")) as f:
            metrics[run] = json.load(f)
    for key in ("test_mae", "test_rmse", "val_mae", "best_epoch", "epochs_run"):
        assert metrics[again][key] == metrics[trained][key], key
    assert not os.path.exists(os.path.join(again, "partial"))


def test_the_step_drops_after_epochs_without_a_lower_validation_loss():
    """--lr-drop: every lr_patience epochs since the best validation loss, the Adam step is
    multiplied by lr_drop (ReduceLROnPlateau); the count is redone here from the history."""
    kx, ky = jax.random.split(jax.random.key(3))
    x = np.asarray(jax.random.normal(kx, (24, 12, 3)))
    y = np.asarray(jax.random.uniform(ky, (24,)))  # noise labels: the validation loss stalls
    config = supervised.TrainConfig(epochs=16, patience=16, batch_size=8, lr=1e-2, lr_drop=0.5, lr_patience=2,
                                    chunk=16)
    fit, _ = supervised.Trainer(config).run(x[:16], y[:16], x[16:], y[16:], quiet=True)
    best, best_epoch, drops = np.inf, -1, 0
    for epoch, val in enumerate(np.asarray(fit.history)[:, 1]):
        if val < best:
            best, best_epoch = val, epoch
        elif (epoch - best_epoch) % config.lr_patience == 0:
            drops += 1
    assert drops >= 2
    assert float(fit.opt_state.hyperparams["learning_rate"]) == pytest.approx(1e-2 * 0.5**drops, rel=1e-6)
    # train.py passes the supervised options through; unset, TrainConfig's own defaults hold
    given = train_cli._supervised_config(train_cli.parser().parse_args(["--lr-drop", "1", "--lr-patience", "3"]))
    assert (given.lr_drop, given.lr_patience) == (1.0, 3)
    assert train_cli._supervised_config(train_cli.parser().parse_args([])) == supervised.TrainConfig()
    given = train_cli._supervised_config(train_cli.parser().parse_args(
        ["--epochs", "7", "--patience", "5", "--batch-size", "16", "--lr", "0.01", "--seed", "3"]))
    assert given == supervised.TrainConfig(epochs=7, patience=5, batch_size=16, lr=0.01, seed=3)


def test_eval_reproduces_the_test_metrics(trained, capsys, synthetic_data):
    assert eval_cli.main([trained, "--per-episode"]) == 0
    out = capsys.readouterr().out
    with open(os.path.join(trained, "eval.json")) as f:
        ev = json.load(f)
    with open(os.path.join(trained, "metrics.json")) as f:
        m = json.load(f)
    assert ev["split"] == "test" and ev["n"] == m["n_test"]
    assert ev["mae"] == pytest.approx(m["test_mae"], rel=1e-5) and ev["rmse"] == pytest.approx(m["test_rmse"], rel=1e-5)
    assert "MAE" in out and "E_pred [Pa]" in out
    with open(os.path.join(trained, "eval_episodes.csv")) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == m["n_test"]
    r = rows[0]
    assert float(r["stiffness_pred_pa"]) == pytest.approx(10 ** (4 + 2 * float(r["phi_pred"])), rel=1e-5)
    # Another dataset: all of it by default.
    assert eval_cli.main([trained, "--data", synthetic_data[3], "--out", os.path.join(trained, "on3.json")]) == 0
    with open(os.path.join(trained, "on3.json")) as f:
        assert json.load(f)["n"] == 60


@pytest.mark.parametrize("argv, problem", [
    (["--task", "modes", "--out", "R"], "needs --data"),
    (["--task", "modes", "--data", "/nonexistent", "--out", "R"], "not a directory"),
    (["--task", "compare-modes", "--out", "R"], "needs --episodes"),
    (["--task", "compare-modes", "--episodes", "100", "--sizes", "a,b", "--out", "R"], "comma-separated"),
    (["--task", "modes", "--data", "D", "--out", "R", "--lr", "-1"], "positive float"),
    (["--task", "modes", "--data", "D", "--out", "R", "--lr-drop", "2"], "not a factor in (0, 1]"),
    (["--envs", "100"], "not a multiple of the episodes per PPO update"),
])
def test_train_bad_input_is_one_line_and_exit_2(tmp_path, capsys, argv, problem):
    argv = [str(tmp_path / a) if a in ("R", "D") else a for a in argv]
    assert train_cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0], err
    assert not (tmp_path / "R").exists()


def test_too_few_episodes_and_bad_runs_are_refused(tmp_path, capsys, synthetic_data, trained):
    tiny = str(tmp_path / "tiny")
    from conftest import synthetic_rollout

    data.generate(tiny, data.Generation(mode=2, impl="jax"), 8, envs=8, quiet=True, rollout=synthetic_rollout(2))
    assert train_cli.main(["--task", "modes", "--data", tiny, "--out", str(tmp_path / "r")]) == 2
    assert "too few episodes" in capsys.readouterr().err
    assert train_cli.main(["--task", "modes", "--data", synthetic_data[2], "--out", str(tmp_path / "r2"),
                           "--batch-size", "64"]) == 2
    assert "smaller than the batch size" in capsys.readouterr().err
    # A finished run of another config in the same place is refused.
    assert train_cli.main(["--task", "modes", "--data", synthetic_data[2], "--out", trained, "--lr", "1e-2"]) == 2
    assert "another config (train.batch_size: 8 -> 64)" in capsys.readouterr().err
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "run.json").write_text("{}")
    (tmp_path / "junk" / "checkpoint").mkdir()
    (tmp_path / "junk" / "metrics.json").write_text("{}")
    for run in (str(tmp_path / "junk"), str(tmp_path / "none"), synthetic_data[1]):
        assert eval_cli.main([run]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:"), err
    with pytest.raises(RunError):
        supervised.load_run(synthetic_data[1])


def test_compare_modes_with_learning_curves(tmp_path, synthetic_data):
    from mjx_dlo.compare import compare_modes

    root = os.path.dirname(synthetic_data[1])
    config = supervised.TrainConfig(epochs=6, patience=3, batch_size=8, chunk=6)
    out = str(tmp_path / "cmp")
    summary = compare_modes(out, 60, config, impl="jax", data_root=root, sizes=(16, 32), quiet=True, modes=(1, 3))
    assert set(summary) == {"1", "3"} and all(set(s) >= {"mae", "rmse", "n"} for s in summary.values())
    assert summary["1"]["n"] == 6
    for name in ("summary.json", "summary.md", "fig2.png", "sizes.json", "sizes.png"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    with open(os.path.join(out, "sizes.json")) as f:
        sizes = json.load(f)
    assert [r["n_train"] for r in sizes["3"]] == [16, 32, 48]  # 48: the whole training split
    md = open(os.path.join(out, "summary.md")).read()
    assert "0.0024" in md and "paper" in md
    # Run again: every finished piece is reused, the numbers are the same.
    assert compare_modes(out, 60, config, impl="jax", data_root=root, sizes=(16, 32), quiet=True,
                         modes=(1, 3)) == summary
    with pytest.raises(data.DataError if hasattr(data, "DataError") else Exception, match="--sizes"):
        compare_modes(str(tmp_path / "cmp2"), 60, config, impl="jax", data_root=root, sizes=(1000,), quiet=True,
                      modes=(1,))


def test_the_lr_drop_benchmark_writes_one_line_per_fit(tmp_path, synthetic_data, capsys):
    """benchmarks/cnn_lr_drop.py (the trial behind TrainConfig.lr_drop) on the synthetic sets:
    one JSON line per (seed, drop) fit, each that fit's own run's test metrics."""
    out = str(tmp_path / "fits.jsonl")
    root = os.path.dirname(synthetic_data[2])
    benchmark_script("cnn_lr_drop").main([root, out, "--modes", "2", "--seeds", "0", "--drops", "1,0.5",
                                          "--epochs", "3", "--patience", "3", "--batch-size", "8",
                                          "--lr-patience", "1"])
    with open(out) as f:
        rows = [json.loads(line) for line in f]
    assert [(r["mode"], r["seed"], r["lr_drop"], r["lr_patience"]) for r in rows] == [(2, 0, 1.0, 1), (2, 0, 0.5, 1)]
    assert all(0 < r["test_mae"] <= r["test_rmse"] < 1 and 1 <= r["epochs_run"] <= 3 for r in rows)
    assert [json.loads(line) for line in capsys.readouterr().out.splitlines()] == rows
