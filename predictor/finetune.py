"""Fine-tuning a trained policy network on recorded real tracks, labelled by the project's own labeller."""

from __future__ import annotations

import copy
from collections.abc import Collection
from dataclasses import dataclass

import numpy as np
import torch

from predictor.base import N_POLICIES
from predictor.features import map_contexts
from predictor.network import PolicyNet
from predictor.rnn import RNNEncoderDecoder
from predictor.train import TrainConfig, _class_weights, _fit
from sim.commonroad import VEHICLE_TYPES, CommonRoadScenario
from sim.labels import label_agent
from sim.types import FRAME_DT


@dataclass(frozen=True)
class FinetuneConfig:
    """Settings of `finetune_policy` (a few epochs at a small learning rate, seeded)."""

    epochs: int = 5
    lr: float = 1e-4
    seed: int = 0
    batch_size: int = 64
    threads: int = 1  # torch intra-op threads

    def __post_init__(self) -> None:
        for name in ("epochs", "batch_size", "threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"FinetuneConfig.{name} = {v!r}; expected a positive integer")
        if not (isinstance(self.lr, (int, float)) and self.lr > 0):
            raise ValueError(f"FinetuneConfig.lr = {self.lr!r}; expected a number > 0")


def resample_track(t: np.ndarray, xy: np.ndarray, yaw: np.ndarray, v: np.ndarray) -> np.ndarray:
    """A track recorded at times t [s] onto the 0.1 s grid from t[0]: (T', 4) rows (x, y, yaw, v), yaw unwrapped."""
    grid = t[0] + FRAME_DT * np.arange(int(np.floor((t[-1] - t[0]) / FRAME_DT + 1e-6)) + 1)
    uyaw = np.unwrap(yaw)
    return np.stack([np.interp(grid, t, xy[:, 0]), np.interp(grid, t, xy[:, 1]), np.interp(grid, t, uyaw),
                     np.interp(grid, t, v)], axis=1)


def real_policy_windows(sc: CommonRoadScenario, agents: Collection[int], obs_frames: int = 20
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labelled observation windows of the vehicles `agents` of a recorded scenario.

    Each track is resampled to 0.1 s; its acceleration is the finite difference of the speed, its lane ids come
    from `LaneMap.locate`, and `sim.labels.label_agent` labels every frame whose 4 s future window is recorded
    (frames near a track's end, and tracks shorter than obs_frames + 40 frames altogether, get no label).

    Args:
        sc: the scenario.
        agents: obstacle ids to use (e.g. the fine-tune side of `predictor.evaluation.vehicle_split`).
        obs_frames: history rows per window (the evaluation's observation window).

    Returns:
        (histories (N, obs_frames, 4) rows (x, y, yaw, v), labels (N,) int64 Policy, agent ids (N,)).
    """
    if obs_frames < 2:
        raise ValueError(f"obs_frames = {obs_frames!r}; expected an integer >= 2")
    hists, labels, ids = [], [], []
    for tr in sc.tracks:
        if tr.kind not in VEHICLE_TYPES or tr.obstacle_id not in agents:
            continue
        s = resample_track(tr.time_steps * sc.dt, tr.xy, tr.yaw, tr.v)
        accel = np.gradient(s[:, 3], FRAME_DT) if len(s) > 1 else np.zeros(len(s))
        lanes = np.array([sc.lanemap.locate(x, y, yaw) for x, y, yaw in s[:, :3]], dtype=np.int64)
        lab = label_agent(s[:, 0], s[:, 1], s[:, 2], s[:, 3], accel, lanes, sc.lanemap)
        for k in range(obs_frames - 1, len(s)):
            if lab[k] >= 0:
                hists.append(s[k - obs_frames + 1 : k + 1])
                labels.append(int(lab[k]))
                ids.append(tr.obstacle_id)
    if not hists:
        return np.zeros((0, obs_frames, 4)), np.zeros(0, np.int64), np.zeros(0, np.int64)
    return np.stack(hists), np.array(labels, np.int64), np.array(ids, np.int64)


def network_inputs(net: PolicyNet, histories: np.ndarray, lanemaps: list) -> np.ndarray:
    """The network's input features of histories (N, T, 4), with each window's map context when the net uses it."""
    contexts = None
    if net.config["use_context"]:
        contexts = np.concatenate([map_contexts(lm, h[None, -1, :3]) for lm, h in zip(lanemaps, histories)])
    return net.features(histories, contexts)


def _tune(model, loss_fn, metric_fn, x, y, cfg: FinetuneConfig, label: str, select):
    """`predictor.train`'s loop on (x, y) at `cfg`'s settings, selected on the same windows (no held-out real set):
    (the model, its metric before, after, the history)."""
    model.eval()
    with torch.no_grad():
        before = metric_fn(model(x), y)
    torch.manual_seed(cfg.seed)
    tc = TrainConfig(epochs=cfg.epochs, seed=cfg.seed, batch_size=cfg.batch_size, lr=cfg.lr, patience=cfg.epochs,
                     progress=False, threads=cfg.threads)
    model, hist, _best, _run = _fit(model, loss_fn, metric_fn, x, y, x, y, tc, label, select)
    with torch.no_grad():
        after = metric_fn(model(x), y)
    return model, before, after, hist


def finetune_rnn(net: RNNEncoderDecoder, features: np.ndarray, futures: np.ndarray,
                 cfg: FinetuneConfig = FinetuneConfig()) -> tuple[RNNEncoderDecoder, dict]:
    """A fine-tuned copy of the RNN baseline on recorded windows (the original is untouched); pure, seeded.

    Args:
        net: the trained RNN encoder-decoder.
        features: (N, T, 7) its inputs (`predictor.rnn.RNNPredictor.inputs` of each window's history).
        futures: (N, t_pred, 2) [m] the recorded future in the latest pose's frame (times the inputs' shrink k),
            NaN rows where the recording has no position: those rows are left out of the loss.

    The loss is the mean squared error of the recorded rows, the training loop that of `predictor.train` (Adam,
    gradient clipping), the input normalisation the simulator-fitted one, the selection on the fine-tune windows'
    loss (at most `cfg.epochs` epochs; there is no held-out real set). Only the point forecast (the regression
    head and the trunk) learns: a multi-mode head is kept as trained and no longer matches the trunk.

    Returns:
        (the fine-tuned network in eval mode, {"n_windows", "epochs", "lr", "seed", "ade_before", "ade_after",
         "history"}).
    """
    if len(features) == 0 or len(features) != len(futures):
        raise ValueError(f"{len(features)} feature windows and {len(futures)} futures; expected the same number > 0")
    if futures.shape[1:] != (net.config["t_pred"], 2):
        raise ValueError(f"futures of shape {futures.shape}; expected (N, {net.config['t_pred']}, 2)")
    model = copy.deepcopy(net)
    x = torch.from_numpy(np.ascontiguousarray(features, dtype=np.float32))
    y = torch.from_numpy(np.ascontiguousarray(futures, dtype=np.float32))

    def loss(out, yy):
        seen = torch.isfinite(yy)
        return torch.mean((out[seen] - yy[seen]) ** 2)

    def ade(out, yy):
        seen = torch.isfinite(yy[..., 0])
        return float(torch.linalg.norm(out - torch.nan_to_num(yy), dim=-1)[seen].mean())

    model, before, after, hist = _tune(model, loss, ade, x, y, cfg, "rnn finetune", lambda v, _a: v)
    return model, {"n_windows": int(len(features)), "epochs": cfg.epochs, "lr": cfg.lr, "seed": cfg.seed,
                   "ade_before": before, "ade_after": after, "history": hist}


def finetune_policy(net: PolicyNet, features: np.ndarray, labels: np.ndarray,
                    cfg: FinetuneConfig = FinetuneConfig()) -> tuple[PolicyNet, dict]:
    """A fine-tuned copy of `net` (the original is untouched); pure, seeded, no file I/O.

    Uses the training loop of `predictor.train` (Adam, sqrt class weights, gradient clipping). The input
    normalisation stays the simulator-fitted one. There is no held-out real set to early-stop on, so the
    model is selected on the fine-tune windows' accuracy (at most `cfg.epochs` epochs).

    Returns:
        (the fine-tuned network in eval mode, {"n_windows", "label_counts", "epochs", "lr", "seed",
         "accuracy_before", "accuracy_after", "history"}).
    """
    if len(features) == 0 or len(features) != len(labels):
        raise ValueError(f"{len(features)} feature windows and {len(labels)} labels; expected the same number > 0")
    model = copy.deepcopy(net)
    x, y = torch.from_numpy(np.ascontiguousarray(features)), torch.from_numpy(labels)
    nll = torch.nn.NLLLoss(weight=_class_weights(labels, "sqrt"))

    def acc(out, yy):
        return float((out.argmax(1) == yy).float().mean())

    model, before, after, hist = _tune(model, nll, acc, x, y, cfg, "finetune", lambda loss, a: -a)
    return model, {"n_windows": int(len(labels)),
                   "label_counts": np.bincount(labels, minlength=N_POLICIES).tolist(), "epochs": cfg.epochs,
                   "lr": cfg.lr, "seed": cfg.seed, "accuracy_before": before, "accuracy_after": after,
                   "history": hist}
