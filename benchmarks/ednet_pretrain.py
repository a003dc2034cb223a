"""Does pre-training on synthetic rooms help the guided-prior EDNet on the held-out scene? (issue 14)

    .venv/bin/python benchmarks/ednet_pretrain.py CONFIG [--rooms 400] [--pretrain-epochs 12] [--epochs 6]
                                                  [--max-batches 25] [--head residual] [--out runs/pretrain]
                                                  [--limit N] [--json PATH]

CONFIG is a training config (`samples/nyu-ednet-aux-train.yaml`); its model, loss, augmentation and
prior cache are used, with `head` set by `--head`, `bn_recalibrate` 64 (BatchNorm statistics of whole
crops before each validation) and `--max-batches` batches an epoch.
1. pre-train that model on `--rooms` randomised rooms (`depthkit.training.synthetic_rooms`; the last
   10 % of the rooms validate; 2 cached prior draws per room) for `--pretrain-epochs` epochs;
2. fine-tune it on CONFIG's data (`init` = the pre-trained best checkpoint) for `--epochs` epochs;
3. train the same model from scratch on CONFIG's data for the same epochs (the baseline);
and score every run's best checkpoint (chosen on its validation frames) against the prior alone (an
untrained residual model, whose correction starts at zero). Prints a Markdown table; `--json` writes it.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import depthkit  # noqa: E402,F401  (first: it keeps OpenBLAS single-threaded before numpy loads)


def prior_scores(cfg_dict: dict, dataset) -> dict[str, float]:
    """Validation MAE / RMSE of the prior alone: an untrained residual model of the config (zero correction)."""
    import torch

    from depthkit.models.net import DepthCompletionNet
    from depthkit.training.config import config_from_dict
    from depthkit.training.data import FrameBatches, item_keys, split_by_scene
    from depthkit.training.priors import cache_for_config
    from depthkit.training.trainer import _evenly, _open_source, evaluate_batches

    cfg = config_from_dict(cfg_dict)
    source = dataset if dataset is not None else _open_source(cfg, None)
    _, val_idx = split_by_scene(item_keys(source), cfg.val_scenes, cfg.val_fraction)
    val_idx = _evenly(val_idx, cfg.val_limit)
    model = DepthCompletionNet(cfg.model)
    cache = cache_for_config(cfg, model.prior)
    cache.build(source, [], val_idx, progress=False)
    items = FrameBatches(source, val_idx, cfg, False, None, True, cache, model.prior)
    loader = torch.utils.data.DataLoader(items, batch_sampler=[[i] for i in range(len(items))])
    out = evaluate_batches(model, loader, "cpu")
    return {"val_mae": out["mae"], "val_rmse": out["rmse"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config", help="training config (model, loss, augmentation, data, prior cache)")
    ap.add_argument("--rooms", type=int, default=400)
    ap.add_argument("--pretrain-epochs", type=int, default=12)
    ap.add_argument("--epochs", type=int, default=6, help="epochs of fine-tuning and of the baseline")
    ap.add_argument("--max-batches", type=int, default=25)
    ap.add_argument("--head", default="residual", choices=("residual", "blend"))
    ap.add_argument("--out", default="runs/pretrain", help="folder of the three runs and the rooms' prior cache")
    ap.add_argument("--limit", type=int, default=None,
                    help="a quick run: N rooms, one batch an epoch, N validation frames")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from depthkit.errors import DepthkitError

    try:
        return _run(args)
    except DepthkitError as err:  # a missing dataset, a bad config: one line
        print(f"ednet_pretrain: error: {err}", file=sys.stderr)
        return err.exit_code


def _run(args: argparse.Namespace) -> int:
    """Pre-train, fine-tune and the baseline (see the module docstring) for parsed `args`; returns the exit code."""
    from depthkit.training.config import config_to_dict, load_config
    from depthkit.training.synthetic_rooms import SyntheticRooms
    from depthkit.training.trainer import train

    base = config_to_dict(load_config(args.config))
    base["model"] = {**base["model"], "head": args.head}
    base.update(bn_recalibrate=64, max_batches=args.max_batches, max_minutes=None)
    rooms = SyntheticRooms(args.limit or args.rooms)
    if args.limit:
        base.update(val_limit=args.limit, max_batches=1, bn_recalibrate=args.limit)
    out = Path(args.out)
    pre_cfg = {**base, "data": None, "out_dir": str(out / "pre"), "prior_cache": str(out / "rooms_prior_cache"),
               "prior_draws": 2, "val_fraction": 0.1, "epochs": args.pretrain_epochs}
    rows = {}
    rows["rooms: prior alone"] = prior_scores(pre_cfg, rooms)
    pre = train(pre_cfg, dataset=rooms)
    rows["rooms: pre-trained"] = {k: pre["best"][k] for k in ("val_mae", "val_rmse")} | {"epoch": pre["best"]["epoch"]}
    rows["held-out scene: prior alone"] = prior_scores(base, None)
    tuned = train({**base, "out_dir": str(out / "tuned"), "epochs": args.epochs, "init": pre["best_path"]})
    rows["held-out scene: pre-trained, fine-tuned"] = ({k: tuned["best"][k] for k in ("val_mae", "val_rmse")}
                                                       | {"epoch": tuned["best"]["epoch"]})
    scratch = train({**base, "out_dir": str(out / "scratch"), "epochs": args.epochs})
    rows["held-out scene: from scratch"] = ({k: scratch["best"][k] for k in ("val_mae", "val_rmse")}
                                            | {"epoch": scratch["best"]["epoch"]})
    print(f"## Synthetic pre-training ({len(rooms)} rooms × {args.pretrain_epochs} epochs, then "
          f"{args.epochs} epochs on "
          f"{base.get('data')}; head {args.head}; best epoch by validation MAE)\n")
    print("| run | validation MAE | validation RMSE | best epoch |\n|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['val_mae']:.5f} | {r['val_rmse']:.4f} | {r.get('epoch', '–')} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"config": str(args.config), "args": vars(args), "rows": rows}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
