"""The mode CNNs at a constant Adam step against a dropping one (`train.py --lr-drop`).

    python benchmarks/cnn_lr_drop.py DATA_ROOT OUT.jsonl [--modes 1,2,3] [--seeds 0,1,2] [--drops 1,0.5]
                                     [--epochs N --patience N --batch-size N --lr-patience N]

DATA_ROOT holds mode1/, mode2/, mode3/ (a preset's RUN/modes/data). Every fit is
`supervised.train_run`'s with the default TrainConfig but for its seed (which also draws the
80/10/10 split, so a seed's fits share their test episodes), lr_drop and the options given
(tests use them to keep fits short). One JSON line per fit, appended as it ends.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from mjx_dlo import data, supervised  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("data_root")
    p.add_argument("out")
    p.add_argument("--modes", default="1")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--drops", default="1,0.5")
    options = ("epochs", "patience", "batch_size", "lr_patience")  # unset: TrainConfig's own
    for name in options:
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=int)
    args = p.parse_args(argv)
    given = {k: v for k in options if (v := getattr(args, k)) is not None}
    with tempfile.TemporaryDirectory() as runs:
        for mode in args.modes.split(","):
            data_dir = os.path.join(args.data_root, f"mode{mode}")
            dataset = data.load(data_dir)  # read once per mode, not once per fit
            for seed in map(int, args.seeds.split(",")):
                for drop in map(float, args.drops.split(",")):
                    config = supervised.TrainConfig(seed=seed, lr_drop=drop, **given)
                    run = os.path.join(runs, f"mode{mode}_seed{seed}_drop{drop}")
                    m = supervised.train_run(data_dir, run, config, quiet=True, figures=False, dataset=dataset)
                    row = {"mode": int(mode), "seed": seed, "lr_drop": drop, "lr_patience": config.lr_patience,
                           **{k: m[k] for k in ("test_mae", "test_rmse", "val_mae", "best_epoch", "epochs_run",
                                                "train_seconds", "device")}}
                    with open(args.out, "a") as f:
                        f.write(json.dumps(row) + "\n")
                    print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
