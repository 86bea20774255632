"""`trajpred train policy|rnn`: train the policy anticipation network or the RNN baseline on collected episodes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from experiments.checkpoints import save_checkpoint
from experiments.io import atomic_write_text


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, type=Path, help="folder of episode_*.npz files (trajpred collect)")
    p.add_argument("--out", required=True, type=Path, help="checkpoint file to write (atomically)")
    p.add_argument("--epochs", type=int, default=30, help="most epochs; early stopping may end sooner")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--obs-frames", type=int, default=40, help="T_obs, frames per observation window")
    p.add_argument("--stride", type=int, default=1, help="frames between training windows")
    p.add_argument("--val-fraction", type=float, default=0.2, help="share of episodes held out")
    p.add_argument("--batch-size", type=int, default=256)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--patience", type=int, default=5)
    p.add_argument("--report", type=Path, default=None, help="also write the report as JSON here")
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest on a busy 2-core machine)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _finish(report, args: argparse.Namespace) -> int:
    print(report.summary())
    print(f"checkpoint written to {args.out}")
    if args.report is not None:
        atomic_write_text(args.report, json.dumps(report.to_dict(), indent=1, sort_keys=True))
    return 0


class _EpochBar:
    """A tqdm bar over training epochs, fed by `predictor.train`'s `on_epoch` hook (one bar per stage label,
    opened on its first epoch)."""

    def __init__(self) -> None:
        self.bar, self.label = None, None

    def __call__(self, label: str, epoch: int, epochs: int, m: dict) -> None:
        from tqdm import tqdm

        if self.bar is None or label != self.label:
            self.close()
            self.bar, self.label = tqdm(total=epochs, desc=f"train {label}", unit="epoch"), label
        self.bar.update()
        self.bar.set_postfix(train=f"{m['train']:.4f}", val=f"{m['val']:.4f}", metric=f"{m['metric']:.4f}")

    def close(self) -> None:
        """Finish the bar (early stopping may end before the last epoch)."""
        if self.bar is not None:
            self.bar.close()


def _train(fn, args: argparse.Namespace, **kw) -> int:
    bar = None if args.no_progress else _EpochBar()
    try:
        ckpt, report = fn(args.data, epochs=args.epochs, seed=args.seed, obs_frames=args.obs_frames,
                          val_fraction=args.val_fraction, stride=args.stride, batch_size=args.batch_size,
                          hidden=args.hidden, layers=args.layers, patience=args.patience, threads=args.threads,
                          progress=bar is not None, on_epoch=bar, **kw)
    finally:
        if bar is not None:
            bar.close()
    save_checkpoint(ckpt, args.out)
    return _finish(report, args)


def _policy(args: argparse.Namespace) -> int:
    from predictor.dataset import scenario_lanemap_fn
    from predictor.train import train_policy

    use_ctx = args.context == "on"
    return _train(train_policy, args, use_context=use_ctx, lanemap_fn=scenario_lanemap_fn() if use_ctx else None,
                  lr=args.lr, class_weighting=args.class_weighting, dropout=args.dropout,
                  weight_decay=args.weight_decay)


def _rnn(args: argparse.Namespace) -> int:
    from predictor.train import train_rnn

    return _train(train_rnn, args, lr=args.lr, modes=args.modes, cv_residual=args.cv_residual == "on")


def register(sub: argparse._SubParsersAction) -> None:
    """Add `train policy` and `train rnn`."""
    p = sub.add_parser("train", help="train the policy network or the RNN baseline")
    kinds = p.add_subparsers(dest="kind", required=True)
    pol = kinds.add_parser("policy", help="policy anticipation LSTM (NLL over the six policies)")
    _common(pol)
    pol.add_argument("--layers", type=int, default=2)
    pol.add_argument("--context", choices=["off", "on"], default="off",
                     help="append the map context (rebuilt from each episode's meta via sim.scenario)")
    pol.add_argument("--class-weighting", choices=["none", "sqrt"], default="none",
                     help="none: calibrated probabilities (the hedged modes weight by them); sqrt: rare classes up")
    pol.add_argument("--lr", type=float, default=1e-3)
    pol.add_argument("--dropout", type=float, default=0.2)
    pol.add_argument("--weight-decay", type=float, default=0.0)
    pol.set_defaults(func=_policy)
    rnn = kinds.add_parser("rnn", help="RNN encoder-decoder trajectory regressor (MSE; K-mode head, winner-takes-all)")
    _common(rnn)
    rnn.add_argument("--layers", type=int, default=1)
    rnn.add_argument("--modes", type=int, default=6, help="K trajectories of the multi-head decoder (0: top-1 only)")
    rnn.add_argument("--lr", type=float, default=3e-3)
    rnn.add_argument("--cv-residual", choices=["on", "off"], default="on",
                     help="predict the departure from constant velocity (on) or the displacements themselves (off)")
    rnn.set_defaults(func=_rnn)
